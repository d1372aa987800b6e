"""Persistent workers: the same rows as one process per run; crashes and hangs become rows."""

import json
import os
import textwrap
from pathlib import Path

import pytest

from projservo_drake.batch import Job, Worker, WorkerPool, run_job, run_jobs

ROLL180 = str(Path(__file__).resolve().parent.parent / "diagrams" / "roll180.yaml")
SHORT = ["arm_interface.kind=kinematic", "duration_s=4"]
TIMING = {"wall_time_s", "realtime_factor", "controller_step_us_median", "out_dir", "label"}

# Laws that break their worker process on purpose.
FAULTY = textwrap.dedent(
    """
    import os
    import time

    import projservo_drake as ps


    class Crash(ps.ControllerBlock):
        def compute(self, obs, goal, q):
            os._exit(3)  # the process dies mid-run, without a word


    class Hang(ps.ControllerBlock):
        def compute(self, obs, goal, q):
            time.sleep(3600)
    """
)


def _same(a: dict, b: dict):
    # Where the model came from differs (the first run of the session identifies it).
    a, b = dict(a), dict(b)
    for r in (a, b):
        r["projective_model"] = {k: v for k, v in r["projective_model"].items() if k != "source"}
    keys = (set(a) | set(b)) - TIMING
    diff = {k: (a.get(k), b.get(k)) for k in keys if a.get(k) != b.get(k)}
    assert not diff, diff


def test_a_persistent_worker_gives_the_rows_of_one_process_per_run(tmp_path):
    jobs = [
        Job(ROLL180, [*SHORT, f"task.goal.angle_deg={a}", "sensor.noise_px=0.5"], "", label=str(a))
        for a in (10, 25, 40)
    ]
    for j in jobs:
        j.out_dir = str(tmp_path / "pool" / j.label)
    with WorkerPool(1, jobs_per_worker=2) as pool:
        pooled = [pool.run(j) for j in jobs]
        assert pool.workers[0].started == 2  # recycled after 2 jobs
    for j, row in zip(jobs, pooled):
        alone = run_job(Job(j.scenario, j.overrides, str(tmp_path / "alone" / j.label)))
        _same(row, alone)
        assert row["returncode"] == 0 and row["sim_time_s"] > 0


def test_a_user_error_is_an_error_row_with_the_clis_line(tmp_path):
    w = Worker()
    try:
        row = w.run(Job(ROLL180, ["controller.name=nope"], str(tmp_path / "bad")))
        assert row["status"] == "error" and row["returncode"] == 2
        assert row["error"].startswith("projservo: error: controller.name: unknown controller")
        # The worker goes on with the next job.
        ok = w.run(Job(ROLL180, [*SHORT, "task.goal.angle_deg=10"], str(tmp_path / "ok")))
        assert ok["returncode"] == 0 and ok["status"] != "error"
        assert w.started == 1
    finally:
        w.close()


@pytest.fixture
def faulty(tmp_path, monkeypatch):
    (tmp_path / "faulty_laws.py").write_text(FAULTY)
    path = os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])
    monkeypatch.setenv("PYTHONPATH", path)
    return tmp_path


def test_a_crash_or_a_hang_is_an_error_row_and_the_worker_is_replaced(faulty):
    w = Worker()
    try:
        crash = w.run(
            Job(ROLL180, [*SHORT, "controller.name=faulty_laws:Crash"], str(faulty / "c"))
        )
        assert crash["status"] == "error" and crash["returncode"] is None
        assert "died" in crash["error"]
        hang = w.run(
            Job(ROLL180, [*SHORT, "controller.name=faulty_laws:Hang"], str(faulty / "h")),
            timeout_s=20,
        )
        assert hang["status"] == "error" and "timeout" in hang["error"]
        # Neither run could record why it failed: the folders say it (README: failed runs).
        for folder, row, word in ((faulty / "c", crash, "died"), (faulty / "h", hang, "timeout")):
            recorded = json.loads((folder / "metrics.json").read_text())
            assert recorded["status"] == "error" and word in recorded["error"]
            assert recorded["error"] == row["error"]
            assert recorded["controller"] == row["controller"]
            assert word in (folder / "error.txt").read_text()
        ok = w.run(Job(ROLL180, [*SHORT, "task.goal.angle_deg=10"], str(faulty / "ok")))
        assert ok["returncode"] == 0
        assert w.started == 3  # one process per failure, then a fresh one
    finally:
        w.close()


def test_run_jobs_keeps_the_job_order_on_two_workers(tmp_path):
    jobs = [
        Job(ROLL180, [*SHORT, f"task.goal.angle_deg={a}"], str(tmp_path / str(a)), label=str(a))
        for a in (5, 15, 25, 35)
    ]
    rows = run_jobs(jobs, workers=2, progress=False)
    assert [r["label"] for r in rows] == ["5", "15", "25", "35"]
    assert all(r["returncode"] == 0 for r in rows)


def test_a_failed_row_keeps_what_the_run_measured_before_failing(tmp_path):
    import json

    from projservo_drake.analysis.metrics import empty_metrics
    from projservo_drake.batch import _row

    out = tmp_path / "run"
    out.mkdir()
    measured = empty_metrics("roll180", "direct_two")
    measured.update(status="error", sim_time_s=0.04, final_marker_error_mm=143.24)
    (out / "metrics.json").write_text(json.dumps(measured))
    job = Job("diagrams/roll180.yaml", ["controller.name=direct_two"], str(out), label="x")
    row = _row(job, 1, "projservo: internal error: RuntimeError: boom")
    assert row["status"] == "error" and row["error"].endswith("boom")
    assert row["sim_time_s"] == 0.04 and row["final_marker_error_mm"] == 143.24
    assert row["returncode"] == 1 and row["label"] == "x"
    # No metrics.json at all (the process died first): the empty failed row.
    (out / "metrics.json").unlink()
    row = _row(job, None, "timeout after 5 s")
    assert row["status"] == "error" and row["sim_time_s"] is None
    # A run interrupted by a signal stays interrupted (a --resume redoes it).
    measured.update(status="interrupted")
    (out / "metrics.json").write_text(json.dumps(measured))
    assert _row(job, 143, "projservo: terminated")["status"] == "interrupted"


def test_a_run_killed_after_its_timeout_records_the_reason_in_its_folder(tmp_path):
    from projservo_drake.analysis.metrics import empty_metrics
    from projservo_drake.batch import _row

    # What a run writes first (simulate: metrics.json with status error, no reason yet).
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.json").write_text(json.dumps(empty_metrics("roll180", "mymod:Slow")))
    job = Job("diagrams/roll180.yaml", ["controller.name=mymod:Slow"], str(out), label="x")
    row = _row(job, None, "timeout after 3.0 s")
    assert row["error"] == "timeout after 3.0 s"
    recorded = json.loads((out / "metrics.json").read_text())
    assert recorded["status"] == "error" and recorded["error"] == "timeout after 3.0 s"
    assert recorded["controller"] == "mymod:Slow" and recorded["sim_time_s"] is None
    assert not {"label", "out_dir", "returncode"} & set(recorded)
    assert (out / "error.txt").read_text() == "timeout after 3.0 s\n"
    # A run that recorded its own failure keeps its record (and its traceback).
    own = tmp_path / "own"
    own.mkdir()
    measured = {**empty_metrics("roll180", "direct_two"), "error": "RuntimeError: boom"}
    (own / "metrics.json").write_text(json.dumps(measured))
    (own / "error.txt").write_text("Traceback ...\nRuntimeError: boom\n")
    job = Job("diagrams/roll180.yaml", ["controller.name=direct_two"], str(own))
    assert _row(job, 1, "projservo: internal error: RuntimeError: boom")["status"] == "error"
    assert json.loads((own / "metrics.json").read_text()) == measured
    assert (own / "error.txt").read_text() == "Traceback ...\nRuntimeError: boom\n"


def test_children_import_from_the_folders_the_parent_imports_from(tmp_path, monkeypatch):
    # A user's script that put its own folder on sys.path (sys.path.insert) before it started a
    # sweep: the runs and workers the sweep starts must import the user's modules as it does.
    import subprocess

    from projservo_drake import batch

    user = tmp_path / "user code"  # a space in the path, too
    user.mkdir()
    (user / "probe_user_module_7f3.py").write_text("print('user module imported')\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.syspath_prepend(str(user))
    monkeypatch.delenv("PYTHONPATH", raising=False)
    cmd = batch.module_command("probe_user_module_7f3")
    r = subprocess.run(cmd, env=batch._child_env(), cwd=elsewhere, capture_output=True, text=True)
    assert r.returncode == 0 and "user module imported" in r.stdout, r.stderr
    # (without the parent's folders the child cannot: the test can tell the two apart)
    plain = subprocess.run(cmd, env=dict(os.environ), cwd=elsewhere, capture_output=True, text=True)
    assert plain.returncode != 0 and "No module named probe_user_module_7f3" in plain.stderr
    # the interpreter's own folders are not copied: the child's start-up puts them in order
    path = batch.parent_import_path("").split(os.pathsep)
    assert str(user) in path
    assert not any("site-packages" in p for p in path), path
    assert os.path.dirname(os.__file__) not in path


def test_a_run_that_recorded_itself_keeps_its_record_when_its_reply_is_lost(tmp_path):
    # The channel to the worker broke after the run wrote metrics.json and its log (a sweep
    # interrupted while the reply was on its way): the record is the row, the folder as it is.
    import json

    from projservo_drake import batch

    out = tmp_path / "done"
    out.mkdir()
    record = {"status": "converged", "converged": True, "time_to_converge_s": 7.88, "error": None}
    (out / "metrics.json").write_text(json.dumps(record))
    (out / "log.npz").write_bytes(b"a log")
    row = batch._row(Job(ROLL180, [], str(out)), None, "worker: AttributeError: ...")
    assert row["status"] == "converged" and row["error"] is None and row["out_dir"] == str(out)
    assert json.loads((out / "metrics.json").read_text()) == record
    assert not (out / "error.txt").exists()
    # Without its log the run did not finish: an error row, the reason in the folder.
    (out / "log.npz").unlink()
    row = batch._row(Job(ROLL180, [], str(out)), None, "the worker process died (exit code -9)")
    assert row["status"] == "error" and "died" in row["error"]
    assert "died" in (out / "error.txt").read_text()


def test_the_reason_of_a_failed_run_is_its_error_line_not_the_debug_hint():
    from projservo_drake.batch import _last_line

    err = (
        "some warning\nprojservo: internal error: OSError: [Errno 28] No space left on device\n"
        "(set PROJSERVO_DEBUG=1 for the traceback)\n"
    )
    assert (
        _last_line(err) == "projservo: internal error: OSError: [Errno 28] No space left on device"
    )
    assert _last_line("Traceback ...\nValueError: x\n") == "ValueError: x"
    assert _last_line("(set PROJSERVO_DEBUG=1 for the traceback)\n") == ""
    assert _last_line("") == ""
