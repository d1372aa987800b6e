"""A persistent worker process of :class:`projservo_drake.batch.WorkerPool`.

``python -m projservo_drake.worker`` reads one JSON :class:`~projservo_drake.batch.Job`
per stdin line, runs it through the ``projservo run`` entry point in this process (a
fresh diagram per job) and answers one JSON line ``{"returncode", "stderr"}`` per job.
It sits above the CLI (it calls it); :mod:`projservo_drake.batch` starts it by name.
"""

import contextlib
import io
import json
import os
import sys

from projservo_drake.batch import Job, job_command, module_command


def _cli_args(job: Job) -> list[str]:
    # the arguments after the command that starts the CLI ("python -c ..." of module_command)
    return job_command(job)[len(module_command("projservo_drake.cli")) :]


def serve() -> int:
    """The worker's loop: one JSON job per stdin line, one JSON reply per stdout line.

    The job runs through the ``projservo`` CLI entry point in this process, so the
    results folder, the exit code and the one-line error are those of ``projservo
    run``. The protocol has the original stdout to itself: anything the job prints
    goes to stderr.
    """
    protocol = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    from projservo_drake.cli import main as cli_main

    base_env = dict(os.environ)
    for line in sys.stdin:
        job = Job(**json.loads(line))
        os.environ.clear()
        os.environ.update(base_env)
        os.environ.update(job.env)
        captured = io.StringIO()
        with contextlib.redirect_stderr(captured):
            try:
                code = cli_main(_cli_args(job))
            except SystemExit as e:  # argparse and friends
                code = e.code if isinstance(e.code, int) else 1
            except BaseException as e:  # the worker survives every job
                print(f"projservo: internal error: {type(e).__name__}: {e}", file=sys.stderr)
                code = 1
        reply = {"returncode": int(code), "stderr": captured.getvalue()[-20000:]}
        protocol.write(json.dumps(reply) + "\n")
        protocol.flush()
    return 0


if __name__ == "__main__":
    sys.exit(serve())
