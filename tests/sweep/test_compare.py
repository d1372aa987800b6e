"""projservo compare: constructed sweep folders whose answer is known, and one real comparison.

The constructed folders are written here with the csv module in the runs.csv layout of
sweep/runner.py; the expected statistics are computed here by hand (binomial sums, the exact
signed-rank distribution by enumeration), not by the code under test.
"""

import csv
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from projservo_drake.cli import main
from projservo_drake.errors import UserError
from projservo_drake.sweep.compare import (
    DEFAULT_FAIL_ON,
    baseline_request,
    load_sweep,
    mcnemar_exact,
    paired_difference,
    parse_fail_on,
)
from projservo_drake.sweep.runner import COLUMNS, SweepRequest, read_rows, run_sweep
from tests.paths import ROLL180

SCENARIO = ROLL180
LAWS = ("direct_two", "pbvs")


def task_row(k: int) -> dict:
    """Task columns of task k (deterministic, distinct per task)."""
    return {
        "task_id": f"random-s0-{k:04d}",
        "family": "random",
        "kind": "random",
        "index": k,
        "seed": 0,
        "start_q_deg": " ".join(f"{v:.6g}" for v in (k, 30.0, 90.0, -35.0, -97.0, 22.0 + k)),
        "angle_deg": 10.0 + 7.5 * k,
        "axis": "0 0 1",
        "translation": f"{0.01 * k:.6g} 0 0",
        "translation_m": 0.01 * k,
        "start_cos": 0.7,
        "goal_cos": 0.6,
        "noise_seed": 1000 + 17 * k,
        "noise_px": 0.5,
        "latency_frames": 1,
        "drop_prob": 0,
        "outlier_prob": 0,
        "identification_noise_px": 0.5,
        "bump_camera": 2,
        "bump_translation_m": "0 0 0",
        "bump_rotation_deg": "0 0 0",
        "joint_lag_s": 0,
    }


def run_row(k: int, law: str, *, status="converged", t_conv=None, err=None, **extra) -> dict:
    conv = status == "converged"
    row = {
        **task_row(k),
        "law": law,
        "label": f"random-s0-{k:04d}:{law}",
        "scenario": "roll180",
        "controller": law,
        "status": status,
        "converged": conv,
        "time_to_converge_s": (8.0 + 0.25 * k if t_conv is None else t_conv) if conv else "",
        "final_marker_error_mm": (1.0 + 0.01 * k if conv else 30.0 + k) if err is None else err,
        "final_image_error_px": 0.5 if conv else 12.0,
        "min_visibility_cosine": 0.6,
        "occluded_frames": 0,
        "out_of_image_frames": 0,
        "nan_commands": 0,
        "max_joint_speed_rad_s": 0.5,
        "center_path_deviation_mm": 1.0 + 0.1 * k,
        "sim_time_s": 12.0,
        "wall_time_s": 1.0,
        "realtime_factor": 12.0,
        "controller_step_us_median": 600.0,
        "guarded_frames": 0 if law == "direct_two" else "",
        "controller_status": "ok",
        "projective_model_source": "cache",
        "returncode": 0,
        "error": "",
        "overrides": "sensor.noise_px=0.5",
        "out_dir": f"/elsewhere/runs/random-s0-{k:04d}/{law}",
    }
    row.update(extra)
    return row


def write_sweep(folder: Path, rows: list[dict], *, n=None, laws=LAWS, overrides=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    record = {
        "scenario": str(Path(SCENARIO).resolve()),
        "family": "random",
        "controllers": list(laws),
        "out": str(folder),
        "seed": 0,
        "overrides": overrides if overrides is not None else ["sensor.noise_px=0.5"],
        "n": n if n is not None else len({r["task_id"] for r in rows}),
    }
    (folder / "sweep.json").write_text(json.dumps(record))
    with (folder / "runs.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in COLUMNS})
            (folder / "runs" / r["task_id"] / r["law"]).mkdir(parents=True, exist_ok=True)
    return folder


def good_rows(n=20, laws=LAWS):
    return [run_row(k, law) for k in range(n) for law in laws]


# Task indices made worse on purpose for direct_two in the "worse" sweep.
STALLED = (2, 5, 8, 11, 14, 17)
OCCLUDED = (8, 11)


def worse_rows(n=20):
    rows = []
    for k in range(n):
        for law in LAWS:
            if law == "direct_two" and k in STALLED:
                occ = 40 if k in OCCLUDED else 0
                rows.append(run_row(k, law, status="not_converged", occluded_frames=occ))
            else:
                rows.append(run_row(k, law))
    return rows


def compare(base, new, tmp_path, *args):
    """main(["compare", ...]) -> (exit code, compare.json or None)."""
    out = tmp_path / "cmp"
    rc = main(["compare", str(base), str(new), "--out", str(out), *args])
    record = json.loads((out / "compare.json").read_text()) if rc in (0, 3) else None
    return rc, record


# ----------------------------------------------------------------------------- known answers


def test_identical_sweeps_show_no_difference_and_exit_0(tmp_path, capsys):
    rows = good_rows()
    base = write_sweep(tmp_path / "base", rows)
    new = write_sweep(tmp_path / "new", rows)
    rc, rec = compare(base, new, tmp_path)
    assert rc == 0
    assert rec["exit_code"] == 0 and rec["regressions"] == [] and rec["notes"] == []
    assert rec["fail_on"] == parse_fail_on(DEFAULT_FAIL_ON)
    for law in LAWS:
        s = rec["laws"][law]
        assert s["tasks"] == 20
        assert s["success"] == {
            **s["success"],
            "both": 20,
            "only_base": 0,
            "only_new": 0,
            "neither": 0,
            "mcnemar_p": 1.0,
        }
        assert s["changed"] == [] and all(v == [] for v in s["moved"].values())
        for d in s["paired"].values():
            assert d["n"] == 20
            assert d["median_diff"] == 0 and d["ci_low"] == 0 and d["ci_high"] == 0
            assert d["wilcoxon_p"] == 1.0
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "## Verdict: no regression (exit 0)" in md
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 5000
    assert "no regression" in capsys.readouterr().out


def test_a_law_made_worse_exits_3_and_lists_its_tasks(tmp_path, capsys):
    base = write_sweep(tmp_path / "base", good_rows())
    new = write_sweep(tmp_path / "new", worse_rows())
    rc, rec = compare(base, new, tmp_path)
    assert rc == 3 and rec["exit_code"] == 3
    stalled = [f"random-s0-{k:04d}" for k in STALLED]
    occluded = [f"random-s0-{k:04d}" for k in OCCLUDED]
    tripped = {(r["law"], r["rule"]): r for r in rec["regressions"]}
    # 6 discordant tasks, all lost: p = 2 * (1/2)**6.
    assert set(tripped) == {("direct_two", "success_drop"), ("direct_two", "new_occluded")}
    assert tripped[("direct_two", "success_drop")]["value"] == pytest.approx(2 * 0.5**6)
    assert tripped[("direct_two", "success_drop")]["tasks"] == stalled
    assert tripped[("direct_two", "new_occluded")]["tasks"] == occluded
    two = rec["laws"]["direct_two"]
    assert two["success"]["only_base"] == 6 and two["success"]["both"] == 14
    assert [t["task_id"] for t in two["changed"]] == stalled
    assert {t["new_status"] for t in two["changed"]} == {"not_converged"}
    assert rec["laws"]["pbvs"]["changed"] == []  # the other law is untouched
    # The paired metrics are on the 14 tasks converged on both sides, unchanged there.
    assert two["paired"]["time_to_converge_s"]["n"] == 14
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "## Verdict: regression (exit 3)" in md
    for t in stalled:
        assert t in md
    out = capsys.readouterr().out
    assert "REGRESSION direct_two [success_drop]" in out and ", ".join(stalled) in out
    # Links go from the output folder to both run folders.
    t = two["changed"][0]
    out_dir = tmp_path / "cmp"
    assert (out_dir / t["base_run"]).resolve() == (base / "runs" / stalled[0] / "direct_two")
    assert (out_dir / t["new_run"]).resolve() == (new / "runs" / stalled[0] / "direct_two")
    assert f"[base]({t['base_run']})" in md


def test_fail_on_rules_choose_the_verdict(tmp_path):
    base = write_sweep(tmp_path / "base", good_rows())
    new = write_sweep(tmp_path / "new", worse_rows())
    assert compare(base, new, tmp_path, "--fail-on", "none")[0] == 0
    rc, rec = compare(base, new, tmp_path, "--fail-on", "success_drop:0.01")
    assert rc == 0  # p = 0.03125 is not < 0.01
    assert rec["notes"] and "6 tasks converged on BASE only" in rec["notes"][0]
    rc, rec = compare(base, new, tmp_path, "--fail-on", "lost:6")
    assert rc == 3 and rec["regressions"][0]["value"] == 6
    assert compare(base, new, tmp_path, "--fail-on", "lost:7")[0] == 0
    assert compare(base, new, tmp_path, "--fail-on", "new_occluded:3")[0] == 0
    # --law restricts: pbvs alone did not get worse.
    assert compare(base, new, tmp_path, "--law", "pbvs")[0] == 0
    rc, rec = compare(base, new, tmp_path, "--law", "direct_two")
    assert rc == 3 and list(rec["laws"]) == ["direct_two"]


def test_a_nan_command_or_a_failed_run_on_new_is_a_regression(tmp_path):
    base = write_sweep(tmp_path / "base", good_rows(5))
    rows = good_rows(5)
    rows[3]["nan_commands"] = 2  # task 1, pbvs: still converged
    new = write_sweep(tmp_path / "new", rows)
    rc, rec = compare(base, new, tmp_path)
    assert rc == 3
    assert [(r["law"], r["rule"], r["tasks"]) for r in rec["regressions"]] == [
        ("pbvs", "nan", ["random-s0-0001"])
    ]
    rows = good_rows(5)
    rows[4] = run_row(2, "direct_two", status="error", err="", error="timeout after 1 s")
    new = write_sweep(tmp_path / "new2", rows)
    # One lost task of five is not significant, but a failed run is a regression by default.
    old_default = "success_drop:0.05,new_occluded:1,nan:1"
    assert compare(base, new, tmp_path, "--fail-on", old_default)[0] == 0
    for fail_on in ((), ("--fail-on", "errors:1"), ("--fail-on", "default")):
        rc, rec = compare(base, new, tmp_path, *fail_on)
        assert rc == 3 and [(r["law"], r["rule"]) for r in rec["regressions"]] == [
            ("direct_two", "errors")
        ]
        assert rec["regressions"][0]["tasks"] == ["random-s0-0002"]


def test_a_new_sweep_whose_every_run_failed_is_a_regression_by_default(tmp_path, capsys):
    base = write_sweep(tmp_path / "base", good_rows(2))
    rows = [
        run_row(k, law, status="error", err="", error="timeout after 0.01 s", returncode="")
        for k in range(2)
        for law in LAWS
    ]
    new = write_sweep(tmp_path / "new", rows)
    rc, rec = compare(base, new, tmp_path)
    assert rc == 3
    assert sorted((r["law"], r["rule"], r["value"]) for r in rec["regressions"]) == [
        ("direct_two", "errors", 2),
        ("pbvs", "errors", 2),
    ]
    # Both sides failing on the same task is no regression (nothing got worse).
    assert compare(new, new, tmp_path)[0] == 0


def test_slower_trips_when_the_interval_of_the_median_change_is_above_the_threshold(tmp_path):
    base = write_sweep(tmp_path / "base", good_rows(12))
    new_rows = [
        run_row(k, law, t_conv=8.0 + 0.25 * k + (2.0 + 0.1 * k if law == "pbvs" else 0.0))
        for k in range(12)
        for law in LAWS
    ]
    new = write_sweep(tmp_path / "new", new_rows)
    rc, rec = compare(base, new, tmp_path, "--fail-on", "slower:1.5")
    assert rc == 3
    assert [(r["law"], r["rule"]) for r in rec["regressions"]] == [("pbvs", "slower")]
    d = rec["laws"]["pbvs"]["paired"]["time_to_converge_s"]
    changes = 2.0 + 0.1 * np.arange(12)
    assert d["median_diff"] == pytest.approx(np.sort(changes)[5:7].mean())
    assert 2.0 <= d["ci_low"] <= d["median_diff"] <= d["ci_high"] <= 3.1
    assert d["wilcoxon_p"] == pytest.approx(2 / 2**12)  # all 12 positive: exact p
    assert compare(base, new, tmp_path, "--fail-on", "slower:2.5")[0] == 0


def test_two_laws_of_one_sweep_compare_with_law_pairs(tmp_path):
    rows = [run_row(k, "direct_two") for k in range(10)]
    rows += [
        run_row(k, "pbvs", status="not_converged" if k < 7 else "converged") for k in range(10)
    ]
    one = write_sweep(tmp_path / "one", rows)
    rc, rec = compare(one, one, tmp_path, "--law", "direct_two:pbvs")
    assert rc == 3  # 7 lost of 10: p = 2 / 2**7
    s = rec["laws"]["direct_two -> pbvs"]
    assert s["success"]["only_base"] == 7
    assert s["changed"][0]["new_run"].endswith("runs/random-s0-0000/pbvs/")
    assert s["changed"][0]["base_run"].endswith("runs/random-s0-0000/direct_two/")


# Plugin laws are named ``package.module:Class``: --law resolves its items against the laws
# present, so such a name is one law and a pair of them splits at the one ':' between two laws.
PLUGIN_A, PLUGIN_B = "pkg.mod:Cls", "pkg.mod:Other"


def plugin_sweep(folder: Path) -> Path:
    """direct_two and PLUGIN_A converge on all 10 tasks, PLUGIN_B on tasks 6..9 only."""
    rows = [run_row(k, law) for k in range(10) for law in ("direct_two", PLUGIN_A)]
    rows += [
        run_row(k, PLUGIN_B, status="not_converged" if k < 6 else "converged") for k in range(10)
    ]
    return write_sweep(folder, rows, laws=("direct_two", PLUGIN_A, PLUGIN_B))


@pytest.mark.parametrize(
    "spec, name, lost",
    [
        (PLUGIN_A, PLUGIN_A, 0),
        (PLUGIN_B, PLUGIN_B, 0),
        (f"{PLUGIN_A}:{PLUGIN_B}", f"{PLUGIN_A} -> {PLUGIN_B}", 6),
        (f" {PLUGIN_A} : {PLUGIN_B} ", f"{PLUGIN_A} -> {PLUGIN_B}", 6),
        (f"direct_two:{PLUGIN_B}", f"direct_two -> {PLUGIN_B}", 6),
        (f"{PLUGIN_B}:{PLUGIN_A}", f"{PLUGIN_B} -> {PLUGIN_A}", 0),
    ],
)
def test_law_names_with_a_colon_are_one_law_or_split_between_two(spec, name, lost, tmp_path):
    one = plugin_sweep(tmp_path / "one")
    rc, rec = compare(one, one, tmp_path, "--law", spec)
    assert rc == (3 if lost else 0)  # 6 lost of 10: McNemar p = 2 / 2**6 < 0.05
    assert list(rec["laws"]) == [name]
    assert rec["laws"][name]["success"]["only_base"] == lost


def test_two_law_items_with_colons_in_one_spec(tmp_path):
    one = plugin_sweep(tmp_path / "one")
    rc, rec = compare(one, one, tmp_path, "--law", f"{PLUGIN_A},direct_two:{PLUGIN_A}")
    assert rc == 0 and list(rec["laws"]) == [PLUGIN_A, f"direct_two -> {PLUGIN_A}"]


@pytest.mark.parametrize(
    "base_laws, new_laws, spec, message",
    [
        (
            ("direct_two", PLUGIN_A),
            ("direct_two", PLUGIN_A),
            "pkg.mod:Nope",
            "--law: 'pkg.mod:Nope' is neither a law nor a pair BASE_LAW:NEW_LAW of the laws "
            f"present (BASE: direct_two, {PLUGIN_A}; NEW: direct_two, {PLUGIN_A})",
        ),
        (
            ("direct_two", PLUGIN_A),
            ("direct_two", PLUGIN_A),
            f"{PLUGIN_A}:pbvs",
            f"--law: '{PLUGIN_A}:pbvs' is neither a law nor a pair",
        ),
        (
            ("a", "a:b"),
            ("b:c", "c"),
            "a:b:c",
            "--law: 'a:b:c' is ambiguous (a -> b:c or a:b -> c; BASE: a, a:b; NEW: b:c, c)",
        ),
        (("direct_two", PLUGIN_A), ("direct_two",), PLUGIN_A, f"--law: {PLUGIN_A} is not in NEW"),
        (("direct_two",), ("direct_two",), "direct_two,", "--law: expected NAME or BASE_LAW"),
    ],
)
def test_unknown_or_ambiguous_law_items_exit_2_listing_the_laws(
    base_laws, new_laws, spec, message, tmp_path, capsys
):
    base = write_sweep(tmp_path / "base", good_rows(4, base_laws), laws=base_laws)
    new = write_sweep(tmp_path / "new", good_rows(4, new_laws), laws=new_laws)
    rc, _ = compare(base, new, tmp_path, "--law", spec)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and message in err[0], err


# ----------------------------------------------------------------------------- refusals (exit 2)


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda rows: rows[:-2], "tasks: random-s0-0019 (direct_two) is in BASE and not in NEW"),
        (
            lambda rows: [*rows, run_row(20, "direct_two"), run_row(20, "pbvs")],
            "tasks: random-s0-0020 (direct_two) is in NEW and not in BASE",
        ),
        (
            lambda rows: [{**r, "noise_seed": 7} if r["index"] == 4 else r for r in rows],
            "random-s0-0004: noise_seed differs (1068 in BASE, 7 in NEW)",
        ),
        (
            lambda rows: [{**r, "seed": 1} if r["index"] == 0 else r for r in rows],
            "random-s0-0000: seed differs",
        ),
        (
            lambda rows: [{**r, "axis": "0 1 0"} if r["index"] == 3 else r for r in rows],
            "random-s0-0003: axis differs ([0 0 1] in BASE, [0 1 0] in NEW)",
        ),
        (lambda rows: [{**r, "noise_px": 1.0} for r in rows], "random-s0-0000: noise_px differs"),
        (
            lambda rows: [{**r, "bump_rotation_deg": "0 0 5"} for r in rows],
            "random-s0-0000: bump_rotation_deg differs",
        ),
        (
            lambda rows: [{**r, "law": "mono_ibvs"} for r in rows if r["law"] == "pbvs"],
            "--law: no law in both sweeps (BASE: direct_two, pbvs; NEW: mono_ibvs)",
        ),
    ],
)
def test_mismatched_task_sets_seeds_or_faults_exit_2_naming_the_first(
    change, message, tmp_path, capsys
):
    base = write_sweep(tmp_path / "base", good_rows())
    new = write_sweep(tmp_path / "new", change(good_rows()))
    rc, _ = compare(base, new, tmp_path)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "cmp" / "compare.json").exists()


def test_the_same_task_in_other_number_formats_pairs(tmp_path):
    """A re-export with other digits (e.g. from another store) is the same task."""
    rows = good_rows(4)
    other = [
        {**r, "angle_deg": f"{float(r['angle_deg']):.12e}", "axis": "0.0 0.0 1.0000001"}
        for r in rows
    ]
    base = write_sweep(tmp_path / "base", rows)
    new = write_sweep(tmp_path / "new", other)
    assert compare(base, new, tmp_path)[0] == 0


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda r: r.update(status="finished"),
            "line 4 (random-s0-0001:direct_two): status: 'finished'",
        ),
        (
            lambda r: r.update(final_marker_error_mm="12 mm"),
            "line 4 (random-s0-0001:direct_two): final_marker_error_mm: not a number ('12 mm')",
        ),
        (lambda r: r.update(occluded_frames="2.5"), "occluded_frames: not a number ('2.5')"),
        (lambda r: r.update(time_to_converge_s=""), "time_to_converge_s: empty in a converged run"),
        (lambda r: r.update(converged=False), "converged: False with status converged"),
        (
            lambda r: r.update(status="diverged", time_to_converge_s=""),
            "converged: True with status diverged",
        ),
        (lambda r: r.update(task_id="random-s0-0000", law="direct_two"), "a second row"),
    ],
)
def test_a_malformed_row_is_reported_not_used(edit, message, tmp_path, capsys):
    rows = good_rows(3)
    edit(rows[2])
    new = write_sweep(tmp_path / "new", rows)
    with pytest.raises(UserError, match="runs.csv: ") as e:
        load_sweep(new)
    assert message in str(e.value)
    base = write_sweep(tmp_path / "base", good_rows(3))
    rc, _ = compare(base, new, tmp_path)
    assert rc == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("status", ["error", "interrupted"])
def test_a_run_that_failed_after_converging_is_read_as_the_store_keeps_it(status, tmp_path):
    # The store accepts converged true with status error / interrupted (the run
    # held its goal, then failed); compare reads such rows too.
    rows = good_rows(3)
    rows[2].update(status=status)
    assert rows[2]["converged"] in (True, "True", "true")
    _, loaded = load_sweep(write_sweep(tmp_path / "new", rows))
    assert [(r["status"], r["converged"]) for r in loaded][2] == (status, True)


def test_folders_that_are_not_sweeps_exit_2(tmp_path, capsys):
    base = write_sweep(tmp_path / "base", good_rows(2))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert compare(base, empty, tmp_path)[0] == 2
    assert "no runs.csv (not a sweep folder)" in capsys.readouterr().err
    assert compare(base, tmp_path / "missing", tmp_path)[0] == 2
    assert "not a folder" in capsys.readouterr().err
    (empty / "runs.csv").write_text("task_id,law,status\n")
    assert compare(base, empty, tmp_path)[0] == 2
    assert "no runs" in capsys.readouterr().err
    (empty / "runs.csv").write_text("task_id,law,status\nrandom-s0-0000,pbvs,converged\n")
    assert compare(base, empty, tmp_path)[0] == 2
    assert "missing column time_to_converge_s" in capsys.readouterr().err
    with pytest.raises(UserError, match="missing column time_to_converge_s"):
        load_sweep(empty)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("", "empty"),
        ("lost:0", "lost: 0 is out of range (K >= 1)"),
        ("success_drop:1", "out of range (ALPHA in (0, 1))"),
        ("success_drop:0", "out of range"),
        ("slower:-1", "out of range (S >= 0)"),
        ("lost:x", "'x' is not an integer"),
        ("lost:1.5", "'1.5' is not an integer"),
        ("nan", "nan needs a value"),
        ("speed:1", "unknown rule 'speed'"),
        ("none,lost:1", "'none' cannot be combined"),
        ("lost:1,lost:2", "lost is given twice"),
    ],
)
def test_bad_fail_on_specs_are_refused_with_one_line(spec, message, tmp_path, capsys):
    with pytest.raises(UserError, match="^--fail-on: "):
        parse_fail_on(spec)
    rows = good_rows(2)
    base = write_sweep(tmp_path / "base", rows)
    rc = main(["compare", str(base), str(base), "--fail-on", spec, "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0], err


def test_fail_on_syntax():
    default = {"success_drop": 0.05, "new_occluded": 1, "nan": 1, "errors": 1}
    assert parse_fail_on(None) == default
    assert parse_fail_on("none") == {}
    assert parse_fail_on("default,lost:2,success_drop:0.01") == {
        **default,
        "success_drop": 0.01,
        "lost": 2,
    }
    assert parse_fail_on("default,errors:3")["errors"] == 3
    assert parse_fail_on(" slower:0.5 , errors:3 ") == {"slower": 0.5, "errors": 3}


# ----------------------------------------------------------------------------- statistics


def mcnemar_by_hand(b: int, c: int) -> float:
    """Two-sided exact McNemar: twice the smaller binomial tail of Bin(b + c, 1/2), at most 1."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


@pytest.mark.parametrize("b, c", [(0, 0), (3, 0), (6, 0), (6, 1), (1, 6), (5, 5), (12, 3), (2, 9)])
def test_mcnemar_matches_the_binomial_sum(b, c):
    assert mcnemar_exact(b, c) == pytest.approx(mcnemar_by_hand(b, c), rel=1e-12)


def wilcoxon_exact_by_hand(d) -> float:
    """Two-sided exact signed-rank p: enumerate every sign assignment of the ranks of |d|."""
    d = np.asarray(d, float)
    d = d[d != 0]
    ranks = np.argsort(np.argsort(np.abs(d))) + 1  # no ties in the data used here
    w = ranks[d > 0].sum()
    n = d.size
    mean = n * (n + 1) / 4
    stats = np.array(
        [sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product((0, 1), repeat=n)]
    )
    return float(np.mean(np.abs(stats - mean) >= abs(w - mean) - 1e-9))


def test_paired_difference_against_hand_computations():
    rng = np.random.default_rng(3)
    base = rng.uniform(5, 15, size=11)
    d = np.array([0.31, -0.12, 0.55, 0.08, 0.91, -0.47, 0.26, 0.73, 0.14, -0.05, 0.62])
    r = paired_difference(base, base + d)
    assert r["n"] == 11
    assert r["median_diff"] == pytest.approx(np.sort(d)[5], abs=1e-12)
    assert r["median_base"] == pytest.approx(np.sort(base)[5])
    assert r["wilcoxon_p"] == pytest.approx(wilcoxon_exact_by_hand(d), rel=1e-9)
    # Percentile bootstrap of the median by hand: other resamples, the same interval up to the
    # spacing of the order statistics it falls on.
    idx = np.random.default_rng(11).integers(0, d.size, size=(20000, d.size))
    meds = np.median(d[idx], axis=1)
    lo, hi = np.percentile(meds, [2.5, 97.5])
    gap = np.max(np.diff(np.sort(d)))
    assert abs(r["ci_low"] - lo) <= gap and abs(r["ci_high"] - hi) <= gap
    assert r["ci_low"] <= r["median_diff"] <= r["ci_high"]
    # Non-finite pairs are dropped, not used.
    r2 = paired_difference([*base, np.nan, 1.0], [*(base + d), 2.0, np.inf])
    assert r2["n"] == 11 and r2["median_diff"] == r["median_diff"]


def test_paired_difference_degenerate_cases():
    same = paired_difference([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    assert same["median_diff"] == 0 and (same["ci_low"], same["ci_high"]) == (0, 0)
    assert same["wilcoxon_p"] == 1.0
    shift = paired_difference([1.0, 2.0, 3.0, 4.0], [1.5, 2.5, 3.5, 4.5])
    assert (shift["ci_low"], shift["ci_high"]) == (0.5, 0.5)
    assert shift["wilcoxon_p"] == pytest.approx(2 / 2**4)
    one = paired_difference([1.0], [2.0])
    assert one["median_diff"] == 1.0 and math.isnan(one["wilcoxon_p"])
    none = paired_difference([], [])
    assert none["n"] == 0 and math.isnan(none["median_diff"])


# ----------------------------------------------------------------------------- --baseline


def test_baseline_request_takes_the_baselines_tasks_and_seeds(tmp_path):
    base = write_sweep(
        tmp_path / "base",
        good_rows(4),
        overrides=["sensor.noise_px=0.5", "duration_s=14"],
    )
    given = SweepRequest(
        scenario=None,
        family=None,
        n=None,
        controllers=[],
        out=str(tmp_path / "new"),
        seed=None,
        overrides=["controller.gains.direct_two.rotation=0.1"],
        workers=2,
    )
    req = baseline_request(base, given)
    assert req.scenario == str(Path(SCENARIO).resolve())
    assert (req.family, req.n, req.seed) == ("random", 4, 0)
    assert req.controllers == list(LAWS)
    assert req.overrides == [
        "sensor.noise_px=0.5",
        "duration_s=14",
        "controller.gains.direct_two.rotation=0.1",
    ]
    assert req.workers == 2 and req.out == str(tmp_path / "new")
    # The baseline's overrides repeated on the command line are not doubled.
    again = baseline_request(base, SweepRequest(**{**given.__dict__, "overrides": req.overrides}))
    assert again.overrides == req.overrides
    one = baseline_request(base, SweepRequest(**{**given.__dict__, "controllers": ["pbvs"]}))
    assert one.controllers == ["pbvs"]
    for field, value, message in [
        ("n", 5, "--n: 5 differs from the baseline's 4"),
        ("family", "roll", "--tasks: roll differs"),
        ("seed", 1, "--seed: 1 differs"),
        ("controllers", ["mono_ibvs"], "--controllers: mono_ibvs is not in the baseline"),
        ("out", str(base), "is the baseline's folder"),
    ]:
        with pytest.raises(UserError) as e:
            baseline_request(base, SweepRequest(**{**given.__dict__, field: value}))
        assert message in str(e.value)
    short = write_sweep(tmp_path / "short", good_rows(3), n=4)
    with pytest.raises(UserError, match="3 of its 4 tasks have a run"):
        baseline_request(short, given)


@pytest.mark.parametrize(
    "args, message",
    [
        ([SCENARIO, "--n", "2", "--controllers", "pbvs"], "--tasks: required (or --baseline DIR)"),
        ([SCENARIO, "--tasks", "random", "--controllers", "pbvs"], "--n: required"),
        ([SCENARIO, "--tasks", "random", "--n", "2"], "--controllers: required"),
        (["--tasks", "random", "--n", "2", "--controllers", "pbvs"], "scenario: required"),
        (
            [
                SCENARIO,
                "--tasks",
                "random",
                "--n",
                "2",
                "--controllers",
                "pbvs",
                "--fail-on",
                "none",
            ],
            "--fail-on: only with --baseline DIR",
        ),
        (["--baseline", "BASE", "--fail-on", "lost:0"], "--fail-on: lost: 0 is out of range"),
        (["--baseline", "BASE", "--n", "3"], "--n: 3 differs from the baseline's 2"),
    ],
)
def test_sweep_requests_without_or_with_a_baseline_are_checked_before_any_run(
    args, message, tmp_path, capsys
):
    base = write_sweep(tmp_path / "base", good_rows(2))
    args = [str(base) if a == "BASE" else a for a in args]
    rc = main(["sweep", *args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- a real comparison


def test_a_gain_that_stalls_the_tasks_is_a_regression_of_a_real_sweep(tmp_path, capsys):
    """Two real 3-task sweeps of direct_two on the same tasks and seeds: gains 0.5 (converge
    in about 10 s) against 0.1 (still tens of mm away at 14 s). 3 tasks cannot make a
    significant McNemar drop (p = 0.25), so the rule is lost:1."""
    base = tmp_path / "base"
    run_sweep(
        SweepRequest(
            scenario=SCENARIO,
            family="random",
            n=3,
            controllers=["direct_two"],
            out=str(base),
            workers=2,
            overrides=["sensor.noise_px=0.5", "duration_s=14"],
            progress=False,
        )
    )
    base_rows = read_rows(base / "runs.csv")
    assert [r["status"] for r in base_rows] == ["converged"] * 3
    new = tmp_path / "new"
    slow = [
        "--set",
        "controller.gains.direct_two.translation=0.1",
        "--set",
        "controller.gains.direct_two.rotation=0.1",
    ]
    args = ["--baseline", str(base), *slow, "--workers", "2", "--quiet", "--out", str(new)]
    capsys.readouterr()
    rc = main(["sweep", *args, "--fail-on", "lost:1"])
    out = capsys.readouterr().out
    assert rc == 3, out
    stalled = sorted(r["task_id"] for r in base_rows)
    new_rows = read_rows(new / "runs.csv")
    assert sorted(r["task_id"] for r in new_rows) == stalled
    assert all(r["status"] == "not_converged" for r in new_rows)
    assert "REGRESSION direct_two [lost]: 3 tasks converged on BASE and not on NEW: " in out
    assert ", ".join(stalled) in out
    rec = json.loads((new / "compare" / "compare.json").read_text())
    assert rec["regressions"][0]["tasks"] == stalled
    assert rec["request_differences"]["overrides"]["new"][-1].endswith("rotation=0.1")
    md = (new / "compare" / "compare.md").read_text()
    for t in stalled:
        assert f"../../base/runs/{t}/direct_two/" in md
    # The same folders with the default rules: not significant, said in a note; exit 0.
    assert main(["compare", str(base), str(new), "--out", str(tmp_path / "c")]) == 0
    assert "note: direct_two: 3 tasks converged on BASE only" in capsys.readouterr().out
