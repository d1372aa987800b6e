"""A real run's log read by channel and row names only, its units, and the README's key list.

The values read by name are checked against independent computations from the
scenario (start joints, camera projections of the markers at the logged start
and goal poses, the face's visibility cosine, the sensor's capture times).
"""

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from projservo_drake.analysis.figures import Run
from projservo_drake.logs import load_log
from projservo_drake.scenario import load_scenario
from projservo_drake.simulate import run_scenario
from projservo_drake.systems.log_channels import log_markdown
from projservo_drake.world import cameras_of

ROOT = Path(__file__).parent.parent
ROLL180 = ROOT / "diagrams" / "roll180.yaml"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 1 s direct_two run of roll180 (the README's log), read back from its folder."""
    out = tmp_path_factory.mktemp("logs") / "run"
    scenario = load_scenario(ROLL180, overrides=["duration_s=1.0"])
    run_scenario(scenario, out_dir=out)
    return out, scenario, load_log(out)


def _markers_W(X_WT, p_TM):
    return X_WT[:3, :3] @ p_TM + X_WT[:3, 3:4]


def test_units_of_the_keys(run):
    _, _, log = run
    expected = {
        "t": "s",
        "monitor_q": "rad",
        "monitor_joint_speed": "rad/s",
        "monitor_command": "rad/s",
        "monitor_marker_error_m": "m",
        "monitor_image_error_px": "px",
        "monitor_true_px": "px",
        "monitor_centre": "m",
        "monitor_visibility_cosine": "1",
        "observation_t": "s",
        "guidance_t": "s",
        "q_start": "rad",
        "p_TM": "m",
        "image_size": "px",
    }
    for key, unit in expected.items():
        assert log.unit(key) == unit, key
    assert log.unit("observations", "cam2/v/marker_3") == "px"
    assert log.unit("observations", "cam1/valid/marker_0") == "flag"
    assert log.unit("observations", "t_capture") == "s"
    assert log.unit("guidance", "theta_s") == "rad"
    assert log.unit("guidance", "tau") == "proj"
    assert log.unit("guidance", "de_ref/theta_r") == "rad/s"
    assert log.unit("goal_observation", "cam1/u/marker_5") == "px"


def test_values_by_name_match_independent_computations(run):
    _, scenario, log = run
    q1 = log.series("monitor_q", "joint1")
    assert q1[0] == pytest.approx(np.radians(scenario.task.start_q_deg[0]), abs=1e-6)
    for j in range(6):
        assert log.series("monitor_q", f"joint{j + 1}")[0] == pytest.approx(
            np.radians(scenario.task.start_q_deg[j]), abs=1e-6
        )
    cams = cameras_of(scenario)[:2]
    p_W = _markers_W(log["X_WT_start"], log["p_TM"])
    X_F = log["X_WT_start"] @ log["X_TF"]
    normal, centre = X_F[:3, 2], X_F[:3, 3]
    for k, cam in enumerate(cams, start=1):
        uv, _ = cam.project(p_W)
        for i in range(uv.shape[1]):
            u = log.series("monitor_true_px", f"cam{k}/u/marker_{i}")[0]
            v = log.series("monitor_true_px", f"cam{k}/v/marker_{i}")[0]
            assert (u, v) == pytest.approx(tuple(uv[:, i]), abs=1e-6)
        d = cam.p_WC - centre
        cosine = normal @ d / np.linalg.norm(d)
        assert log.series("monitor_visibility_cosine", f"cam{k}")[0] == pytest.approx(
            cosine, abs=1e-6
        )
        # The goal images: the markers at the goal pose, within the goal frames' noise.
        uv_goal, _ = cam.project(_markers_W(log["X_WT_goal"], log["p_TM"]))
        for i in np.flatnonzero(log["on_face"]):
            u = log.series("goal_observation", f"cam{k}/u/marker_{i}")
            assert u == pytest.approx(uv_goal[0, i], abs=1.0)
    # Capture times: the loggers sample at the frame times before that frame's update, so
    # a sample at t shows the frame delivered over (t - 1/rate, t): the capture made
    # latency_frames frames before that.
    rate, lat = scenario.sensor.rate_hz, scenario.sensor.latency_frames
    t = log.time("observations")
    tc = log.series("observations", "t_capture")
    late = t >= (lat + 1) / rate - 1e-9
    np.testing.assert_allclose(tc[late], t[late] - (lat + 1) / rate, atol=1e-9)
    assert np.all(tc[~late] < 0) and late.sum() > 20
    # The guidance describes the frames the controller used.
    g_t = log.series("guidance", "t_capture")
    ok = log.series("guidance", "status") == 0
    assert ok.sum() > 10 and np.all(np.isin(np.round(g_t[ok] * rate), np.round(tc * rate)))


def test_table_and_csv_carry_the_units(run, tmp_path):
    _, _, log = run
    cols = log.table("monitor_q", "monitor_visibility_cosine")
    assert list(cols)[:3] == ["t", "monitor_q[joint1]", "monitor_q[joint2]"]
    np.testing.assert_array_equal(
        cols["monitor_visibility_cosine[cam2]"], log.series("monitor_visibility_cosine", "cam2")
    )
    path = log.to_csv(tmp_path / "q.csv", "monitor_q")
    header = path.read_text().splitlines()[0].split(",")
    assert header[0] == "t (s)" and header[1] == "monitor_q[joint1] (rad)"


def test_a_log_without_its_description_still_reads_by_name(run, tmp_path):
    """Logs written before the schema (LOG_VERSION 1): figures.Run names their rows."""
    out, _, log = run
    old = tmp_path / "old"
    shutil.copytree(out, old)
    arrays = {k: v for k, v in dict(np.load(old / "log.npz")).items() if k != "schema_json"}
    np.savez_compressed(old / "log.npz", **arrays)
    new, legacy = Run(out), Run(old)
    assert not load_log(old).schema.channels
    for c in (0, 1):
        np.testing.assert_array_equal(legacy.true_px(c), new.true_px(c))
        np.testing.assert_array_equal(legacy.goal_px(c), new.goal_px(c))
        np.testing.assert_array_equal(legacy.image_error(c), new.image_error(c))
    np.testing.assert_array_equal(legacy.guidance()[1]["theta_s"], new.guidance()[1]["theta_s"])
    assert legacy.log.unit("monitor_q") == "rad"


def test_readme_lists_every_key_of_a_direct_two_log(run):
    """README "Run logs" is the table log_markdown prints for this run (regenerate it with
    ``python -m projservo_drake.systems.log_channels RUN_DIR``)."""
    _, _, log = run
    readme = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- log-keys:begin -->\n(.*?)\n<!-- log-keys:end -->", readme, re.S)
    assert m, "README has no log-keys block"
    assert m.group(1).strip() == log_markdown(log).strip()


def test_a_failed_run_in_a_reused_folder_leaves_none_of_the_earlier_runs_files(tmp_path):
    import json

    from projservo_drake.errors import ScenarioError

    s = load_scenario(ROLL180, overrides=["duration_s=1", "arm_interface.kind=kinematic"])
    run_scenario(s, out_dir=tmp_path)  # direct_two: a log and the identified model
    assert (tmp_path / "log.npz").is_file() and (tmp_path / "projective_model.npz").is_file()
    with pytest.raises(ScenarioError):
        run_scenario(s, controller="no_such_law", out_dir=tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "error" and "no_such_law" in (tmp_path / "error.txt").read_text()
    assert not (tmp_path / "log.npz").exists()
    assert not (tmp_path / "projective_model.npz").exists()
    with pytest.raises(FileNotFoundError):
        load_log(tmp_path)


def test_results_files_get_the_mode_a_plain_open_gives(tmp_path):
    import os

    from projservo_drake.logs import atomic_write_bytes

    old = os.umask(0o027)
    try:
        atomic_write_bytes(tmp_path / "a.json", b"{}")
        (tmp_path / "b.json").write_bytes(b"{}")
    finally:
        os.umask(old)
    mode = (tmp_path / "a.json").stat().st_mode & 0o777
    assert mode == (tmp_path / "b.json").stat().st_mode & 0o777 == 0o640
