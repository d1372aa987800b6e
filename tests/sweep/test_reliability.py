"""A sweep's results under faults (issue 17): one live sweep per folder, --resume redoes the
failed and the unreadable records, an older torn runs.csv is imported without its garbage,
and the summary counts each (task, law) once.

Small sweeps of the calibrated PBVS law (no identification) on the kinematic arm interface.
"""

import csv
import io
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from projservo_drake.cli import main
from projservo_drake.sweep.runner import COLUMNS, SweepRequest, run_sweep
from projservo_drake.sweep.store import SweepStore, as_csv_strings, read_records, read_store
from projservo_drake.sweep.summary import summarize

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = str(ROOT / "diagrams" / "roll180.yaml")
FAST = ["arm_interface.kind=kinematic", "duration_s=2", "sensor.noise_px=0.5"]
WALL_CLOCK = ("wall_time_s", "realtime_factor", "controller_step_us_median")


def request(out, n=2, **kw):
    return SweepRequest(
        scenario=SCENARIO,
        family="random",
        n=n,
        controllers=["pbvs"],
        out=str(out),
        workers=2,
        overrides=list(FAST),
        progress=False,
        **kw,
    )


def cli_args(out, n=3, *extra):
    args = ["sweep", SCENARIO, "--tasks", "random", "--n", str(n), "--controllers", "pbvs"]
    for item in FAST:
        args += ["--set", item]
    return [*args, "--workers", "2", "--quiet", "--out", str(out), *extra]


def same_metrics(a, b):
    return {k: v for k, v in a.items() if k not in WALL_CLOCK} == {
        k: v for k, v in b.items() if k not in WALL_CLOCK
    }


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted 3-task sweep: its records by task."""
    out = tmp_path_factory.mktemp("reference")
    run_sweep(request(out, n=3))
    return out, {r["task_id"]: r for r in read_records(out)}


def test_a_second_sweep_or_a_resume_on_a_live_sweep_exits_2_naming_it(tmp_path, capsys):
    out = tmp_path / "live"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    first = subprocess.Popen(
        [sys.executable, "-m", "projservo_drake.cli", *cli_args(out, 3)],
        env=env,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        lease = None
        while lease is None and time.time() < deadline and first.poll() is None:
            time.sleep(0.05)
            if (out / "runs.sqlite").exists():
                try:
                    s = SweepStore(out, create=False)
                    lease = s.lease()
                    s._con.close()
                except sqlite3.Error:
                    pass
        assert lease is not None and lease.pid == first.pid, "the first sweep never took the lease"
        for extra in ((), ("--resume",)):
            capsys.readouterr()
            assert main(cli_args(out, 3, *extra)) == 2
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1, err
            assert err[0].startswith("projservo: error: --out: ") and "running sweep" in err[0]
            assert f"PID {first.pid} on " in err[0]
    finally:
        _, first_err = first.communicate(timeout=300)
    assert first.returncode == 0, first_err
    rows = read_records(out)
    assert sorted(r["task_id"] for r in rows) == [f"random-s0-{k:04d}" for k in range(3)]
    assert summarize(rows)["pbvs"]["n"] == 3


def test_resume_runs_the_error_rows_again(tmp_path, reference):
    _, ref = reference
    out = tmp_path / "errors"
    run_sweep(request(out, n=2, timeout_s=0.2))  # every run killed: an error record each
    assert [r["status"] for r in read_records(out)] == ["error", "error"]
    with pytest.raises(Exception, match="a sweep exists"):
        run_sweep(request(out, n=2))  # no silent overwrite without --resume
    stats = run_sweep(request(out, n=2, resume=True))
    rows = read_records(out)
    assert [r["task_id"] for r in rows] == ["random-s0-0000", "random-s0-0001"]
    assert all(r["status"] != "error" and r["error"] == "" for r in rows)
    assert all(same_metrics(r, {**ref[r["task_id"]], "out_dir": r["out_dir"]}) for r in rows)
    assert stats["pbvs"]["n"] == 2 and stats["pbvs"]["error"] == 0


def test_a_record_that_fails_validation_is_run_again(tmp_path, reference, capsys):
    _, ref = reference
    out = tmp_path / "tampered"
    run_sweep(request(out, n=2))
    con = sqlite3.connect(out / "runs.sqlite")
    con.execute(
        "UPDATE runs SET record = replace(record, '\"status\":', '\"status\" :') "
        "WHERE task_id = 'random-s0-0001'"
    )
    con.commit()
    con.close()
    contents = read_store(out)
    assert [t for t, _, _ in contents.invalid] == ["random-s0-0001"]
    capsys.readouterr()
    run_sweep(request(out, n=2, resume=True))
    err = capsys.readouterr().err
    assert "1 unreadable record(s) left out" in err and "checksum mismatch" in err
    contents = read_store(out)
    assert contents.invalid == [] and len(contents.rows) == 2
    redone = contents.rows[1]
    assert same_metrics(redone, {**ref["random-s0-0001"], "out_dir": redone["out_dir"]})


def _csv_line(row) -> str:
    buf = io.StringIO()
    csv.DictWriter(buf, fieldnames=COLUMNS).writerow(row)
    return buf.getvalue()


def test_a_torn_runs_csv_of_an_older_version_is_imported_without_its_garbage(
    tmp_path, reference, capsys
):
    """Issue 17, case 1: the last row torn, the next one glued onto it, then --resume."""
    ref_dir, ref = reference
    out = tmp_path / "legacy"
    out.mkdir()
    shutil.copy(ref_dir / "sweep.json", out / "sweep.json")
    with open(ref_dir / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:  # the older layout: runs/<task>/<law>/ under this folder
        r["out_dir"] = str(out / "runs" / r["task_id"] / r["law"])
    text = "".join(
        [",".join(COLUMNS) + "\r\n", _csv_line(rows[0]), _csv_line(rows[1])[:-60]]
        + [_csv_line(rows[2])]
    )
    (out / "runs.csv").write_text(text)
    with pytest.raises(Exception, match="a sweep exists"):
        run_sweep(request(out, n=3))
    capsys.readouterr()
    stats = run_sweep(request(out, n=3, resume=True))
    err = capsys.readouterr().err
    assert "imported 1 runs" in err and "1 unreadable rows left out" in err
    assert (out / "runs.legacy.csv").read_bytes() == text.encode()
    got = read_records(out)
    assert [r["task_id"] for r in got] == [f"random-s0-{k:04d}" for k in range(3)]
    for r in got:  # the imported run is as its CSV row showed it (10 digits), the rest exact
        want = {**ref[r["task_id"]], "out_dir": r["out_dir"]}
        if r["task_id"] == "random-s0-0000":
            r, want = as_csv_strings(r), as_csv_strings(want)
        assert same_metrics(r, want), r["task_id"]
    assert list(stats) == ["pbvs"] and stats["pbvs"]["n"] == 3  # no phantom law
    summary = (out / "summary.md").read_text()
    assert "| pbvs | 3 |" in summary and "NaN cmds | " in summary


def test_the_summary_counts_each_task_and_law_once(reference):
    _, ref = reference
    rows = list(ref.values())
    twice = rows + [dict(rows[0], status="error", converged=False)]
    stats = summarize(twice)
    assert stats["pbvs"]["n"] == 3
    # The last row given for a (task, law) is the one counted.
    assert stats["pbvs"]["error"] == 1


def test_sweep_json_is_written_whole(reference):
    out, _ = reference
    rec = json.loads((out / "sweep.json").read_text())
    assert rec["n"] == 3 and rec["controllers"] == ["pbvs"]
    assert not list(out.glob(".*.tmp"))


def test_an_empty_store_file_beside_a_runs_csv_keeps_every_run(tmp_path, reference, capsys):
    """A 0-byte runs.sqlite (a copy that lost it, a full disk) beside a good runs.csv: the
    runs.csv is the record (imported on --resume, a new sweep refused); an empty store never
    rewrites a runs.csv that has runs."""
    ref_dir, ref = reference
    out = tmp_path / "emptied"
    shutil.copytree(ref_dir, out)
    for p in out.glob("runs.sqlite*"):
        p.unlink()
    (out / "runs.sqlite").write_bytes(b"")
    csv_before = (out / "runs.csv").read_text()
    with pytest.raises(Exception, match="a sweep exists"):
        run_sweep(request(out, n=3))
    assert (out / "runs.csv").read_text() == csv_before
    run_sweep(request(out, n=3, resume=True))
    assert "imported 3 runs" in capsys.readouterr().err
    got = {r["task_id"]: r for r in read_records(out)}
    assert set(got) == set(ref)
    for task, r in got.items():  # nothing run again: the rows as the CSV had them
        assert as_csv_strings(r)["status"] == as_csv_strings(ref[task])["status"]
        assert Path(r["out_dir"], "log.npz").is_file()
    # A store that is valid but empty, beside a runs.csv with runs: refused, nothing changed.
    other = tmp_path / "unknown"
    shutil.copytree(ref_dir, other)
    for p in other.glob("runs.sqlite*"):
        p.unlink()
    from projservo_drake.sweep.store import SweepStore

    SweepStore(other).count()  # creates the empty store
    text = (other / "runs.csv").read_text()
    with pytest.raises(Exception, match="does not know"):
        run_sweep(request(other, n=3, resume=True))
    assert (other / "runs.csv").read_text() == text


def test_resume_refuses_a_scenario_edited_in_place_and_a_folder_without_sweep_json(
    tmp_path, reference
):
    ref_dir, _ = reference
    # The reference sweep's folder, as if its scenario file had been edited since.
    out = tmp_path / "edited"
    shutil.copytree(ref_dir, out)
    rec = json.loads((out / "sweep.json").read_text())
    assert len(rec["scenario_sha256"]) == 64
    rec["scenario_sha256"] = "0" * 64
    (out / "sweep.json").write_text(json.dumps(rec))
    with pytest.raises(Exception, match="changed since the sweep"):
        run_sweep(request(out, n=3, resume=True))
    # The same content gives the same digest: the untouched folder resumes (nothing to run).
    run_sweep(request(tmp_path / "fresh", n=1))
    run_sweep(request(tmp_path / "fresh", n=1, resume=True))
    # Runs without the sweep.json that says how they were made: refused, nothing changed.
    (tmp_path / "fresh" / "sweep.json").unlink()
    before = (tmp_path / "fresh" / "runs.csv").read_text()
    with pytest.raises(Exception, match="sweep.json is missing"):
        run_sweep(request(tmp_path / "fresh", n=1, resume=True))
    assert (tmp_path / "fresh" / "runs.csv").read_text() == before
