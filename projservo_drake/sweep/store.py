"""A sweep's results store: ``DIR/runs.sqlite``, one record per (task, law), and its lease.

Why SQLite and not a CSV file appended to: a row appended by a process that is killed (or
by a full disk) can tear, and the next append is glued onto the half row. Here every
finished run is one SQLite transaction (WAL journal, ``synchronous=FULL``): after a
``kill -9`` or a power cut the record is there whole or not at all. The primary key
``(task_id, law)`` makes a duplicate impossible (a re-run replaces its record).

Table ``runs``: ``task_id, law`` (the key), ``task_index, law_rank`` (the sweep's order),
``record`` (the row as JSON: numbers, ``null`` for a value that could not be computed,
strings), ``checksum`` (SHA-256 of ``record``), ``written_at`` (Unix time). Every record is
validated when read (:func:`validate_record`: checksum, JSON, the key, the type of each
known column, a known status); one that fails is reported in one line and left out, and
``projservo sweep --resume`` redoes its run.

``DIR/runs.csv`` is a copy for CSV readers, exported whole after every record (written to
a temporary file, then renamed over the old one: a reader never sees half a file). When it
and the database disagree (a kill between the commit and the export), the database wins.

The lease (table ``lease``, one row): the sweep that writes ``DIR`` (token, PID, host,
process start time, start and heartbeat times). A second sweep on the same ``DIR`` meets
:class:`LeaseHeld` (a :class:`~projservo_drake.errors.UserError`) naming the holder; a
stale lease -- its process gone on this host, or no heartbeat for
:data:`LEASE_TIMEOUT_S` -- is taken over. Every write checks the lease in its transaction,
so a sweep whose lease was taken over cannot write another record.

Reading (``path``: a sweep folder, its ``runs.sqlite`` or its ``runs.csv``):
:func:`read_records` returns the validated records, typed (int, float, bool, str, None);
:func:`read_store` also the records that failed; :func:`read_rows` the same rows as
runs.csv shows them (strings), for CSV-minded readers such as ``compare.load_sweep``.

An older sweep folder (``runs.csv`` only, before this store) is read by
:func:`read_records` with the same validation (a torn or glued line is left out), and
imported into a new ``runs.sqlite`` by ``--resume`` (:meth:`SweepStore.import_legacy_csv`;
the old file is kept as ``runs.legacy.csv``).

SQLite's locking needs a local file system (not NFS): keep ``--out`` on a local disk.
"""

import csv
import hashlib
import json
import math
import os
import socket
import sqlite3
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from projservo_drake.analysis.metrics import METRIC_KEYS
from projservo_drake.errors import UserError
from projservo_drake.status import RUN_STATUSES

DB_NAME = "runs.sqlite"
CSV_NAME = "runs.csv"
LEGACY_CSV_NAME = "runs.legacy.csv"
SCHEMA_VERSION = 1
#: A lease whose heartbeat is older than this (s) is stale, whoever holds it.
LEASE_TIMEOUT_S = 60.0
#: The holder refreshes its heartbeat this often (s).
HEARTBEAT_S = 5.0
#: Statuses a ``--resume`` runs again (a crashed, timed-out or interrupted run).
REDO_STATUSES = frozenset({"error", "interrupted"})

TASK_COLUMNS = (
    "task_id",
    "family",
    "kind",
    "index",
    "seed",
    "start_q_deg",
    "angle_deg",
    "axis",
    "translation",
    "translation_m",
    "start_cos",
    "goal_cos",
    "noise_seed",
)
FAULT_COLUMNS = (
    "noise_px",
    "latency_frames",
    "drop_prob",
    "outlier_prob",
    "identification_noise_px",
    "bump_camera",
    "bump_translation_m",
    "bump_rotation_deg",
    "joint_lag_s",
)
RUN_COLUMNS = (
    "law",
    "label",
    *METRIC_KEYS,
    "controller_status",
    "projective_model_source",
    "returncode",
    "error",
    "overrides",
    "out_dir",
)
#: The columns of a record and of runs.csv, in order.
COLUMNS = (*TASK_COLUMNS, *FAULT_COLUMNS, *RUN_COLUMNS)

# Column kinds: "str", "int", "float" (finite), "bool"; a trailing "?" allows null.
_KINDS = {
    "task_id": "str",
    "family": "str",
    "kind": "str",
    "index": "int",
    "seed": "int",
    "start_q_deg": "str",
    "angle_deg": "float",
    "axis": "str",
    "translation": "str",
    "translation_m": "float",
    "start_cos": "float?",
    "goal_cos": "float?",
    "noise_seed": "int",
    "noise_px": "float",
    "latency_frames": "int",
    "drop_prob": "float",
    "outlier_prob": "float",
    "identification_noise_px": "float",
    "bump_camera": "int",
    "bump_translation_m": "str",
    "bump_rotation_deg": "str",
    "joint_lag_s": "float",
    "law": "str",
    "label": "str",
    "scenario": "str?",
    "controller": "str?",
    "status": "str",
    "converged": "bool",
    "occluded_frames": "int?",
    "out_of_image_frames": "int?",
    "nan_commands": "int?",
    "guarded_frames": "int?",
    "controller_status": "str?",
    "projective_model_source": "str?",
    "returncode": "int?",
    "error": "str?",
    "overrides": "str?",
    "out_dir": "str?",
    "time_to_converge_s": "float?",
    "final_marker_error_mm": "float?",
    "final_image_error_px": "float?",
    "min_visibility_cosine": "float?",
    "max_joint_speed_rad_s": "float?",
    "center_path_deviation_mm": "float?",
    "sim_time_s": "float?",
    "wall_time_s": "float?",
    "realtime_factor": "float?",
    "controller_step_us_median": "float?",
}


def column_kind(name: str) -> str:
    """The kind of a column; a column not listed (a newer metrics key) is any scalar."""
    return _KINDS.get(name, "scalar?")


class StoreError(UserError):
    """A sweep folder that cannot be used (corrupt database, newer schema, lost lease)."""


class LeaseHeld(UserError):
    """Another live sweep writes this folder."""


# ----------------------------------------------------------------------------------
# Records
# ----------------------------------------------------------------------------------
def _clean(v):
    """A JSON-safe scalar: non-finite floats become null, numpy scalars Python ones."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, int):
        return int(v)
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iub":
        return int(v) if v.dtype.kind != "b" else bool(v)
    return x if math.isfinite(x) else None


def make_record(row: dict) -> dict:
    """The stored record of a run's row: every column of :data:`COLUMNS`, JSON-safe."""
    return {k: _clean(row.get(k)) for k in COLUMNS}


def _fits(kind: str, v) -> bool:
    if v is None:
        return kind.endswith("?")
    kind = kind.rstrip("?")
    if kind == "scalar":
        return isinstance(v, (str, bool, int)) or (isinstance(v, float) and math.isfinite(v))
    if kind == "str":
        return isinstance(v, str)
    if kind == "bool":
        return isinstance(v, bool)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    if kind == "int":
        return isinstance(v, int)
    return math.isfinite(v)


def validate_record(rec, *, task_id=None, law=None) -> str | None:
    """Why ``rec`` is not a well-formed run record (None when it is)."""
    if not isinstance(rec, dict):
        return f"not a mapping ({type(rec).__name__})"
    missing = [k for k in ("task_id", "law", "label", "status", "converged") if k not in rec]
    if missing:
        return f"missing {', '.join(missing)}"
    for k, v in rec.items():
        if not isinstance(k, str):
            return f"a key is not a string ({k!r})"
        if not _fits(column_kind(k), v):
            return f"{k}: {v!r} is not a {column_kind(k)}"
    if not rec["task_id"] or not rec["law"]:
        return "empty task_id or law"
    if task_id is not None and (rec["task_id"], rec["law"]) != (task_id, law):
        return f"record of {rec['task_id']}:{rec['law']} stored under {task_id}:{law}"
    if rec["label"] != f"{rec['task_id']}:{rec['law']}":
        return f"label {rec['label']!r} is not task_id:law"
    statuses = set(RUN_STATUSES) | REDO_STATUSES
    if rec["status"] not in statuses:
        return f"status {rec['status']!r} is not one of {', '.join(sorted(statuses))}"
    # A run that converged and then failed is an error (a converged flag with it).
    if rec["status"] == "converged" and not rec["converged"]:
        return "converged false contradicts status converged"
    if rec["converged"] and rec["status"] not in ("converged", "error", "interrupted"):
        return f"converged true contradicts status {rec['status']}"
    return None


def _checksum(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class StoreContents:
    """What a sweep folder holds: the valid rows and the records that failed validation."""

    rows: list = field(default_factory=list)
    # [(task_id, law, why)] of the records left out.
    invalid: list = field(default_factory=list)
    # Where the rows came from (the database or a legacy runs.csv).
    source: Path | None = None

    def warning(self) -> str | None:
        """One line about the records left out (None when there are none)."""
        if not self.invalid:
            return None
        shown = "; ".join(f"{t}:{l}: {why}" for t, l, why in self.invalid[:3])
        more = f" (and {len(self.invalid) - 3} more)" if len(self.invalid) > 3 else ""
        return (
            f"{self.source}: {len(self.invalid)} unreadable record(s) left out, their runs are "
            f"redone by --resume: {shown}{more}"
        )


# ----------------------------------------------------------------------------------
# Atomic files
# ----------------------------------------------------------------------------------
def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path, text: str) -> None:
    """Writes ``path`` whole or not at all (temporary file in the same folder, then rename)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def _csv_cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.10g}"
    return v


def write_csv(path, rows) -> None:
    """``rows`` as a CSV file with the :data:`COLUMNS` header, atomically."""
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: _csv_cell(r.get(k)) for k in COLUMNS})
    atomic_write_text(path, buf.getvalue())


# ----------------------------------------------------------------------------------
# Legacy runs.csv (before the database)
# ----------------------------------------------------------------------------------
def _parse_cell(kind: str, s: str):
    if s == "":
        if kind.endswith("?"):
            return None
        if kind.rstrip("?") == "str":
            return ""
        raise ValueError("empty")
    kind = kind.rstrip("?")
    if kind in ("str", "scalar"):
        return s
    if kind == "bool":
        if s in ("True", "False"):
            return s == "True"
        raise ValueError(f"{s!r} is not True/False")
    if kind == "int":
        x = float(s)
        if not x.is_integer():
            raise ValueError(f"{s!r} is not an integer")
        return int(x)
    x = float(s)
    if not math.isfinite(x):
        raise ValueError(f"{s!r} is not finite")
    return x


def read_legacy_csv(path) -> StoreContents:
    """The rows of a runs.csv written by an older version, validated like the store's.

    A line with more or fewer fields than the header (a torn row, or a row glued onto a
    torn one), a cell of the wrong type, an ``out_dir`` that is not this run's folder, or a
    second row of the same (task, law) is left out and listed in ``invalid``.
    """
    path = Path(path)
    out = StoreContents(source=path)
    try:
        with open(path, newline="") as f:
            text = f.read()
    except UnicodeDecodeError as e:
        raise StoreError(f"--out: {path} is not a text CSV file ({e.reason})") from None
    reader = csv.DictReader(text.splitlines(keepends=True))
    header = reader.fieldnames or []
    if "task_id" not in header or "law" not in header:
        raise StoreError(f"--out: {path} is not a sweep's runs.csv (no task_id/law header)")
    seen = {}
    for line_no, raw in enumerate(reader, start=2):
        key = (raw.get("task_id") or "?", raw.get("law") or "?")
        if None in raw or any(v is None for v in raw.values()):
            out.invalid.append((*key, f"line {line_no}: torn (wrong number of fields)"))
            continue
        try:
            rec = {k: _parse_cell(column_kind(k), raw[k]) for k in header}
        except ValueError as e:
            out.invalid.append((*key, f"line {line_no}: {e}"))
            continue
        why = validate_record(rec)
        d = rec.get("out_dir")
        if why is None and d and Path(d).parts[-3:] != ("runs", rec["task_id"], rec["law"]):
            why = f"out_dir {d!r} is not this run's folder"
        if why is not None:
            out.invalid.append((*key, f"line {line_no}: {why}"))
            continue
        if key in seen:
            out.invalid.append((*key, f"line {line_no}: a second row of this run (kept the first)"))
            continue
        seen[key] = {k: rec.get(k) for k in COLUMNS}
    out.rows = list(seen.values())
    return out


# ----------------------------------------------------------------------------------
# The database
# ----------------------------------------------------------------------------------
_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    task_id TEXT NOT NULL,
    law TEXT NOT NULL,
    task_index INTEGER NOT NULL,
    law_rank INTEGER NOT NULL,
    record TEXT NOT NULL,
    checksum TEXT NOT NULL,
    written_at REAL NOT NULL,
    PRIMARY KEY (task_id, law)
);
CREATE TABLE IF NOT EXISTS lease (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    token TEXT NOT NULL,
    pid INTEGER NOT NULL,
    host TEXT NOT NULL,
    proc_start TEXT NOT NULL,
    started_at REAL NOT NULL,
    heartbeat REAL NOT NULL
);
"""


def _connect(path: Path) -> sqlite3.Connection:
    con = sqlite3.connect(path, timeout=30.0, isolation_level=None)
    try:
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=FULL")
    except sqlite3.DatabaseError as e:
        con.close()
        raise StoreError(
            f"--out: {path} is not a readable sweep store (sqlite: {e}); move it away to "
            "start the sweep over"
        ) from None
    return con


def _connect_readonly(path: Path) -> sqlite3.Connection:
    """A read-only connection (a sweep on a read-only disk can still be read)."""
    from urllib.parse import quote

    uri = f"file:{quote(str(path.absolute()))}"
    try:
        con = sqlite3.connect(f"{uri}?mode=ro", uri=True, timeout=30.0)
        con.execute("SELECT 1 FROM runs LIMIT 1")
        return con
    except sqlite3.OperationalError:
        # WAL needs its -shm file: on a read-only folder, read the file as it is.
        con = sqlite3.connect(f"{uri}?immutable=1", uri=True)
        con.execute("SELECT 1 FROM runs LIMIT 1")
        return con


def _read_records(con, source: Path) -> StoreContents:
    """The records of ``runs``, validated, in the sweep's order (task, then law)."""
    out = StoreContents(source=source)
    cur = con.execute(
        "SELECT task_id, law, record, checksum FROM runs "
        "ORDER BY task_index, task_id, law_rank, law"
    )
    for task_id, law, text, checksum in cur:
        why = None
        if not isinstance(text, str) or _checksum(text) != checksum:
            why = "checksum mismatch"
        else:
            try:
                rec = json.loads(text)
            except ValueError as e:
                why = f"not JSON ({e})"
            else:
                why = validate_record(rec, task_id=task_id, law=law)
        if why is None:
            out.rows.append(rec)
        else:
            out.invalid.append((task_id, law, why))
    return out


def _proc_start(pid: int) -> str:
    """The process's start time in clock ticks since boot (Linux), "" elsewhere."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return ""
    # Field 22; the command name (field 2) may hold spaces, so split after its ")".
    return stat.rsplit(")", 1)[1].split()[19]


def _process_state(pid: int, proc_start: str) -> str:
    """'alive', 'gone' (no such process, a zombie, or another process with that PID)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return "gone"
    except PermissionError:
        pass
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "alive"
    fields = stat.rsplit(")", 1)[1].split()
    if fields[0] in ("Z", "X"):
        return "gone"
    if proc_start and fields[19] != proc_start:
        return "gone"  # the PID was reused
    return "alive"


@dataclass(frozen=True)
class LeaseInfo:
    token: str
    pid: int
    host: str
    proc_start: str
    started_at: float
    heartbeat: float

    def describe(self, now: float | None = None) -> str:
        now = time.time() if now is None else now
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started_at))
        return (
            f"PID {self.pid} on {self.host}, started {started}, "
            f"last heartbeat {max(0.0, now - self.heartbeat):.0f} s ago"
        )

    def stale_because(self, now: float | None = None) -> str | None:
        """Why this lease is stale (None when its sweep looks alive)."""
        now = time.time() if now is None else now
        if now - self.heartbeat > LEASE_TIMEOUT_S:
            return f"no heartbeat for {now - self.heartbeat:.0f} s (> {LEASE_TIMEOUT_S:.0f} s)"
        if self.host == socket.gethostname() and _process_state(self.pid, self.proc_start) != (
            "alive"
        ):
            return "its process is gone"
        return None


def _rollback(con) -> None:
    """ROLLBACK of the open transaction, if SQLite has not ended it already (it does on a full
    disk: a second error would then hide the first, "database or disk is full")."""
    if con.in_transaction:
        try:
            con.execute("ROLLBACK")
        except sqlite3.OperationalError:
            pass


class SweepStore:
    """``DIR/runs.sqlite``: the records of a sweep and its lease.

    ``SweepStore(DIR)`` opens (and creates) the database. Writing needs the lease:
    :meth:`acquire_lease` first, then :meth:`put` per finished run, :meth:`release_lease`
    at the end (also a context manager). Reading (:meth:`read`) needs no lease.
    """

    def __init__(self, out_dir, *, create: bool = True):
        self.dir = Path(out_dir)
        self.path = self.dir / DB_NAME
        self.csv_path = self.dir / CSV_NAME
        if not create and not self.path.is_file():
            raise FileNotFoundError(self.path)
        if create:
            self.dir.mkdir(parents=True, exist_ok=True)
        self._con = _connect(self.path)
        try:
            self._con.executescript(_SCHEMA)
            row = self._con.execute("SELECT value FROM meta WHERE key = 'schema'").fetchone()
            if row is None:
                self._con.execute(
                    "INSERT OR IGNORE INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),)
                )
            elif row[0] != str(SCHEMA_VERSION):
                raise StoreError(
                    f"--out: {self.path} has store schema {row[0]}, this version reads "
                    f"{SCHEMA_VERSION}"
                )
        except sqlite3.DatabaseError as e:
            self._con.close()
            raise StoreError(
                f"--out: {self.path} is not a readable sweep store (sqlite: {e}); move it "
                "away to start the sweep over"
            ) from None
        self._token = None
        self._beat = None
        self._stop = threading.Event()
        self.lost = False

    # -- context manager
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.release_lease()
        self._con.close()

    # -- reading
    def count(self) -> int:
        return int(self._con.execute("SELECT COUNT(*) FROM runs").fetchone()[0])

    def check_integrity(self) -> None:
        """Raises StoreError when SQLite finds the database damaged."""
        try:
            res = [r[0] for r in self._con.execute("PRAGMA quick_check").fetchall()]
        except sqlite3.DatabaseError as e:
            res = [str(e)]
        if res != ["ok"]:
            raise StoreError(
                f"--out: {self.path} is damaged (sqlite quick_check: {res[0]}); move it away "
                "to start the sweep over"
            )

    def read(self) -> StoreContents:
        """Every record, validated, in the sweep's order (task, then law)."""
        return _read_records(self._con, self.path)

    # -- the lease
    def lease(self) -> LeaseInfo | None:
        row = self._con.execute(
            "SELECT token, pid, host, proc_start, started_at, heartbeat FROM lease"
        ).fetchone()
        return LeaseInfo(*row) if row else None

    def acquire_lease(self) -> str | None:
        """Takes the lease; returns a one-line warning when a stale one was taken over.

        Raises LeaseHeld naming the live sweep that holds it.
        """
        now = time.time()
        token = uuid.uuid4().hex
        pid = os.getpid()
        me = (token, pid, socket.gethostname(), _proc_start(pid), now, now)
        warning = None
        con = self._con
        con.execute("BEGIN IMMEDIATE")
        try:
            row = con.execute(
                "SELECT token, pid, host, proc_start, started_at, heartbeat FROM lease"
            ).fetchone()
            if row is not None:
                held = LeaseInfo(*row)
                why = held.stale_because(now)
                if why is None:
                    raise LeaseHeld(
                        f"--out: {self.dir} is being written by a running sweep "
                        f"({held.describe(now)}); wait for it to finish or use another --out"
                    )
                warning = (
                    f"taking over {self.dir} from a sweep that stopped ({held.describe(now)}: "
                    f"{why})"
                )
            con.execute("INSERT OR REPLACE INTO lease VALUES (1, ?, ?, ?, ?, ?, ?)", me)
            con.execute("COMMIT")
        except BaseException:
            _rollback(con)
            raise
        self._token = token
        self.lost = False
        self._stop.clear()
        self._beat = threading.Thread(target=self._heartbeat, name="sweep-lease", daemon=True)
        self._beat.start()
        return warning

    def _heartbeat(self) -> None:
        con = _connect(self.path)
        try:
            while not self._stop.wait(HEARTBEAT_S):
                try:
                    cur = con.execute(
                        "UPDATE lease SET heartbeat = ? WHERE token = ?", (time.time(), self._token)
                    )
                except sqlite3.Error:
                    continue  # busy for 30 s: try again at the next beat
                if cur.rowcount == 0:
                    self.lost = True
                    return
        finally:
            con.close()

    def release_lease(self) -> None:
        if self._token is None:
            return
        self._stop.set()
        if self._beat is not None:
            self._beat.join()
        try:
            self._con.execute("DELETE FROM lease WHERE token = ?", (self._token,))
        except sqlite3.Error:
            pass
        self._token = None

    def _check_lease(self) -> None:
        if self._token is None:
            raise StoreError(f"--out: {self.dir}: writing without the lease")
        row = self._con.execute("SELECT token FROM lease").fetchone()
        if row is None or row[0] != self._token:
            held = self.lease()
            who = held.describe() if held else "nobody"
            self.lost = True
            raise StoreError(f"--out: another sweep took {self.dir} over ({who}); this sweep stops")

    # -- writing
    def put(self, row: dict, *, task_index: int = 0, law_rank: int = 0) -> dict:
        """Stores one finished run (one transaction); returns the record as stored."""
        rec = make_record(row)
        why = validate_record(rec)
        if why is not None:
            raise ValueError(f"malformed run record ({why}): {rec.get('label')}")
        text = json.dumps(rec, allow_nan=False, separators=(",", ":"))
        con = self._con
        con.execute("BEGIN IMMEDIATE")
        try:
            self._check_lease()
            con.execute(
                "INSERT OR REPLACE INTO runs VALUES (?, ?, ?, ?, ?, ?, ?)",
                (
                    rec["task_id"],
                    rec["law"],
                    int(task_index),
                    int(law_rank),
                    text,
                    _checksum(text),
                    time.time(),
                ),
            )
            con.execute("COMMIT")
        except BaseException:
            _rollback(con)
            raise
        return rec

    def import_rows(self, rows) -> int:
        """Stores rows read from a legacy runs.csv in one transaction; returns their count."""
        con = self._con
        con.execute("BEGIN IMMEDIATE")
        try:
            self._check_lease()
            for rec in rows:
                rec = make_record(rec)
                text = json.dumps(rec, allow_nan=False, separators=(",", ":"))
                con.execute(
                    "INSERT OR IGNORE INTO runs VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (
                        rec["task_id"],
                        rec["law"],
                        int(rec.get("index") or 0),
                        0,
                        text,
                        _checksum(text),
                        time.time(),
                    ),
                )
            con.execute("COMMIT")
        except BaseException:
            _rollback(con)
            raise
        return len(rows)

    def import_legacy_csv(self) -> StoreContents | None:
        """Imports ``DIR/runs.csv`` of an older version (no database yet); None if none.

        The valid rows are stored; the CSV is kept as ``runs.legacy.csv``.
        """
        if not self.csv_path.is_file() or self.count() > 0:
            return None
        legacy = read_legacy_csv(self.csv_path)
        self.import_rows(legacy.rows)
        os.replace(self.csv_path, self.dir / LEGACY_CSV_NAME)
        self.export_csv()
        return legacy

    def export_csv(self) -> None:
        """Rewrites ``DIR/runs.csv`` from the database (atomically)."""
        write_csv(self.csv_path, self.read().rows)


def _db_dir(path: Path) -> Path | None:
    """The folder whose runs.sqlite ``path`` names (a folder, its runs.sqlite or runs.csv)."""
    d = path if path.is_dir() else path.parent
    return d if (d / DB_NAME).is_file() else None


def read_store(path) -> StoreContents:
    """What a sweep holds, validated: ``path`` is its folder, its runs.sqlite or its runs.csv.

    The database is read when there is one (it is the source of truth, runs.csv a copy);
    else a runs.csv of an older version, validated (:func:`read_legacy_csv`). A missing
    sweep gives no rows.
    """
    path = Path(path)
    d = _db_dir(path)
    if d is not None:
        db = d / DB_NAME
        try:
            con = _connect_readonly(db)
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{db} is not a readable sweep store (sqlite: {e})") from None
        try:
            return _read_records(con, db)
        except sqlite3.DatabaseError as e:
            raise StoreError(f"{db} is damaged (sqlite: {e})") from None
        finally:
            con.close()
    d = path if path.is_dir() else path.parent
    csv_path = path if path.is_file() else d / CSV_NAME
    if csv_path.is_file():
        return read_legacy_csv(csv_path)
    return StoreContents(source=d / DB_NAME)


def read_records(path, *, warn: bool = True) -> list[dict]:
    """The validated records of a sweep (see :func:`read_store`), one per (task_id, law).

    Values are typed: int, float, bool, str, None for a value that could not be
    computed. Records that fail validation are left out, with one warning line on
    stderr when ``warn``.
    """
    contents = read_store(path)
    if warn and contents.invalid:
        print(f"projservo: warning: {contents.warning()}", file=sys.stderr)
    return contents.rows


def as_csv_strings(record: dict) -> dict:
    """A record as runs.csv shows it: every value a string ("" for None)."""
    return {k: str(_csv_cell(v)) for k, v in record.items()}


def read_rows(path, *, warn: bool = True) -> list[dict]:
    """The rows of a sweep as runs.csv shows them (every value a string, "" when empty).

    With a database (the folder, its runs.sqlite, or a runs.csv beside one) these are
    its validated records (:func:`read_records`) rendered as in runs.csv, even when
    runs.csv lags behind (a sweep killed between a commit and the export). A runs.csv
    without a database (an older version, or a file made by hand) is returned as the
    csv module reads it, for the caller to validate (``compare.load_sweep`` does;
    :func:`read_legacy_csv` is the validating reader).
    """
    path = Path(path)
    if _db_dir(path) is not None:
        return [as_csv_strings(r) for r in read_records(path, warn=warn)]
    csv_path = path if path.is_file() else path / CSV_NAME
    if not csv_path.is_file():
        return []
    with open(csv_path, newline="") as f:
        return list(csv.DictReader(f))
