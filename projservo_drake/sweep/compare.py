"""Paired comparison of two sweeps: did it get worse?

Two sweeps on the same seeded tasks (``projservo sweep``: task ``k`` with its
noise seed is the same on both sides) give a **paired** comparison: the rows
of BASE and NEW are matched by (task, law), and every statistic is computed on
the pairs.

Per compared law:

- success: tasks converged on both sides / only on BASE / only on NEW /
  neither, with the exact McNemar test (two-sided ``scipy.stats.binomtest`` of
  the discordant tasks against 1/2);
- on the tasks converged on both sides, the paired change NEW - BASE of the
  time to converge, the final marker and image errors, the smallest
  visibility cosine, the occluded frames and the A_c path deviation: median,
  95 % percentile-bootstrap interval of the median (``scipy.stats.bootstrap``,
  9999 resamples, seeded) and the Wilcoxon signed-rank p (``scipy.stats.wilcoxon``);
- the tasks that changed status, and those that moved most, with relative
  links to both run folders.

The verdict applies the ``--fail-on`` rules (:data:`RULES`, syntax in
:func:`parse_fail_on`) to every law. Exit codes of ``projservo compare`` and
of ``projservo sweep --baseline``: 0 no rule tripped, 3 a regression (a rule
tripped on some law), 2 a user error (not a sweep folder, a malformed row,
task sets or seeds that differ, a bad ``--fail-on``), 1 an internal error.

Files written to ``--out`` (default ``NEW_DIR/compare``): ``compare.md``,
``compare.json``, ``compare.png``.

All reading of a sweep folder goes through :func:`load_sweep`.
"""

import json
import math
import os
import sys
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from projservo_drake.analysis.metrics import METRIC_KEYS
from projservo_drake.errors import UserError
from projservo_drake.status import RUN_STATUSES
from projservo_drake.sweep.runner import FAULT_COLUMNS, TASK_COLUMNS, SweepRequest, read_rows

EXIT_OK = 0
EXIT_REGRESSION = 3

# Metric columns holding numbers (null when a run could not compute them).
NUMERIC_METRICS = tuple(
    k for k in METRIC_KEYS if k not in ("scenario", "controller", "status", "converged")
)
_INT_COLUMNS = frozenset(
    {
        "index",
        "seed",
        "noise_seed",
        "latency_frames",
        "bump_camera",
        "occluded_frames",
        "out_of_image_frames",
        "nan_commands",
        "guarded_frames",
        "returncode",
    }
)
_VECTOR_COLUMNS = frozenset(
    {"start_q_deg", "axis", "translation", "bump_translation_m", "bump_rotation_deg"}
)
_FLOAT_COLUMNS = frozenset(
    {
        *NUMERIC_METRICS,
        "angle_deg",
        "translation_m",
        "start_cos",
        "goal_cos",
        "noise_px",
        "drop_prob",
        "outlier_prob",
        "identification_noise_px",
        "joint_lag_s",
    }
)
# Columns a comparable runs.csv must have.
REQUIRED_COLUMNS = ("task_id", "law", "status", *NUMERIC_METRICS)
# What must be equal for two rows to be the same task under the same conditions:
# the task and its seeds (not the visibility cosines derived from it) and the faults.
MATCH_COLUMNS = (
    *(c for c in TASK_COLUMNS if c not in ("task_id", "translation_m", "start_cos", "goal_cos")),
    *FAULT_COLUMNS,
)
# Paired metrics: (column, label in the tables).
PAIRED_METRICS = (
    ("time_to_converge_s", "t_conv (s)"),
    ("final_marker_error_mm", "final marker error (mm)"),
    ("final_image_error_px", "final image error (px)"),
    ("min_visibility_cosine", "min visibility cosine"),
    ("occluded_frames", "occluded frames"),
    ("center_path_deviation_mm", "A_c path deviation (mm)"),
)
# Metrics whose largest paired changes are listed ("moved most").
MOVED_METRICS = ("time_to_converge_s", "final_marker_error_mm")
N_MOVED = 5
BOOTSTRAP_RESAMPLES = 9999


# ----------------------------------------------------------------------------- reading


def load_sweep(folder) -> tuple[dict, list[dict]]:
    """(request, rows) of a sweep folder, validated.

    request: ``sweep.json`` (``{}`` when the folder has none). rows: one dict
    per run keyed by the runs.csv columns, typed: ``status`` one of
    :data:`~projservo_drake.status.RUN_STATUSES`, ``converged`` a bool, the
    metric, task and fault numbers float or int (None when empty), the vector
    columns tuples of floats, the rest strings. A folder that is not a sweep, a
    missing column, a bad status, a non-numeric number, a truncated or repeated
    (task, law) row: UserError naming the file, the row and the column.

    This is the one function that reads a sweep's store.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise UserError(f"{folder}: not a folder")
    request = {}
    sweep_json = folder / "sweep.json"
    if sweep_json.is_file():
        try:
            request = json.loads(sweep_json.read_text())
        except json.JSONDecodeError as e:
            raise UserError(f"{sweep_json}: not JSON ({e.msg}, line {e.lineno})") from None
        if not isinstance(request, dict):
            raise UserError(f"{sweep_json}: not a JSON object")
    runs_csv = folder / "runs.csv"
    if not runs_csv.is_file():
        raise UserError(f"{folder}: no runs.csv (not a sweep folder)")
    raw = read_rows(runs_csv)
    if not raw:
        raise UserError(f"{runs_csv}: no runs")
    missing = [c for c in REQUIRED_COLUMNS if c not in raw[0]]
    if missing:
        raise UserError(f"{runs_csv}: missing column {missing[0]}")
    rows, problems, seen = [], [], set()
    for line, r in enumerate(raw, start=2):
        where = f"line {line} ({r.get('task_id') or '?'}:{r.get('law') or '?'})"
        row, errs = _typed_row(r)
        problems += [f"{where}: {e}" for e in errs]
        key = (row.get("task_id"), row.get("law"))
        if not errs and key in seen:
            problems.append(f"{where}: a second row for this task and law")
        seen.add(key)
        rows.append(row)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise UserError(f"{runs_csv}: {problems[0]}{more}")
    return request, rows


def _typed_row(r: dict) -> tuple[dict, list[str]]:
    if None in r or any(v is None for v in r.values()):
        return dict(r), ["truncated or overlong row"]
    row, errs = {}, []
    for k, v in r.items():
        try:
            row[k] = _typed(k, v)
        except ValueError:
            errs.append(f"{k}: not a number ({v!r})")
    for k in ("task_id", "law"):
        if not row.get(k):
            errs.append(f"{k}: empty")
    status = row.get("status")
    if status not in RUN_STATUSES:
        errs.append(f"status: {status!r} is not a run status ({', '.join(RUN_STATUSES)})")
    elif status == "converged" and row.get("time_to_converge_s") is None:
        errs.append("time_to_converge_s: empty in a converged run")
    if "converged" in row and not errs and row["converged"] is not None:
        # As the store: a run that converged and then failed (an error or an
        # interruption after the hold) keeps its converged flag.
        failed_after = status in ("error", "interrupted")
        if row["converged"] != (status == "converged") and not (row["converged"] and failed_after):
            errs.append(f"converged: {row['converged']} with status {status}")
    return row, errs


def _typed(column: str, v: str):
    if column == "converged":
        t = v.strip().lower()
        if t in ("true", "1"):
            return True
        if t in ("false", "0"):
            return False
        if t == "":
            return None
        raise ValueError(v)
    if column in _VECTOR_COLUMNS:
        return tuple(float(x) for x in v.split()) if v.strip() else None
    if column in _INT_COLUMNS:
        x = _number(v)
        if x is None:
            return None
        if not float(x).is_integer():
            raise ValueError(v)
        return int(x)
    if column in _FLOAT_COLUMNS:
        return _number(v)
    return v


def _number(v: str):
    if v.strip() == "":
        return None
    x = float(v)  # ValueError on text
    return None if math.isnan(x) else x


# ----------------------------------------------------------------------------- pairing


@dataclass(frozen=True)
class LawPair:
    """A law of BASE compared with a law of NEW (the same law, or two laws)."""

    base: str
    new: str

    @property
    def name(self) -> str:
        return self.base if self.base == self.new else f"{self.base} -> {self.new}"


def parse_laws(spec, base_laws=None, new_laws=None) -> list[LawPair] | None:
    """``--law``: ``NAME`` or ``BASE_LAW:NEW_LAW``, comma-separated; None = the common laws.

    Plugin law names hold a ':' themselves (``package.module:Class``), so with the laws of
    the two sweeps given (``base_laws``, ``new_laws``) each item is resolved against them:
    an item that is a law name is that law; otherwise it is split at the one ':' whose
    left side is a law of BASE and right side a law of NEW. Unknown or ambiguous: UserError.
    Without the law lists, an item splits at its ':' (the built-in names hold none).
    """
    if spec is None:
        return None
    known = None if base_laws is None else [*base_laws, *(new_laws or ())]
    pairs = []
    for item in str(spec).split(","):
        item = item.strip()
        if not item:
            raise UserError(f"--law: expected NAME or BASE_LAW:NEW_LAW, got {item!r}")
        if known is None:
            parts = [p.strip() for p in item.split(":")]
            if len(parts) > 2 or not all(parts):
                raise UserError(f"--law: expected NAME or BASE_LAW:NEW_LAW, got {item!r}")
            pairs.append(LawPair(parts[0], parts[-1]))
        else:
            pairs.append(_resolve_law_item(item, list(base_laws), list(new_laws or ())))
    if len(set(pairs)) != len(pairs):
        raise UserError("--law: a pair is listed twice")
    return pairs


def _resolve_law_item(item: str, base_laws: list[str], new_laws: list[str]) -> LawPair:
    """One ``--law`` item against the laws present (see :func:`parse_laws`)."""
    if item in base_laws or item in new_laws:
        return LawPair(item, item)
    splits = [
        LawPair(item[:i].strip(), item[i + 1 :].strip())
        for i, c in enumerate(item)
        if c == ":" and item[:i].strip() in base_laws and item[i + 1 :].strip() in new_laws
    ]
    present = f"BASE: {', '.join(base_laws)}; NEW: {', '.join(new_laws)}"
    if len(splits) > 1:
        ways = " or ".join(f"{p.base} -> {p.new}" for p in splits)
        raise UserError(f"--law: {item!r} is ambiguous ({ways}; {present})")
    if not splits:
        raise UserError(
            f"--law: {item!r} is neither a law nor a pair BASE_LAW:NEW_LAW of the laws "
            f"present ({present})"
        )
    return splits[0]


def _laws_of(rows) -> list[str]:
    return list(dict.fromkeys(r["law"] for r in rows))


def pair_rows(base_rows, new_rows, laws=None, *, base_name="BASE", new_name="NEW"):
    """{LawPair: [(base_row, new_row), ...]} in task_id order.

    laws: a list of :class:`LawPair` (None: the laws both sweeps ran). UserError
    naming the first mismatch when a law is missing, when the task sets of a
    pair differ, or when a task's seeds, definition or faults differ.
    """
    base_laws, new_laws = _laws_of(base_rows), _laws_of(new_rows)
    if laws is None:
        laws = [LawPair(law, law) for law in base_laws if law in new_laws]
        if not laws:
            raise UserError(
                f"--law: no law in both sweeps ({base_name}: {', '.join(base_laws)}; "
                f"{new_name}: {', '.join(new_laws)}); name a pair with --law BASE_LAW:NEW_LAW"
            )
    for p in laws:
        for law, have, name in ((p.base, base_laws, base_name), (p.new, new_laws, new_name)):
            if law not in have:
                raise UserError(f"--law: {law} is not in {name} (it has {', '.join(have)})")
    by_key_b = {(r["task_id"], r["law"]): r for r in base_rows}
    by_key_n = {(r["task_id"], r["law"]): r for r in new_rows}
    out = {}
    for p in laws:
        tb = sorted(r["task_id"] for r in base_rows if r["law"] == p.base)
        tn = sorted(r["task_id"] for r in new_rows if r["law"] == p.new)
        set_b, set_n = set(tb), set(tn)
        only_b = [t for t in tb if t not in set_n]
        only_n = [t for t in tn if t not in set_b]
        for only, here, there in ((only_b, base_name, new_name), (only_n, new_name, base_name)):
            if only:
                raise UserError(
                    f"tasks: {only[0]} ({p.name}) is in {here} and not in {there} "
                    f"({len(only)} such task{'s' if len(only) > 1 else ''}; "
                    f"{len(tb)} tasks in {base_name}, {len(tn)} in {new_name})"
                )
        pairs = []
        for t in tb:
            b, n = by_key_b[(t, p.base)], by_key_n[(t, p.new)]
            for c in MATCH_COLUMNS:
                if c not in b and c not in n:
                    continue
                if c not in b or c not in n or not _same(b[c], n[c]):
                    vb = b.get(c, "no such column")
                    vn = n.get(c, "no such column")
                    raise UserError(
                        f"{t}: {c} differs ({_show(vb)} in {base_name}, {_show(vn)} in {new_name})"
                    )
            pairs.append((b, n))
        out[p] = pairs
    return out


def _same(a, b) -> bool:
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-6)  # runs.csv keeps 6 digits
    return a == b


def _show(v) -> str:
    if isinstance(v, tuple):
        return "[" + " ".join(f"{x:.6g}" for x in v) + "]"
    return repr(v) if isinstance(v, str) else str(v)


# ----------------------------------------------------------------------------- statistics


def _converged(r) -> bool:
    return r["status"] == "converged"


def _occluded(r) -> bool:
    return (r.get("occluded_frames") or 0) > 0


def _nan(r) -> bool:
    return (r.get("nan_commands") or 0) > 0


def mcnemar_exact(only_base: int, only_new: int) -> float:
    """Two-sided exact McNemar p: binomial test of the discordant pairs against 1/2."""
    from scipy.stats import binomtest

    n = only_base + only_new
    return 1.0 if n == 0 else float(binomtest(only_base, n, 0.5).pvalue)


def paired_difference(base, new, *, seed: int = 0) -> dict:
    """Median of ``new - base`` with its 95 % bootstrap interval and the Wilcoxon p.

    base, new: (n,) paired values (pairs with a non-finite side are dropped).
    Percentile bootstrap of the median (``BOOTSTRAP_RESAMPLES``, generator
    seeded by ``seed``); two-sided Wilcoxon signed-rank test (zero differences
    dropped). All differences zero: interval [0, 0] and p = 1. Fewer than two
    pairs: interval and p are NaN.
    """
    from scipy.stats import bootstrap, wilcoxon

    base, new = np.asarray(base, float), np.asarray(new, float)
    keep = np.isfinite(base) & np.isfinite(new)
    base, new = base[keep], new[keep]
    d = new - base
    nan = float("nan")
    out = {
        "n": int(d.size),
        "median_base": float(np.median(base)) if d.size else nan,
        "median_new": float(np.median(new)) if d.size else nan,
        "median_diff": float(np.median(d)) if d.size else nan,
        "ci_low": nan,
        "ci_high": nan,
        "wilcoxon_p": nan,
    }
    if d.size == 0:
        return out
    if np.all(d == d[0]):
        out.update(ci_low=float(d[0]), ci_high=float(d[0]))
        if d[0] == 0:
            out["wilcoxon_p"] = 1.0
    elif d.size >= 2:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ci = bootstrap(
                (d,),
                np.median,
                n_resamples=BOOTSTRAP_RESAMPLES,
                confidence_level=0.95,
                method="percentile",
                rng=np.random.default_rng(seed),
            ).confidence_interval
            out.update(ci_low=float(ci.low), ci_high=float(ci.high))
    if d.size >= 2 and np.any(d != 0) and not np.isfinite(out["wilcoxon_p"]):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out["wilcoxon_p"] = float(wilcoxon(d).pvalue)
    return out


def compare_law(pairs, *, pair: LawPair, base_dir, new_dir, out_dir) -> dict:
    """Statistics of one law pair; ``pairs``: [(base_row, new_row)] of one task each."""
    n = len(pairs)
    counts = {"both": 0, "only_base": 0, "only_new": 0, "neither": 0}
    for b, m in pairs:
        cb, cn = _converged(b), _converged(m)
        counts["both" if cb and cn else "only_base" if cb else "only_new" if cn else "neither"] += 1
    k_base = counts["both"] + counts["only_base"]
    k_new = counts["both"] + counts["only_new"]
    success = {
        **counts,
        "base_converged": k_base,
        "new_converged": k_new,
        "base_rate": k_base / n if n else float("nan"),
        "new_rate": k_new / n if n else float("nan"),
        "mcnemar_p": mcnemar_exact(counts["only_base"], counts["only_new"]),
    }

    def link(folder, task_id, law):
        return _relative_link(Path(folder) / "runs" / task_id / law, out_dir)

    def brief(b, m):
        t = b["task_id"]
        return {
            "task_id": t,
            "base_status": b["status"],
            "new_status": m["status"],
            **{f"base_{k}": b.get(k) for k in MOVED_METRICS},
            **{f"new_{k}": m.get(k) for k in MOVED_METRICS},
            "base_run": link(base_dir, t, pair.base),
            "new_run": link(new_dir, t, pair.new),
        }

    both = [(b, m) for b, m in pairs if _converged(b) and _converged(m)]
    paired = {
        k: paired_difference([_f(b.get(k)) for b, _ in both], [_f(m.get(k)) for _, m in both])
        for k, _ in PAIRED_METRICS
    }
    moved = {}
    for k in MOVED_METRICS:
        ds = [(_f(m.get(k)) - _f(b.get(k)), b, m) for b, m in both]
        ds = [x for x in ds if math.isfinite(x[0]) and x[0] != 0]
        ds.sort(key=lambda x: -abs(x[0]))
        moved[k] = [{**brief(b, m), "diff": d} for d, b, m in ds[:N_MOVED]]
    return {
        "base_law": pair.base,
        "new_law": pair.new,
        "tasks": n,
        "success": success,
        "lost": [b["task_id"] for b, m in pairs if _converged(b) and not _converged(m)],
        "gained": [b["task_id"] for b, m in pairs if _converged(m) and not _converged(b)],
        "occluded_runs": {
            "base": sum(_occluded(b) for b, _ in pairs),
            "new": sum(_occluded(m) for _, m in pairs),
        },
        "new_occluded": [b["task_id"] for b, m in pairs if _occluded(m) and not _occluded(b)],
        "nan_runs": {
            "base": sum(_nan(b) for b, _ in pairs),
            "new": sum(_nan(m) for _, m in pairs),
        },
        "new_nan": [m["task_id"] for _, m in pairs if _nan(m)],
        "error_runs": {
            "base": sum(b["status"] == "error" for b, _ in pairs),
            "new": sum(m["status"] == "error" for _, m in pairs),
        },
        "new_errors": [
            b["task_id"] for b, m in pairs if m["status"] == "error" and b["status"] != "error"
        ],
        "paired": paired,
        "changed": [brief(b, m) for b, m in pairs if b["status"] != m["status"]],
        "moved": moved,
    }


def _f(v) -> float:
    return float("nan") if v is None else float(v)


def _relative_link(target: Path, out_dir) -> str:
    rel = os.path.relpath(Path(target).resolve(), Path(out_dir).resolve())
    return Path(rel).as_posix() + "/"


# ----------------------------------------------------------------------------- verdict


@dataclass(frozen=True)
class Rule:
    """A ``--fail-on`` rule ``NAME:VALUE``; what trips it is in :func:`verdict`."""

    name: str
    # The value's name in the help, its type, the range it must lie in.
    arg: str
    kind: type
    low: float
    high: float = math.inf
    # The low end is excluded (a level in (0, 1)); the high end always is.
    open_low: bool = False
    help: str = ""

    def accepts(self, x) -> bool:
        return (x > self.low if self.open_low else x >= self.low) and x < self.high

    @property
    def range(self) -> str:
        if self.high < math.inf:
            return f"{self.arg} in {'(' if self.open_low else '['}{self.low:g}, {self.high:g})"
        return f"{self.arg} {'>' if self.open_low else '>='} {self.low:g}"


RULES = {
    r.name: r
    for r in (
        Rule(
            "success_drop",
            "ALPHA",
            float,
            0.0,
            1.0,
            open_low=True,
            help="fewer tasks converge on NEW than on BASE, exact McNemar p < ALPHA",
        ),
        Rule("lost", "K", int, 1, help="K or more tasks converged on BASE and not on NEW"),
        Rule("new_occluded", "K", int, 1, help="K or more tasks occluded on NEW, not on BASE"),
        Rule("nan", "K", int, 1, help="K or more runs of NEW commanded a NaN"),
        Rule("errors", "K", int, 1, help="K or more runs failed (status error) on NEW, not BASE"),
        Rule(
            "slower",
            "S",
            float,
            0.0,
            help="the 95 % interval of the median paired change of t_conv lies above S seconds",
        ),
    )
}
# errors:1: a run that fails (status error: a crash, a timeout) is no statistical outcome;
# a NEW whose runs all fail must not pass because few tasks make no drop significant.
DEFAULT_FAIL_ON = "success_drop:0.05,new_occluded:1,nan:1,errors:1"
FAIL_ON_HELP = (
    "regression rules, comma-separated NAME:VALUE (or 'none'; 'default' = "
    f"{DEFAULT_FAIL_ON}): "
    + "; ".join(f"{r.name}:{r.arg} ({r.range}): {r.help}" for r in RULES.values())
    + ". Exit 3 when a rule trips on some law."
).replace("%", "%%")  # an argparse help string


def parse_fail_on(spec) -> dict:
    """``--fail-on`` as {rule: threshold}.

    Syntax: ``none`` (no rule), or comma-separated ``NAME:VALUE`` items and the
    word ``default`` (the rules of :data:`DEFAULT_FAIL_ON`; a later item wins
    over it), e.g. ``success_drop:0.05,new_occluded:1,nan:1`` or
    ``default,lost:1``. Names are those of :data:`RULES`.
    """
    text = DEFAULT_FAIL_ON if spec is None else str(spec).strip()
    if not text:
        raise UserError("--fail-on: empty (give rules, 'default' or 'none')")
    if text == "none":
        return {}
    rules = {}
    given = set()
    for item in text.split(","):
        item = item.strip()
        if item == "default":
            rules.update(parse_fail_on(DEFAULT_FAIL_ON))
            continue
        if item == "none":
            raise UserError("--fail-on: 'none' cannot be combined with rules")
        name, sep, value = item.partition(":")
        name = name.strip()
        if name not in RULES:
            raise UserError(
                f"--fail-on: unknown rule {name!r} in {item!r} (known: {', '.join(RULES)}, "
                "default, none)"
            )
        if name in given:
            raise UserError(f"--fail-on: {name} is given twice")
        given.add(name)
        rule = RULES[name]
        if not sep:
            raise UserError(f"--fail-on: {name} needs a value ({name}:{rule.arg}, {rule.range})")
        try:
            x = rule.kind(value.strip())
        except ValueError:
            what = "an integer" if rule.kind is int else "a number"
            raise UserError(f"--fail-on: {name}: {value.strip()!r} is not {what}") from None
        if not rule.accepts(x):
            raise UserError(f"--fail-on: {name}: {value.strip()} is out of range ({rule.range})")
        rules[name] = x
    return rules


def verdict(laws: dict, rules: dict) -> list[dict]:
    """The rules that tripped: [{law, rule, threshold, value, tasks, message}]."""
    out = []
    for name, s in laws.items():
        su = s["success"]
        checks = []
        if "success_drop" in rules:
            a = rules["success_drop"]
            drop = su["only_base"] > su["only_new"] and su["mcnemar_p"] < a
            checks.append(
                (
                    "success_drop",
                    a,
                    su["mcnemar_p"],
                    drop,
                    s["lost"],
                    f"success dropped from {su['base_converged']} to {su['new_converged']} of "
                    f"{s['tasks']} tasks (exact McNemar p = {su['mcnemar_p']:.3g} < {a:g})",
                )
            )
        for rule, tasks, what in (
            ("lost", s["lost"], "converged on BASE and not on NEW"),
            ("new_occluded", s["new_occluded"], "occluded on NEW and not on BASE"),
            ("nan", s["new_nan"], "commanded a NaN on NEW"),
            ("errors", s["new_errors"], "failed (status error) on NEW and not on BASE"),
        ):
            if rule in rules:
                k = rules[rule]
                checks.append(
                    (rule, k, len(tasks), len(tasks) >= k, tasks, f"{len(tasks)} tasks {what}")
                )
        if "slower" in rules:
            t = s["paired"]["time_to_converge_s"]
            lo = t["ci_low"]
            checks.append(
                (
                    "slower",
                    rules["slower"],
                    lo,
                    math.isfinite(lo) and lo > rules["slower"],
                    [],
                    f"t_conv changed by a median {t['median_diff']:+.3g} s, 95 % interval "
                    f"[{t['ci_low']:+.3g}, {t['ci_high']:+.3g}] s, above {rules['slower']:g} s",
                )
            )
        for rule, threshold, value, tripped, tasks, message in checks:
            if tripped:
                out.append(
                    {
                        "law": name,
                        "rule": rule,
                        "threshold": threshold,
                        "value": value,
                        "tasks": list(tasks),
                        "message": message,
                    }
                )
    return out


def untripped_losses(laws: dict, tripped: list[dict]) -> list[str]:
    """Laws that lost tasks without tripping a rule: said, so that a reader sees them."""
    flagged = {r["law"] for r in tripped}
    out = []
    for name, s in laws.items():
        if s["lost"] and name not in flagged:
            out.append(
                f"{name}: {len(s['lost'])} tasks converged on BASE only and "
                f"{len(s['gained'])} on NEW only (exact McNemar p = "
                f"{s['success']['mcnemar_p']:.3g}); no rule tripped (lost:1 fails on any)"
            )
    return out


# ----------------------------------------------------------------------------- the comparison


def compare_sweeps(base_dir, new_dir, *, out=None, laws=None, fail_on=None) -> dict:
    """Compares two sweep folders; writes compare.md, compare.json, compare.png to ``out``.

    laws: ``--law`` text or a list of :class:`LawPair` (None: the common laws);
    fail_on: ``--fail-on`` text (None: :data:`DEFAULT_FAIL_ON`). Returns the
    compare.json record; its ``exit_code`` is 3 when a rule tripped, else 0.
    UserError (exit 2) on folders that cannot be compared.
    """
    rules = parse_fail_on(fail_on)
    base_dir, new_dir = Path(base_dir), Path(new_dir)
    out = Path(out) if out else new_dir / "compare"
    base_req, base_rows = load_sweep(base_dir)
    new_req, new_rows = load_sweep(new_dir)
    pairs_spec = laws
    if laws is not None and not isinstance(laws, list):
        pairs_spec = parse_laws(laws, _laws_of(base_rows), _laws_of(new_rows))
    paired = pair_rows(base_rows, new_rows, pairs_spec, base_name="BASE", new_name="NEW")
    out.mkdir(parents=True, exist_ok=True)
    stats = {
        p.name: compare_law(ps, pair=p, base_dir=base_dir, new_dir=new_dir, out_dir=out)
        for p, ps in paired.items()
    }
    tripped = verdict(stats, rules)
    record = {
        "base": {"dir": str(base_dir.resolve()), "request": base_req, "runs": len(base_rows)},
        "new": {"dir": str(new_dir.resolve()), "request": new_req, "runs": len(new_rows)},
        "request_differences": _request_differences(base_req, new_req),
        "fail_on": rules,
        "laws": stats,
        "regressions": tripped,
        "notes": untripped_losses(stats, tripped),
        "exit_code": EXIT_REGRESSION if tripped else EXIT_OK,
    }
    figure = write_figure(paired, out / "compare.png")
    (out / "compare.json").write_text(json.dumps(_jsonable(record), indent=2) + "\n")
    (out / "compare.md").write_text(markdown_report(record, figure=figure))
    return record


def _request_differences(a: dict, b: dict) -> dict:
    keys = [k for k in dict.fromkeys([*a, *b]) if k not in ("out",)]
    return {k: {"base": a.get(k), "new": b.get(k)} for k in keys if a.get(k) != b.get(k)}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    return x


# ----------------------------------------------------------------------------- writing


def _num(x, nd=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{nd}g}"


def _signed(x, nd=3) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return "0" if x == 0 else f"{x:+.{nd}g}"


def success_table(laws: dict) -> str:
    """The paired success table (markdown)."""
    lines = [
        "| law | tasks | both | only base | only new | neither | base success | new success "
        "| McNemar p |",
        "|" + " --- |" * 9,
    ]
    for name, s in laws.items():
        su = s["success"]
        lines.append(
            f"| {name} | {s['tasks']} | {su['both']} | {su['only_base']} | {su['only_new']} | "
            f"{su['neither']} | {100 * su['base_rate']:.1f} % | {100 * su['new_rate']:.1f} % | "
            f"{_num(su['mcnemar_p'])} |"
        )
    return "\n".join(lines)


def _runs(t: dict) -> str:
    return f"[base]({t['base_run']}), [new]({t['new_run']})"


def markdown_report(record: dict, *, figure: str | None = "compare.png") -> str:
    """compare.md from a compare.json record."""
    laws = record["laws"]
    lines = [
        "# Sweep comparison",
        "",
        *_header_lines(record),
        "",
        *_verdict_lines(record),
        "",
        "## Success, task by task",
        "",
        "Exact McNemar test (two-sided) on the tasks that converged on one side only.",
        "",
        success_table(laws),
        "",
        *_safety_lines(laws),
        "",
        "## Paired changes (new - base, tasks converged on both sides)",
        "",
        "Median of the paired differences, its 95 % percentile-bootstrap interval, and the "
        "two-sided Wilcoxon signed-rank p.",
        "",
        *_paired_lines(laws),
        "",
        "## Tasks that changed status",
        "",
        *_changed_lines(laws),
        "",
        "## Tasks that moved most (converged on both sides)",
        "",
        *_moved_lines(laws),
        "",
    ]
    if figure:
        lines += [f"![paired scatter]({figure})", ""]
    return "\n".join(lines)


def _header_lines(record) -> list[str]:
    lines = []
    for side in ("base", "new"):
        r = record[side]
        q = r["request"]
        lines.append(
            f"- {side}: `{r['dir']}` ({r['runs']} runs; tasks `{q.get('family', '?')}`, "
            f"seed {q.get('seed', '?')}, laws {', '.join(q.get('controllers') or []) or '?'})"
        )
    for k, d in record["request_differences"].items():
        if k != "controllers":
            lines.append(
                f"- {k} (differs): base `{_show_request(d['base'])}`, "
                f"new `{_show_request(d['new'])}`"
            )
    rules = record["fail_on"]
    shown = ", ".join(f"`{k}:{v:g}`" for k, v in rules.items()) if rules else "none"
    return [*lines, f"- fail-on: {shown}"]


def _verdict_lines(record) -> list[str]:
    if record["regressions"]:
        lines = [f"## Verdict: regression (exit {record['exit_code']})", ""]
        for r in record["regressions"]:
            tasks = f": {', '.join(r['tasks'])}" if r["tasks"] else ""
            lines.append(f"- **{r['law']}**, `{r['rule']}`: {r['message']}{tasks}")
    else:
        lines = [f"## Verdict: no regression (exit {record['exit_code']})", ""]
        lines.append("No `--fail-on` rule tripped on any law.")
    if record["notes"]:
        lines += ["", *(f"- note: {t}" for t in record["notes"])]
    return lines


def _safety_lines(laws) -> list[str]:
    lines = [
        "| law | occluded runs (base / new) | newly occluded | NaN-command runs (base / new) "
        "| error runs (base / new) |",
        "|" + " --- |" * 5,
    ]
    for name, s in laws.items():
        o, nn, e = s["occluded_runs"], s["nan_runs"], s["error_runs"]
        lines.append(
            f"| {name} | {o['base']} / {o['new']} | {len(s['new_occluded'])} | "
            f"{nn['base']} / {nn['new']} | {e['base']} / {e['new']} |"
        )
    return lines


def _paired_lines(laws) -> list[str]:
    lines = [
        "| law | metric | pairs | median base | median new | median change | 95 % interval "
        "| Wilcoxon p |",
        "|" + " --- |" * 8,
    ]
    for name, s in laws.items():
        for k, label in PAIRED_METRICS:
            d = s["paired"][k]
            lines.append(
                f"| {name} | {label} | {d['n']} | {_num(d['median_base'])} | "
                f"{_num(d['median_new'])} | {_signed(d['median_diff'])} | "
                f"[{_signed(d['ci_low'])}, {_signed(d['ci_high'])}] | {_num(d['wilcoxon_p'])} |"
            )
    return lines


def _changed_lines(laws) -> list[str]:
    changed = [(name, t) for name, s in laws.items() for t in s["changed"]]
    if not changed:
        return ["None."]
    lines = ["| law | task | base | new | final error base / new (mm) | runs |", "|" + " --- |" * 6]
    for name, t in changed:
        lines.append(
            f"| {name} | {t['task_id']} | {t['base_status']} | {t['new_status']} | "
            f"{_num(t['base_final_marker_error_mm'])} / {_num(t['new_final_marker_error_mm'])} "
            f"| {_runs(t)} |"
        )
    return lines


def _moved_lines(laws) -> list[str]:
    rows = []
    for name, s in laws.items():
        for k in MOVED_METRICS:
            for t in s["moved"][k]:
                rows.append(
                    f"| {name} | {dict(PAIRED_METRICS)[k]} | {t['task_id']} | "
                    f"{_num(t['base_' + k])} | {_num(t['new_' + k])} | {_signed(t['diff'])} | "
                    f"{_runs(t)} |"
                )
    if not rows:
        both = sum(s["success"]["both"] for s in laws.values())
        return ["None: every paired value is unchanged." if both else "No such task."]
    head = "| law | metric | task | base | new | change | runs |"
    return [head, "|" + " --- |" * 7, *rows]


def _show_request(v) -> str:
    if isinstance(v, list):
        return "; ".join(map(str, v)) or "none"
    return str(v)


def write_figure(paired: dict, path: Path) -> str:
    """compare.png: t_conv and final marker error, base vs new, one colour per law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    many = len(paired) > 2  # the legends go below the axes, where they hide no point
    fig, (ax_t, ax_e) = plt.subplots(1, 2, figsize=(10, 4.4 + (0.22 * len(paired) if many else 0)))
    for i, (p, pairs) in enumerate(paired.items()):
        colour = plt.get_cmap("tab20")(i % 20) if len(paired) > 10 else f"C{i % 10}"
        both = [(b, m) for b, m in pairs if _converged(b) and _converged(m)]
        tb = [_f(b["time_to_converge_s"]) for b, _ in both]
        tn = [_f(m["time_to_converge_s"]) for _, m in both]
        ax_t.scatter(tb, tn, s=16, color=colour, label=f"{p.name} ({len(both)})")
        same = [(b, m) for b, m in pairs if b["status"] == m["status"]]
        diff = [(b, m) for b, m in pairs if b["status"] != m["status"]]
        for group, marker, suffix in ((same, "o", ""), (diff, "x", ", status changed")):
            eb = np.array([_f(b.get("final_marker_error_mm")) for b, _ in group])
            en = np.array([_f(m.get("final_marker_error_mm")) for _, m in group])
            keep = np.isfinite(eb) & np.isfinite(en)
            if keep.any():
                ax_e.scatter(
                    np.maximum(eb[keep], 1e-3),
                    np.maximum(en[keep], 1e-3),
                    s=18,
                    marker=marker,
                    color=colour,
                    label=f"{p.name}{suffix} ({int(keep.sum())})",
                )
    from matplotlib.ticker import FuncFormatter

    def _log_label(x, _pos, *, minor, decades=1.0):
        # Plain numbers (0.2, 1, 3); minor ticks labelled only at 2 and 5 x 10^k
        # and only on an axis of at most two decades, so that labels never run
        # into each other.
        if not (x > 0 and np.isfinite(x)) or (minor and decades > 2.0):
            return ""
        mantissa = round(x / 10 ** np.floor(np.log10(x) + 1e-9), 6)
        return f"{x:g}" if not minor or mantissa in (2.0, 5.0) else ""

    for ax, log in ((ax_t, False), (ax_e, True)):
        lo, hi = _limits(ax, log=log)
        if log:  # keep the 2 mm tolerance in view
            lo, hi = min(lo, 1.0), max(hi, 3.0)
        ax.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="y = x")
        if log:
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):
                span = float(np.log10(hi / lo))
                axis.set_major_formatter(FuncFormatter(lambda x, p: _log_label(x, p, minor=False)))
                axis.set_minor_formatter(
                    FuncFormatter(lambda x, p, d=span: _log_label(x, p, minor=True, decades=d))
                )
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        if many:
            ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=1)
        else:
            ax.legend(fontsize=7)
    ax_e.axvline(2.0, color="0.5", lw=0.6, ls="--")
    ax_e.axhline(2.0, color="0.5", lw=0.6, ls="--")
    ax_t.set_xlabel("base: time to converge (s)")
    ax_t.set_ylabel("new: time to converge (s)")
    ax_t.set_title("t_conv, tasks converged on both sides")
    ax_e.set_xlabel("base: final marker error (mm)")
    ax_e.set_ylabel("new: final marker error (mm)")
    ax_e.set_title("final error, every task (dashed: 2 mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight" if many else None)
    plt.close(fig)
    return path.name


def _limits(ax, *, log: bool) -> tuple[float, float]:
    """A square range holding every point of ``ax`` (a unit range when it has none)."""
    pts = [np.asarray(c.get_offsets(), float).ravel() for c in ax.collections]
    pts = np.concatenate(pts) if pts else np.zeros(0)
    pts = pts[np.isfinite(pts) & ((pts > 0) if log else True)]
    if pts.size == 0:
        return (1e-2, 1e2) if log else (0.0, 1.0)
    lo, hi = float(pts.min()), float(pts.max())
    if log:
        return lo / 1.5, hi * 1.5
    pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi), 1.0) * 0.1
    return lo - pad, hi + pad


# ----------------------------------------------------------------------------- baseline


def baseline_request(baseline, req: SweepRequest) -> SweepRequest:
    """``req`` on the exact tasks of the sweep in folder ``baseline``.

    From the baseline's sweep.json: the scenario (unless ``req.scenario`` names
    one: the same scenario from another checkout), the task family, n, seed and
    overrides (``req.overrides`` are appended after them, so they win: e.g. a
    gain). The laws are ``req.controllers``, or the baseline's. Fields of
    ``req`` left None are taken from the baseline; one given and different is a
    UserError. The tasks are drawn again from the scenario; a scenario that
    draws other tasks is refused by the comparison at the end (exit 2).
    """
    request, rows = load_sweep(baseline)
    name = f"--baseline {baseline}"
    for k in ("scenario", "family", "n", "seed", "controllers"):
        if k not in request:
            raise UserError(f"{name}: sweep.json has no {k}")
    for k, flag in (("family", "--tasks"), ("n", "--n"), ("seed", "--seed")):
        given = getattr(req, k)
        if given is not None and given != request[k]:
            raise UserError(f"{flag}: {given} differs from the baseline's {request[k]}")
    tasks = {r["task_id"] for r in rows}
    if len(tasks) < request["n"]:
        raise UserError(
            f"{name}: {len(tasks)} of its {request['n']} tasks have a run (finish it with "
            "projservo sweep --resume)"
        )
    laws = list(req.controllers or request["controllers"])
    have = _laws_of(rows)
    for law in laws:
        if law not in have:
            raise UserError(
                f"--controllers: {law} is not in the baseline (it has {', '.join(have)}); "
                "compare two laws with projservo compare --law BASE_LAW:NEW_LAW"
            )
    base_overrides = list(request.get("overrides") or [])
    extra = list(req.overrides or [])
    if extra[: len(base_overrides)] == base_overrides:
        extra = extra[len(base_overrides) :]
    if Path(req.out).resolve() == Path(baseline).resolve():
        raise UserError(f"--out: {req.out} is the baseline's folder")
    return replace(
        req,
        scenario=req.scenario or request["scenario"],
        family=request["family"],
        n=int(request["n"]),
        seed=int(request["seed"]),
        controllers=laws,
        overrides=[*base_overrides, *extra],
    )


# ----------------------------------------------------------------------------- command line


def sweep_request(req: SweepRequest, *, baseline=None, fail_on=None) -> SweepRequest:
    """The request of ``projservo sweep``: on ``baseline``'s tasks (:func:`baseline_request`),
    or without one ``req`` itself, which then needs its family, n and laws (seed default 0).
    ``fail_on`` (with a baseline only) is checked here, before any run."""
    if baseline:
        parse_fail_on(fail_on)
        return baseline_request(baseline, req)
    if fail_on is not None:
        raise UserError("--fail-on: only with --baseline DIR")
    needed = ((req.family, "--tasks"), (req.n, "--n"), (req.controllers, "--controllers"))
    for value, flag in needed:
        if value is None or value == []:
            raise UserError(f"{flag}: required (or --baseline DIR)")
    if not req.scenario:
        raise UserError("scenario: required (or --baseline DIR)")
    return replace(req, seed=0 if req.seed is None else req.seed)


def report_comparison(base_dir, new_dir, *, out=None, laws=None, fail_on=None) -> int:
    """Runs :func:`compare_sweeps`, prints the success table and the verdict; the exit code."""
    record = compare_sweeps(base_dir, new_dir, out=out, laws=laws, fail_on=fail_on)
    print(success_table(record["laws"]))
    for r in record["regressions"]:
        tasks = f": {', '.join(r['tasks'])}" if r["tasks"] else ""
        print(f"REGRESSION {r['law']} [{r['rule']}]: {r['message']}{tasks}")
    if not record["regressions"]:
        print("no regression")
    for t in record["notes"]:
        print(f"note: {t}")
    out = Path(out) if out else Path(new_dir) / "compare"
    print(f"results: {out / 'compare.md'}, {out / 'compare.json'}", file=sys.stderr)
    return record["exit_code"]


def cmd_compare(args) -> int:
    """``projservo compare BASE_DIR NEW_DIR [--out DIR] [--law NAME] [--fail-on RULES]``."""
    return report_comparison(
        args.base_dir, args.new_dir, out=args.out, laws=args.law, fail_on=args.fail_on
    )
