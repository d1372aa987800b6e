"""Every script of benchmarks/ runs in its smoke mode (``--smoke --json``): a short, small
version that still prints its table and, last, its JSON object with the full run's keys.

As Drake smoke-tests its examples: the figures are not judged (they are timings, under
whatever load), only that each script runs, from another directory, and reports what it
promises.
"""

import json
import math
import os
import subprocess
import sys

import pytest

from tests.paths import BENCHMARKS, REPO

#: script -> the keys of its JSON line (its module docstring's promise)
KEYS = {
    # one row per scenario/law/variant (smoke: roll180, directTWO, the shipped default)
    "accuracy_seeds.py": {"roll180/direct_two/default"},
    "control_step.py": {
        "direct_two_step_us",
        "direct_two_step_us_reference",
        "stacked_pinv_step_us",
        "stacked_pinv_step_us_reference",
        "compile_s",
        "cache_load_s",
        "import_s",
        "compile_cpu_s",
        "cache_load_cpu_s",
        "compile_2_processes_s",
    },
    "identification.py": {"prediction_rms_px", "operator_error", "operator_error_max"},
    "loop_cost.py": {
        "realtime_factor_dynamic",
        "realtime_factor_kinematic",
        "plant_only_realtime_factor",
        "python_share",
        "wall_s_dynamic",
        "wall_s_kinematic",
        "wall_s_plant_only",
        "sim_time_s",
        "frames",
        "us_per_frame_kinematic",
        "python_us_per_frame_dynamic",
        "load_avg",
        "law",
    },
    "partition.py": {"partition_us"},
    "rendered.py": {"detection_rms_px", "realtime_factor"},
    "roll180.py": {"realtime_factor", "controller_step_us_median"},
    "sweep_throughput.py": {"local_1", "local_2", "dask_local_2", "runs_per_min_kinematic_2"},
    # one entry per scenario (smoke: roll180)
    "target_fit.py": {"roll180"},
}
#: the keys one level down, for the scripts whose top level is per scenario (or row)
INNER_KEYS = {
    "accuracy_seeds.py": {
        "runs",
        "converged",
        "occluded_runs",
        "final_image_error_px",
        "final_marker_error_mm",
        "min_visibility_cosine",
        "time_to_converge_s",
        "handover_time_s",
        "failed_seeds",
        "statuses",
    },
    "identification.py": {"0.5"},  # one noise level in smoke mode
    "target_fit.py": {
        f"{vs}_{target}"
        for vs in ("truth", "floor", "noise")
        for target in ("triangulated", "fitted")
    },
}


def test_every_benchmark_script_has_a_smoke_test():
    assert {p.name for p in BENCHMARKS.glob("*.py")} == set(KEYS)


def _numbers(value):
    """The numbers of a JSON value (nested dicts and lists; names and nulls left out)."""
    if isinstance(value, dict):
        return [x for v in value.values() for x in _numbers(v)]
    if isinstance(value, list):
        return [x for v in value for x in _numbers(v)]
    if isinstance(value, str) or value is None:
        return []
    return [value]


def _run_smoke(script: str, tmp_path, *flags):
    """The benchmark script run with ``--smoke --json`` (and flags) in tmp_path; its result."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    r = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), "--smoke", "--json", *flags],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.mark.parametrize("script", sorted(KEYS))
def test_benchmark_runs_in_smoke_mode(script, tmp_path):
    r = _run_smoke(script, tmp_path)
    lines = r.stdout.strip().splitlines()
    assert len(lines) >= 3, r.stdout  # the table, then the JSON line
    result = json.loads(lines[-1])
    assert set(result) == KEYS[script]
    values = [x for v in result.values() for x in _numbers(v)]
    assert values and all(isinstance(x, (int, float)) and math.isfinite(x) for x in values), result
    if script in INNER_KEYS:
        assert all(set(v) == INNER_KEYS[script] for v in result.values()), result
    assert not list(tmp_path.iterdir())  # nothing written into the working directory


def test_loop_cost_profile_names_the_blocks(tmp_path):
    """loop_cost.py --profile adds the kinematic loop's microseconds a frame by system and
    callback: the loop's Python blocks are there, and with Drake's rest they add up to the
    profiled run's wall time (no callback counted twice)."""
    r = _run_smoke("loop_cost.py", tmp_path, "--profile")
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(result) == KEYS["loop_cost.py"] | {"profile_us_per_frame_kinematic"}
    profile = result["profile_us_per_frame_kinematic"]
    systems = {key.split("/")[0] for key in profile}
    assert {"stereo_sensor", "ground_truth_monitor", "kinematic_joints", "drake"} <= systems
    assert all(math.isfinite(us) and us >= 0 for us in profile.values()), profile
    line = next(x for x in r.stdout.splitlines() if x.startswith("kinematic loop, profiled"))
    total = float(line.split(":")[1].split("us")[0])
    assert sum(profile.values()) == pytest.approx(total, abs=1.0)
