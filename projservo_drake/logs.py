"""Self-describing run logs: ``log.npz`` with channel names and units (pure numpy).

A run's log is one ``.npz`` file of arrays. Time series are ``(rows, T)`` arrays
sampled at the times of their ``time`` key; constants (the task's geometry) have
no time key. The file carries its own description under :data:`SCHEMA_KEY` (a
JSON string): for every key its unit, the names of its rows, its time key and
one line of documentation, so that a reader never needs the source's layouts::

    log = load_log("results/roll180")
    log.unit("monitor_q")                     # 'rad'
    log.series("monitor_q", "joint_3")        # (T,) joint 3 over log.time("monitor_q")
    log.series("guidance", "theta_s")         # the fused angle, one value per frame
    log.table("monitor_q", "monitor_visibility_cosine")  # {"monitor_q[joint_1]": (T,), ...}

The keys, their units and rows are listed in the README ("Run logs").
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

#: the npz member holding the JSON description of every key
SCHEMA_KEY = "schema_json"
#: version of the log layout (bumped when a key changes meaning)
LOG_VERSION = 2


@dataclass(frozen=True)
class Channel:
    """What one key of a log holds."""

    key: str
    # Unit of the values ("m", "rad", "px", "1" for unitless, "code", ...).
    unit: str = "1"
    # Names of the rows (first axis) of a time series; empty for constants.
    rows: tuple = ()
    # The key of the time vector this series is sampled at ("" for constants).
    time: str = ""
    # One line: what it is.
    doc: str = ""
    # Per-row units when the rows differ (else empty).
    row_units: tuple = ()


@dataclass
class LogSchema:
    """The channels of one log, in the order they were declared."""

    channels: dict = field(default_factory=dict)

    def add(self, key, unit="1", rows=(), time="", doc="", row_units=()) -> None:
        self.channels[key] = Channel(key, unit, tuple(rows), time, doc, tuple(row_units))

    def to_json(self) -> str:
        data = {"version": LOG_VERSION, "channels": [asdict(c) for c in self.channels.values()]}
        return json.dumps(data)

    @classmethod
    def from_json(cls, text: str) -> LogSchema:
        data = json.loads(text)
        schema = cls()
        for c in data.get("channels", []):
            c = {**c, "rows": tuple(c.get("rows", ())), "row_units": tuple(c.get("row_units", ()))}
            schema.channels[c["key"]] = Channel(**c)
        return schema


class RunLog(Mapping):
    """A run's log arrays with their channels (a read-only mapping key -> array)."""

    def __init__(self, arrays: dict, schema: LogSchema | None = None):
        self._arrays = dict(arrays)
        self.schema = schema or LogSchema()

    # -- Mapping --------------------------------------------------------------------
    def __getitem__(self, key):
        return self._arrays[key]

    def __iter__(self):
        return iter(self._arrays)

    def __len__(self):
        return len(self._arrays)

    # -- channels -------------------------------------------------------------------
    def channel(self, key: str) -> Channel:
        if key not in self._arrays:
            raise KeyError(f"log has no key {key!r} (keys: {', '.join(self._arrays)})")
        return self.schema.channels.get(key, Channel(key))

    def unit(self, key: str, row: str | None = None) -> str:
        c = self.channel(key)
        if row is not None and c.row_units:
            return c.row_units[self._row_index(c, row)]
        return c.unit

    def rows(self, key: str) -> tuple:
        return self.channel(key).rows

    def time(self, key: str) -> np.ndarray:
        """The time vector (s) a series is sampled at."""
        c = self.channel(key)
        if not c.time:
            raise KeyError(f"{key} is a constant, not a time series")
        return self._arrays[c.time]

    @staticmethod
    def _row_index(c: Channel, row: str) -> int:
        try:
            return c.rows.index(row)
        except ValueError:
            raise KeyError(f"{c.key} has no row {row!r} (rows: {', '.join(c.rows)})") from None

    def series(self, key: str, row: str) -> np.ndarray:
        """(T,) one named row of a time series."""
        c = self.channel(key)
        return np.asarray(self._arrays[key])[self._row_index(c, row)]

    def block(self, key: str, prefix: str) -> np.ndarray:
        """(k, T) the rows whose names start with ``prefix`` (e.g. ``"cam1/"``), in order."""
        c = self.channel(key)
        idx = [i for i, r in enumerate(c.rows) if r.startswith(prefix)]
        if not idx:
            raise KeyError(f"{key} has no row starting with {prefix!r}")
        return np.asarray(self._arrays[key])[idx]

    def table(self, *keys: str) -> dict:
        """Time-major columns ``"key[row]"`` of series sharing one time base, with ``t`` first.

        keys: the series (default: every series on the first series' time base).
        """
        series = [k for k in self._arrays if self.channel(k).time]
        keys = keys or tuple(series)
        bases = {self.channel(k).time for k in keys}
        if len(bases) != 1:
            raise ValueError(f"these keys have different time bases: {sorted(bases)}")
        base = bases.pop()
        out = {"t": np.asarray(self._arrays[base])}
        for k in keys:
            c = self.channel(k)
            if not c.time:
                raise ValueError(f"{k} is a constant, not a time series")
            data = np.atleast_2d(self._arrays[k])
            for i, r in enumerate(c.rows or [str(j) for j in range(data.shape[0])]):
                out[f"{k}[{r}]"] = data[i]
        return out

    def to_csv(self, path, *keys: str) -> Path:
        """Writes :meth:`table` as a CSV file (header ``name (unit)``)."""
        cols = self.table(*keys)
        names = []
        for name in cols:
            if name == "t":
                names.append("t (s)")
                continue
            key, _, row = name.partition("[")
            names.append(f"{name} ({self.unit(key, row[:-1])})")
        data = np.column_stack(list(cols.values()))
        path = Path(path)
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
        return path


def load_log(run: str | os.PathLike) -> RunLog:
    """The log of a run folder (or of a ``log.npz`` path), with its channels.

    Logs written before channel descriptions existed load too (no units, rows
    unnamed).
    """
    path = Path(run)
    if path.is_dir():
        path = path / "log.npz"
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != SCHEMA_KEY}
        schema = LogSchema.from_json(str(z[SCHEMA_KEY])) if SCHEMA_KEY in z.files else None
    return RunLog(arrays, schema)


def write_json(path, data: dict) -> None:
    """``data`` as indented JSON, written atomically."""
    atomic_write_bytes(path, (json.dumps(data, indent=2, sort_keys=False) + "\n").encode())


def _umask() -> int:
    """The process's umask: from /proc on Linux, else by setting it and back (there is no
    getter; that briefly changes it for other threads)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path, data: bytes) -> None:
    """Writes ``data`` to ``path`` through a temporary file and a rename (never torn), with
    the mode a plain ``open`` gives (0666 less the umask: mkstemp's 0600 would keep a shared
    results folder's files from the other users)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_log(path, log: RunLog) -> None:
    """Writes ``log`` (arrays and schema) as a compressed npz, atomically."""
    import io

    buf = io.BytesIO()
    np.savez_compressed(buf, **log, **{SCHEMA_KEY: np.array(log.schema.to_json())})
    atomic_write_bytes(path, buf.getvalue())
