"""The sweep store (runs.sqlite): records, validation on read, the lease, legacy runs.csv.

No simulation here: rows are made by hand; the crash test kills a writer process with
SIGKILL at random moments and reads what it left.
"""

import csv
import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import textwrap
import time

import pytest

from projservo_drake.sweep import store as store_mod
from projservo_drake.sweep.store import (
    COLUMNS,
    LeaseHeld,
    StoreError,
    SweepStore,
    read_legacy_csv,
    read_records,
    read_rows,
    read_store,
    validate_record,
)


def row(task=0, law="direct_two", status="converged", **extra):
    task_id = f"random-s0-{task:04d}"
    r = {
        "task_id": task_id,
        "family": "random",
        "kind": "random",
        "index": task,
        "seed": 0,
        "start_q_deg": "1 2 3 4 5 6",
        "angle_deg": 90.0 + task,
        "axis": "0 0 1",
        "translation": "0 0 0",
        "translation_m": 0.0,
        "start_cos": 0.5,
        "goal_cos": 0.4,
        "noise_seed": 100 + task,
        "noise_px": 0.5,
        "latency_frames": 1,
        "drop_prob": 0.0,
        "outlier_prob": 0.0,
        "identification_noise_px": 0.5,
        "bump_camera": 2,
        "bump_translation_m": "0 0 0",
        "bump_rotation_deg": "0 0 0",
        "joint_lag_s": 0.0,
        "law": law,
        "label": f"{task_id}:{law}",
        "scenario": "roll180",
        "controller": law,
        "status": status,
        "converged": status == "converged",
        "time_to_converge_s": 9.5 if status == "converged" else None,
        "final_marker_error_mm": 0.9,
        "occluded_frames": 0,
        "out_of_image_frames": 0,
        "nan_commands": 0,
        "returncode": 0,
        "error": "",
        "out_dir": f"/x/runs/{task_id}/{law}",
    }
    r.update(extra)
    return r


@pytest.fixture
def store(tmp_path):
    s = SweepStore(tmp_path / "sweep")
    s.acquire_lease()
    yield s
    s.close()


def test_records_round_trip_typed_and_one_per_task_and_law(store):
    store.put(row(0))
    store.put(row(1, status="error", error="boom"))
    store.put(row(1))  # the redone run replaces the error record
    store.put(row(0, law="pbvs"), law_rank=1)
    rows = read_records(store.dir)
    assert [(r["task_id"], r["law"]) for r in rows] == [
        ("random-s0-0000", "direct_two"),
        ("random-s0-0000", "pbvs"),
        ("random-s0-0001", "direct_two"),
    ]
    r = rows[0]
    assert r["index"] == 0 and isinstance(r["index"], int)
    assert r["angle_deg"] == 90.0 and r["converged"] is True
    assert r["guarded_frames"] is None and r["error"] == ""
    assert set(r) == set(COLUMNS)
    assert rows[2]["status"] == "converged"


def test_non_finite_numbers_are_stored_as_null(store):
    import numpy as np

    store.put(row(0, final_marker_error_mm=float("nan"), min_visibility_cosine=np.float64(0.3)))
    (r,) = read_records(store.dir)
    assert r["final_marker_error_mm"] is None and r["min_visibility_cosine"] == 0.3


def test_a_malformed_row_is_refused_before_it_is_written(store):
    with pytest.raises(ValueError, match="status"):
        store.put(row(0, status="exploded"))
    with pytest.raises(ValueError, match="label"):
        store.put(row(0, label="something else"))
    assert store.count() == 0


def _tamper(path, sql, *args):
    con = sqlite3.connect(path)
    con.execute(sql, args)
    con.commit()
    con.close()


def test_records_that_fail_validation_are_left_out_with_one_warning(store, capsys):
    for k in range(4):
        store.put(row(k))
    db = store.path
    # A flipped byte: the checksum no longer matches.
    _tamper(
        db,
        "UPDATE runs SET record = replace(record, '0.9', '9.9') WHERE task_id = ?",
        "random-s0-0000",
    )
    # Valid JSON, right checksum, wrong type.
    bad = json.dumps({**row(1), "index": "one"})
    _tamper(
        db,
        "UPDATE runs SET record = ?, checksum = ? WHERE task_id = ?",
        bad,
        store_mod._checksum(bad),
        "random-s0-0001",
    )
    # A record filed under another key.
    moved = json.dumps(row(9))
    _tamper(
        db,
        "UPDATE runs SET record = ?, checksum = ? WHERE task_id = ?",
        moved,
        store_mod._checksum(moved),
        "random-s0-0002",
    )
    contents = read_store(store.dir)
    assert [r["task_id"] for r in contents.rows] == ["random-s0-0003"]
    why = {t: w for t, _, w in contents.invalid}
    assert why["random-s0-0000"] == "checksum mismatch"
    assert why["random-s0-0001"].startswith("index:")
    assert "stored under random-s0-0002" in why["random-s0-0002"]
    assert len(read_records(store.dir)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "3 unreadable record(s)" in err[0], err


@pytest.mark.parametrize(
    "change, why",
    [
        ({"status": "converged", "converged": False}, "contradicts"),
        ({"status": "diverged", "converged": True}, "contradicts"),
        ({"occluded_frames": 1.5}, "occluded_frames"),
        ({"final_marker_error_mm": "0.9"}, "final_marker_error_mm"),
        ({"converged": 1}, "converged"),
        ({"law": ""}, "empty task_id or law"),
        ({"label": "x"}, "label"),
    ],
)
def test_validate_record_names_the_problem(change, why):
    assert validate_record(row(0)) is None
    assert why in validate_record({**row(0), **change})


def test_a_second_sweep_meets_the_lease_naming_the_holder(store):
    other = SweepStore(store.dir)
    with pytest.raises(LeaseHeld, match=f"PID {os.getpid()} on {socket.gethostname()}"):
        other.acquire_lease()
    other.close()
    store.release_lease()
    again = SweepStore(store.dir)
    assert again.acquire_lease() is None  # released: no warning
    again.close()


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _plant_lease(path, *, pid, host, heartbeat_age, proc_start=""):
    now = time.time()
    _tamper(
        path,
        "INSERT OR REPLACE INTO lease VALUES (1, 'old', ?, ?, ?, ?, ?)",
        pid,
        host,
        proc_start,
        now - 3600,
        now - heartbeat_age,
    )


@pytest.mark.parametrize(
    "pid, host, age, taken, why",
    [
        ("dead", "here", 1.0, True, "its process is gone"),
        ("self", "elsewhere", store_mod.LEASE_TIMEOUT_S + 5, True, "no heartbeat"),
        ("self", "elsewhere", 1.0, False, ""),
        ("self", "here", 1.0, False, ""),
        ("reused", "here", 1.0, True, "its process is gone"),
    ],
)
def test_a_stale_lease_is_taken_over_with_one_warning(tmp_path, pid, host, age, taken, why):
    s = SweepStore(tmp_path)
    me = os.getpid()
    proc_start = store_mod._proc_start(me)
    if pid == "dead":
        pid = _dead_pid()
    elif pid == "reused":  # a live PID, but not the process that took the lease
        pid, proc_start = me, "1"
    else:
        pid = me
    host = socket.gethostname() if host == "here" else "some-other-host"
    _plant_lease(s.path, pid=pid, host=host, heartbeat_age=age, proc_start=proc_start)
    if taken:
        warning = s.acquire_lease()
        assert warning.startswith(f"taking over {tmp_path}") and why in warning
        assert f"PID {pid} on {host}" in warning and "\n" not in warning
    else:
        with pytest.raises(LeaseHeld, match=f"PID {pid} on {host}"):
            s.acquire_lease()
    s.close()


def test_a_sweep_whose_lease_was_taken_over_writes_nothing_more(store):
    store.put(row(0))
    _plant_lease(store.path, pid=_dead_pid(), host=socket.gethostname(), heartbeat_age=0)
    thief = SweepStore(store.dir)
    thief.acquire_lease()
    with pytest.raises(StoreError, match="took .* over"):
        store.put(row(1))
    assert store.lost and thief.count() == 1
    thief.close()


def test_the_heartbeat_keeps_a_long_sweep_live(tmp_path, monkeypatch):
    monkeypatch.setattr(store_mod, "HEARTBEAT_S", 0.05)
    s = SweepStore(tmp_path)
    s.acquire_lease()
    first = s.lease().heartbeat
    time.sleep(0.3)
    assert s.lease().heartbeat > first
    s.close()
    assert SweepStore(tmp_path).lease() is None  # released on close


def test_runs_csv_is_exported_whole_with_the_header(store):
    for k in range(3):
        store.put(row(k))
        store.export_csv()
    with open(store.csv_path, newline="") as f:
        lines = list(csv.reader(f))
    assert tuple(lines[0]) == COLUMNS and len(lines) == 4
    assert not list(store.dir.glob(".*.tmp"))
    assert read_records(store.csv_path) == read_records(store.dir)  # the database is read
    with open(store.csv_path, newline="") as f:
        assert list(csv.DictReader(f)) == read_rows(store.dir)  # the same strings


def test_a_file_that_is_not_a_database_is_a_one_line_user_error(tmp_path):
    (tmp_path / "runs.sqlite").write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="runs.sqlite is not a readable sweep store"):
        SweepStore(tmp_path)


def _legacy_csv(path, rows, *, tail=""):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r.get(k) for k in COLUMNS})
        f.write(tail)


def test_a_legacy_runs_csv_with_a_torn_and_a_glued_row(tmp_path):
    """Issue 17, case 1: the next row glued onto a torn one, and a torn last row."""
    import io

    def line(r):
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore").writerow(
            {k: "" if r.get(k) is None else r.get(k) for k in COLUMNS}
        )
        return buf.getvalue()

    torn = line(row(2))[:-40]  # cut inside the row, no newline
    glued = torn + line(row(3))
    tail = line(row(4))[:-25]  # the last row, cut in its out_dir
    _legacy_csv(tmp_path / "runs.csv", [row(0), row(1), row(1)], tail=glued + tail)
    legacy = read_legacy_csv(tmp_path / "runs.csv")
    assert [r["task_id"] for r in legacy.rows] == ["random-s0-0000", "random-s0-0001"]
    reasons = [w for *_, w in legacy.invalid]
    assert len(reasons) == 3, reasons
    assert "a second row" in reasons[0] and "torn" in reasons[1]
    assert "out_dir" in reasons[2] or "torn" in reasons[2]
    assert legacy.rows[0]["converged"] is True and legacy.rows[0]["index"] == 0
    assert legacy.rows[0]["time_to_converge_s"] == 9.5

    s = SweepStore(tmp_path)
    s.acquire_lease()
    imported = s.import_legacy_csv()
    assert len(imported.rows) == 2
    assert [r["task_id"] for r in read_records(tmp_path)] == [
        "random-s0-0000",
        "random-s0-0001",
    ]
    assert (tmp_path / "runs.legacy.csv").is_file()
    with open(tmp_path / "runs.csv", newline="") as f:
        assert len(list(csv.reader(f))) == 3
    s.close()


WRITER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    from sweep.test_store import row
    from projservo_drake.sweep.store import SweepStore
    s = SweepStore({out!r})
    s.acquire_lease()
    start = s.count()
    for k in range(start, 10_000):
        s.put(row(k, error="x" * 5000))
        print(k + 1, flush=True)
        s.export_csv()
    """
)


@pytest.mark.parametrize("trial", range(5))
def test_a_writer_killed_at_random_moments_leaves_only_whole_records(tmp_path, trial):
    """SIGKILL a process writing records (and re-exporting runs.csv) at a random moment,
    twice; the store then holds every committed record, whole, and nothing torn."""
    import random

    rng = random.Random(trial)
    tests = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = WRITER.format(tests=tests, out=str(tmp_path))
    committed = 0
    for _ in range(2):
        p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        target = committed + rng.randint(3, 30)
        for line in p.stdout:
            committed = int(line)
            if committed >= target:
                time.sleep(rng.uniform(0.0, 0.02))  # land anywhere in the next put/export
                break
        p.send_signal(signal.SIGKILL)
        p.wait()
        for line in p.stdout:  # what it printed before it died: committed, whole
            committed = int(line)
        p.stdout.close()
        contents = read_store(tmp_path)
        assert contents.invalid == []
        n = len(contents.rows)
        # Every put it reported is there; at most the one it was in when killed is extra.
        assert committed <= n <= committed + 1
        assert [r["index"] for r in contents.rows] == list(range(n))
        committed = n
        # runs.csv is the old or the new export, never half of one.
        with open(tmp_path / "runs.csv", newline="") as f:
            lines = list(csv.reader(f))
        assert tuple(lines[0]) == COLUMNS and len(lines) - 1 in (n - 1, n)
        assert all(len(ln) == len(COLUMNS) for ln in lines)


def test_a_sweep_on_a_read_only_folder_can_be_read_and_readers_never_write(store, tmp_path):
    import shutil

    store.put(row(0))
    store.put(row(1))
    store.close()
    ro = tmp_path / "ro"
    shutil.copytree(store.dir, ro)
    for f in ro.glob("runs.sqlite-*"):
        f.unlink()
    for p in (*ro.iterdir(), ro):
        p.chmod(0o555 if p.is_dir() else 0o444)
    try:
        assert [r["index"] for r in read_records(ro)] == [0, 1]
        # Readers never write (root ignores the modes above: check the connection itself).
        con = store_mod._connect_readonly(ro / "runs.sqlite")
        with pytest.raises(sqlite3.OperationalError, match="readonly"):
            con.execute("DELETE FROM runs")
        con.close()
    finally:
        for p in (ro, *ro.iterdir()):
            p.chmod(0o755)


def test_a_rollback_after_sqlite_ended_the_transaction_keeps_the_first_error():
    # On a full disk SQLite ends the transaction itself; a second ROLLBACK then raised
    # "cannot rollback - no transaction is active", hiding "database or disk is full".
    import sqlite3

    from projservo_drake.sweep.store import _rollback

    con = sqlite3.connect(":memory:", isolation_level=None)
    con.execute("CREATE TABLE t (x)")
    con.execute("BEGIN")
    con.execute("INSERT INTO t VALUES (1)")
    _rollback(con)
    assert con.execute("SELECT COUNT(*) FROM t").fetchone() == (0,)
    _rollback(con)  # no transaction: nothing to do, no error
    with pytest.raises(sqlite3.OperationalError, match="no transaction"):
        con.execute("ROLLBACK")  # what the store did
