"""Runs simulations out of the calling process: one process per run, or persistent workers.

Python LeafSystems are not freed by this Drake wheel, so a long series of runs
in one interpreter grows without bound. Two ways around it:

- :func:`run_job`: every run is a fresh ``python -m projservo_drake.cli run``
  subprocess writing its results folder (pays the imports, about 1.5 s, per run);
- :class:`WorkerPool`: persistent worker processes (``python -m
  projservo_drake.worker``), each running many jobs through the same CLI
  entry point in-process (a fresh diagram per job) and recycled after
  ``jobs_per_worker`` jobs, which bounds the leak. A job that crashes or hangs its
  worker (timeout) is an ``error`` row and the worker is replaced.

Both never raise: a crashed or timed-out run comes back as a row with
``status: "error"``; a row is the run's ``metrics.json`` plus ``label``,
``out_dir``, ``returncode``, the same on both paths.
"""

import json
import os
import select
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

from projservo_drake.analysis.metrics import empty_metrics


@dataclass
class Job:
    """One simulation: a scenario file, ``dotted.key=value`` overrides, a results folder."""

    # Scenario YAML file.
    scenario: str
    # Overrides passed as ``--set`` (e.g. ``controller.name=direct_two``).
    overrides: list[str] = field(default_factory=list)
    # Results folder (metrics.json, log.npz, scenario.yaml).
    out_dir: str = ""
    # A name for tables and figures (default: the folder's name).
    label: str = ""
    # Extra environment of the run's process (e.g. projservo_drake.laws.plugin_environment(),
    # so that laws registered in the parent resolve in the child, on any machine).
    env: dict = field(default_factory=dict)


def job_command(job: Job) -> list[str]:
    """The command line that runs ``job``."""
    cmd = module_command("projservo_drake.cli") + ["run", str(job.scenario)]
    for item in job.overrides:
        cmd += ["--set", item]
    return cmd + ["--out", str(job.out_dir)]


def module_command(module: str) -> list[str]:
    """``python -m module`` of this copy of the package: its root first on sys.path, before the
    working directory that ``-m`` puts there, so that a run or worker started from a folder
    holding another checkout runs the parent's code (the working directory stays importable,
    after it)."""
    from projservo_drake.projective._jit import child_command

    return child_command(
        f"import runpy; runpy.run_module({module!r}, run_name='__main__', alter_sys=True)"
    )


# Linux: the run dies with the thread that started it (prctl PR_SET_PDEATHSIG, kept
# across exec), so that a sweep killed with SIGKILL leaves no orphan run writing into a
# folder its --resume will use. A trampoline sets it, then execs the run.
_DIE_WITH_PARENT = (
    "import ctypes, os, sys; ctypes.CDLL(None, use_errno=True).prctl(1, 9); "
    "os.getppid() == int(sys.argv[1]) or os._exit(137); os.execv(sys.argv[2], sys.argv[2:])"
)


def _dying_with_parent(cmd: list[str]) -> list[str]:
    if not sys.platform.startswith("linux"):
        return cmd
    return [sys.executable, "-c", _DIE_WITH_PARENT, str(os.getpid()), *cmd]


def _child_env(extra=None) -> dict:
    env = {**os.environ, **(extra or {})}
    env["DRAKE_ALLOW_NETWORK"] = "meshcat"
    env.pop("PROJSERVO_DEBUG", None)  # one-line errors, parsed below
    path = parent_import_path(env.get("PYTHONPATH", ""))
    if path:
        env["PYTHONPATH"] = path
    return env


def parent_import_path(pythonpath: str = "") -> str:
    """``pythonpath`` followed by the folders this process imports from that a child would not
    (the script's folder, ``sys.path.insert`` of the user's code, the working directory of an
    interactive session): so that a law, sensor or diagram module the parent imported resolves
    in every run and worker process a sweep starts. The interpreter's own folders (standard
    library, site-packages, its scripts) are left to the child's own start-up."""
    import site
    import sysconfig

    own = {os.path.realpath(p) for p in sysconfig.get_paths().values() if p}
    own.add(os.path.realpath(os.path.dirname(sys.executable)))
    try:
        own.update(os.path.realpath(p) for p in site.getsitepackages())
        own.add(os.path.realpath(site.getusersitepackages()))
    except AttributeError:  # a virtualenv's old site module
        pass
    for prefix in {sys.prefix, sys.base_prefix, sys.exec_prefix}:
        own.add(os.path.realpath(os.path.join(prefix, "lib")))

    def inside_own(p):
        return any(p == o or p.startswith(o.rstrip(os.sep) + os.sep) for o in own)

    entries = [p for p in pythonpath.split(os.pathsep) if p]
    seen = {os.path.realpath(p) for p in entries}
    for p in sys.path:
        p = os.path.abspath(p or os.getcwd())
        real = os.path.realpath(p)
        if real in seen or not os.path.exists(p) or inside_own(real):
            continue
        seen.add(real)
        entries.append(p)
    return os.pathsep.join(entries)


def _last_line(text: str) -> str:
    """The reason in a run's stderr: its last ``projservo:`` line (the CLI's error, not the
    debug hint after it), else its last line."""
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    said = [ln for ln in lines if ln.startswith("projservo:")]
    if said:
        return said[-1]
    lines = [ln for ln in lines if not ln.startswith("(set PROJSERVO_DEBUG")]
    return lines[-1] if lines else ""


def _failed_row(job: Job, error: str) -> dict:
    row = empty_metrics(Path(job.scenario).stem, _controller_of(job))
    row.update(status="error", error=error)
    return row


def _measured_before_failing(out: Path, row: dict) -> dict:
    """The metrics a failed run wrote before it failed (its metrics.json: simulate writes
    them with the log even when a run fails), so that a failed row keeps what was measured;
    its status stays ``error`` (``interrupted`` when the run says so)."""
    try:
        recorded = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(recorded, dict):
        return {}
    kept = {k: v for k, v in recorded.items() if k in row and v is not None}
    kept.pop("error", None)
    kept["status"] = "interrupted" if recorded.get("status") == "interrupted" else "error"
    return kept


#: keys of a row that are not the run's metrics
_ROW_KEYS = ("label", "out_dir", "returncode")


def _record_unrecorded_failure(out: Path, row: dict) -> None:
    """Writes the reason of a failure into the run folder when the run could not: a run
    killed after a timeout, a process that died or never started. As for a run that
    records its own failure (README: failed runs), ``metrics.json`` gets the ``error`` key
    (its other keys are what the run wrote before, or the empty ones) and ``error.txt``
    the reason. A folder whose metrics.json already names an error is left alone (the run
    recorded it, with its traceback in error.txt)."""
    from projservo_drake.logs import atomic_write_bytes, write_json

    path = out / "metrics.json"
    try:
        recorded = json.loads(path.read_text())
    except (OSError, ValueError):
        recorded = {}
    if not isinstance(recorded, dict):
        recorded = {}
    if recorded.get("error"):
        return
    metrics = {**recorded, **{k: v for k, v in row.items() if k not in _ROW_KEYS}}
    try:
        if not out.is_dir():
            return
        write_json(path, metrics)
        if not (out / "error.txt").is_file():
            atomic_write_bytes(out / "error.txt", f"{row['error']}\n".encode())
    except OSError:
        pass  # the row keeps the reason; a folder that cannot be written must not lose it


def _controller_of(job: Job):
    for item in reversed(job.overrides):
        key, _, value = item.partition("=")
        if key.strip() == "controller.name":
            return value.strip()
    return None


#: The statuses of a run that ended by itself (simulate: its metrics.json, then its log).
_FINISHED = frozenset({"converged", "not_converged", "diverged", "stopped_unsafe"})


def _finished_record(out: Path):
    """The metrics.json of a run that finished and wrote its log, else None."""
    try:
        recorded = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(recorded, dict) or recorded.get("status") not in _FINISHED:
        return None
    return recorded if (out / "log.npz").is_file() else None


def _row(job: Job, returncode, error: str) -> dict:
    """The row of a finished (or failed) job, read from its results folder."""
    label = job.label or Path(job.out_dir).name
    out = Path(job.out_dir)
    row = None
    if returncode == 0:
        try:
            row = json.loads((out / "metrics.json").read_text())
        except (OSError, ValueError) as e:
            error = f"metrics.json unreadable: {e}"
    if row is None and returncode != 0:
        # The run finished and recorded itself (metrics.json and its log) before the channel
        # to it broke (a sweep interrupted while the reply was on its way): that record is
        # the row, and the folder is left as the run wrote it.
        row = _finished_record(out)
    if row is None:
        row = _failed_row(job, error or f"exit code {returncode}")
        row.update(_measured_before_failing(out, row))
        if returncode != 0:  # (0: the run finished; its metrics.json is what is wrong)
            _record_unrecorded_failure(out, row)
    elif row.get("status") == "error":
        row.setdefault("error", error)
    row.update(label=label, out_dir=str(out), returncode=returncode)
    return row


def run_job(job: Job, *, timeout_s: float | None = None) -> dict:
    """Runs ``job`` in a subprocess; returns its metrics dict (never raises).

    The row is ``metrics.json`` plus ``label``, ``out_dir`` and ``returncode``
    (None after a timeout). When the run fails (nonzero exit, timeout, no
    metrics) the row has ``status: "error"`` and ``error``: the last stderr line.
    """
    out = Path(job.out_dir)
    returncode, error = None, ""
    try:
        out.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(
            _dying_with_parent(job_command(job)),
            env=_child_env(job.env),
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        returncode = proc.returncode
        error = _last_line(proc.stderr)
        if returncode != 0:
            (out / "stderr.txt").write_text(proc.stderr)
    except subprocess.TimeoutExpired:
        error = f"timeout after {timeout_s} s"
    except Exception as e:  # could not even start the process
        error = f"{type(e).__name__}: {e}"
    return _row(job, returncode, error)


def run_jobs(
    jobs: list[Job],
    *,
    workers: int = 1,
    progress: bool = True,
    timeout_s: float | None = None,
    persistent: bool = True,
) -> list[dict]:
    """Runs ``jobs`` on ``workers`` processes at a time; rows in job order.

    persistent: on a :class:`WorkerPool` (else one process per run, :func:`run_job`).
    progress: a tqdm bar on stderr (one tick per finished run).
    """
    jobs = list(jobs)
    rows: list[dict | None] = [None] * len(jobs)
    bar = None
    if progress and jobs:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="run", file=sys.stderr)
    workers = max(1, int(workers))
    pool = WorkerPool(min(workers, len(jobs))) if persistent and jobs else None
    run = pool.run if pool is not None else run_job
    try:
        with ThreadPoolExecutor(max_workers=workers) as threads:
            futures = {
                threads.submit(run, job, timeout_s=timeout_s): k for k, job in enumerate(jobs)
            }
            for fut in as_completed(futures):
                k = futures[fut]
                rows[k] = fut.result()
                if bar is not None:
                    bar.set_postfix_str(f"{rows[k]['label']}: {rows[k].get('status')}")
                    bar.update(1)
    finally:
        if pool is not None:
            pool.close()
        if bar is not None:
            bar.close()
    return rows


#: jobs a persistent worker runs before it is replaced (bounds the LeafSystem leak)
JOBS_PER_WORKER = 25


class Worker:
    """One persistent worker process; runs one job at a time (not thread-safe)."""

    def __init__(self, *, jobs_per_worker: int = JOBS_PER_WORKER):
        self.jobs_per_worker = int(jobs_per_worker)
        self._proc = None
        self._done = 0
        self.started = 0  # processes started (for tests and reports)

    def _start(self):
        self._proc = subprocess.Popen(
            _dying_with_parent(module_command("projservo_drake.worker")),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=_child_env(),
            text=True,
            bufsize=1,
        )
        self._done = 0
        self.started += 1

    def close(self) -> None:
        """Ends the worker process (politely, then by force)."""
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            proc.stdin.close()
            proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()

    def _kill(self, proc=None) -> None:
        """Kills ``proc`` (default: the worker's process) and forgets it if it is the worker's."""
        proc = self._proc if proc is None else proc
        if proc is self._proc:
            self._proc = None
        if proc is not None:
            proc.kill()
            proc.wait()

    def run(self, job: Job, *, timeout_s: float | None = None) -> dict:
        """Runs ``job`` in the worker; returns its row (never raises)."""
        out = Path(job.out_dir)
        # (the process in a local: close() from another thread, a sweep that is being
        # interrupted, sets self._proc to None while this one waits for the reply)
        proc = None
        try:
            out.mkdir(parents=True, exist_ok=True)
            if self._proc is None or self._proc.poll() is not None:
                self._start()
            proc = self._proc
            proc.stdin.write(json.dumps(asdict(job)) + "\n")
            proc.stdin.flush()
            ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
            line = proc.stdout.readline() if ready else None
        except Exception as e:  # could not start or talk to the worker
            self._kill(proc)
            return _row(job, None, f"worker: {type(e).__name__}: {e}")
        if line is None:
            self._kill(proc)
            return _row(job, None, f"timeout after {timeout_s} s")
        if not line:
            code = proc.wait()
            if self._proc is proc:
                self._proc = None
            return _row(job, None, f"the worker process died (exit code {code})")
        reply = json.loads(line)
        if reply["returncode"] != 0:
            (out / "stderr.txt").write_text(reply.get("stderr", ""))
        self._done += 1
        if self._done >= self.jobs_per_worker:
            self.close()
        return _row(job, reply["returncode"], _last_line(reply.get("stderr", "")))


class WorkerPool:
    """``size`` persistent workers shared by threads: :meth:`run` takes an idle one."""

    def __init__(self, size: int, *, jobs_per_worker: int = JOBS_PER_WORKER):
        import queue

        self._idle = queue.Queue()
        self.workers = [Worker(jobs_per_worker=jobs_per_worker) for _ in range(max(1, size))]
        for w in self.workers:
            self._idle.put(w)

    def run(self, job: Job, *, timeout_s: float | None = None) -> dict:
        worker = self._idle.get()
        try:
            return worker.run(job, timeout_s=timeout_s)
        finally:
            self._idle.put(worker)

    def close(self) -> None:
        for w in self.workers:
            w.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_process_pool = None
_process_lock = threading.Lock()


def run_job_persistent(job: Job, *, timeout_s: float | None = None) -> dict:
    """:func:`run_job` on a persistent worker of this process (for Dask workers).

    Each calling process keeps one :class:`Worker`, started at its first job and
    recycled like the pool's.
    """
    global _process_pool
    with _process_lock:
        if _process_pool is None:
            _process_pool = WorkerPool(1)
        pool = _process_pool
    return pool.run(job, timeout_s=timeout_s)
