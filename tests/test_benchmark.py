"""The paper's section-6 benchmark on the 180° roll: outcomes per law, decay, centre path.

Full-length runs of the real scenario (20 s simulated, stop when converged),
four laws and two extra directTWO gains, each in its own process. The numbers
in the comments were measured on roll180.yaml with 0.5 px noise.
"""

import json
import os
import re

import numpy as np
import pytest
from PIL import Image

from projservo_drake.analysis import figures
from projservo_drake.analysis.benchmark import (
    VARIANT_FILES,
    VARIANTS,
    gain_overrides,
    summarise_run,
)
from projservo_drake.analysis.metrics import METRIC_KEYS
from projservo_drake.batch import Job, run_job, run_jobs
from projservo_drake.cli import main
from projservo_drake.logs import load_log
from projservo_drake.scenario import load_scenario
from projservo_drake.world import (
    cameras_of,
    face_normal_and_centre,
    kinematic_plant,
    marker_positions,
)
from tests.paths import DIAGRAMS, REPO, ROLL180

LAWS = ("direct_two", "stacked_pinv", "blockwise_pinv", "euclidean_points")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """`projservo benchmark` on roll180 with four laws, publishing to a docs folder; rows by
    label."""
    out, docs = tmp_path_factory.mktemp("bench"), tmp_path_factory.mktemp("docs")
    args = ["benchmark", ROLL180, "--controllers", ",".join(LAWS), "--no-variants"]
    assert main(args + ["--workers", "2", "--out", str(out), "--quiet", "--docs", str(docs)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    return out, {r["label"]: r for r in summary["runs"]}, docs


@pytest.fixture(scope="module")
def gains(bench, tmp_path_factory):
    """directTWO rows by gain: 0.5 (the benchmark's), 1.0 and 2.0."""
    out = tmp_path_factory.mktemp("gains")
    jobs = [Job(ROLL180, gain_overrides(g), str(out / f"gain_{g}"), label=str(g)) for g in (1, 2)]
    rows = {0.5: bench[1]["direct_two"]}
    for g, row in zip((1.0, 2.0), run_jobs(jobs, workers=2, progress=False)):
        rows[g] = summarise_run(row)
    return rows


def test_variant_files_are_roll180_with_their_overrides():
    for label, file in VARIANT_FILES.items():
        variant = load_scenario(os.path.join(DIAGRAMS, file))
        expected = load_scenario(ROLL180, overrides=VARIANTS[label])
        assert variant.name == file.removesuffix(".yaml")
        variant.name = expected.name
        assert variant == expected, label


def test_run_job_returns_a_failed_row_and_never_raises(tmp_path):
    bad = run_job(Job(ROLL180, ["controller.name=nope"], str(tmp_path / "bad"), label="bad"))
    assert bad["status"] == "error" and bad["returncode"] == 2
    assert "controller.name" in bad["error"] and bad["label"] == "bad"
    slow = run_job(Job(ROLL180, [], str(tmp_path / "slow")), timeout_s=0.5)
    assert slow["status"] == "error" and slow["returncode"] is None
    assert "timeout" in slow["error"] and slow["label"] == "slow"


def test_benchmark_writes_the_summary_and_the_figures(bench):
    out, rows, _ = bench
    assert list(rows) == list(LAWS)
    table = (out / "summary.md").read_text()
    assert "| law | status |" in table
    for law in LAWS:
        assert f"| {law} | {rows[law]['status']} |" in table
        assert (out / law / "metrics.json").is_file()
    names = {p.name for p in (out / "figures").glob("*.png")}
    assert {
        "fig05_classical_image_trajectories.png",
        "fig08_direct_image_trajectories.png",
        "fig08_direct_centre_paths.png",
        "fig09_centre_path_gains.png",
        "fig10_control_errors_direct_two.png",
        "fig12_image_errors.png",
        "fig13_joint_trajectories.png",
        "trajectory_linear.png",
        "trajectory_translation-first.png",
        "all_laws_visibility.png",
    } <= names
    # No directTHREE run, so no Fig 11; no law beyond the paper's, so no comparison figure.
    assert "fig11_control_errors_direct_three.png" not in names
    assert "comparison_laws_image_trajectories.png" not in names
    for name in names:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class Truth:
    """A results folder's ground truth recomputed from its logged joints: Drake's kinematics of
    its scenario's models and its true cameras (nothing of the monitor or the figures)."""

    def __init__(self, folder):
        self.s = load_scenario(folder / "scenario.yaml")
        self.log = load_log(folder)
        plant, body, self.tool = kinematic_plant(self.s.models)
        ctx = plant.CreateDefaultContext()
        self.cams = cameras_of(self.s)[:2]
        self.t = self.log["t"]
        self.poses = []
        for q in self.log["monitor_q"].T:
            plant.SetPositions(ctx, q)
            self.poses.append(plant.EvalBodyPoseInWorld(ctx, body).GetAsMatrix4())
        self.on_face = self.tool.on_face

    def centre(self, X):
        """A_c, the centroid of the face markers (3,)."""
        return marker_positions(X, self.tool)[:, self.on_face].mean(axis=1)

    def centre_line_deviation(self):
        """(T,) distance of A_c from its straight start-goal segment (m)."""
        a, b = self.centre(self.log["X_WT_start"]), self.centre(self.log["X_WT_goal"])
        out = []
        for X in self.poses:
            c = self.centre(X)
            s = np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
            out.append(np.linalg.norm(c - a - s * (b - a)))
        return np.array(out)

    def pixels(self, X, camera):
        return self.cams[camera].project(marker_positions(X, self.tool))[0]

    def face_turned_away(self, camera):
        """(T,) bool: the face's outward normal points away from the camera."""
        C = self.cams[camera].p_WC
        out = []
        for X in self.poses:
            n, c = face_normal_and_centre(X, self.tool)
            out.append(n @ (C - c) <= 0.0)
        return np.array(out)


@pytest.fixture
def drawn(monkeypatch):
    """The matplotlib figures the figure functions save (closed, still inspectable)."""
    figs = []
    save = figures._save

    def keep(fig, out):
        figs.append(fig)
        return save(fig, out)

    monkeypatch.setattr(figures, "_save", keep)
    return figs


def _line_data(ax):
    return [
        (np.asarray(ln.get_xdata(), float), np.asarray(ln.get_ydata(), float)) for ln in ax.lines
    ]


def test_figures_of_a_results_folder_draw_its_ground_truth(bench, tmp_path, drawn):
    """Each figure function on a classical law's folder (no generator log): its axes and lines
    against the ground truth recomputed from the logged joints."""
    out, rows, _ = bench
    folder = out / "stacked_pinv"
    truth = Truth(folder)
    T, N = len(truth.t), truth.tool.n_markers

    figures.image_trajectories([folder], tmp_path / "a.png")
    axes = drawn[-1].axes
    assert len(axes) == 2  # one row (one run), one column per camera
    for cam, ax in enumerate(axes):
        px = np.stack([truth.pixels(X, cam) for X in truth.poses], axis=-1)  # (2, N, T)
        lines = _line_data(ax)
        for i in range(N):  # the first N lines: each marker's path in this camera
            np.testing.assert_allclose(lines[i][0], px[0, i], atol=1e-6)
            np.testing.assert_allclose(lines[i][1], px[1, i], atol=1e-6)
        away = truth.face_turned_away(cam)
        assert f"face turned away in {int(away.sum())} of {T} samples" in ax.get_title()
    assert truth.face_turned_away(0).sum() > 20  # the law's detour: red samples to draw

    figures.centre_paths([folder], tmp_path / "b.png")
    a1 = drawn[-1].axes[0]
    t, d_mm = _line_data(a1)[0]
    dev = truth.centre_line_deviation() * 1e3
    np.testing.assert_allclose(t, truth.t)
    np.testing.assert_allclose(d_mm, dev, atol=1e-6)
    assert f"(max {dev.max():.1f} mm)" in a1.get_legend().get_texts()[0].get_text()

    figures.control_errors(folder, tmp_path / "c.png")
    a1, a2 = drawn[-1].axes
    c_goal = truth.centre(truth.log["X_WT_goal"])
    dist_mm = [np.linalg.norm(truth.centre(X) - c_goal) * 1e3 for X in truth.poses]
    np.testing.assert_allclose(_line_data(a1)[0][1], np.maximum(dist_mm, 1e-3), rtol=1e-9)
    # The classical law has no projective errors: three truth curves (hinge, planar, total).
    assert [len(ln.get_xdata()) for ln in a2.lines] == [T, T, T]
    R_goal = truth.log["X_WT_goal"][:3, :3]
    total = [
        np.degrees(np.arccos(np.clip((np.trace(R_goal @ X[:3, :3].T) - 1) / 2, -1, 1)))
        for X in truth.poses
    ]
    np.testing.assert_allclose(_line_data(a2)[2][1], np.maximum(total, 1e-3), atol=1e-6)

    figures.image_errors([folder], tmp_path / "d.png")
    (ax,) = drawn[-1].axes
    bold = [ln for ln in ax.lines if ln.get_linewidth() > 1.5]
    assert len(bold) == 2  # the largest error, one per camera
    for cam, ln in enumerate(bold):
        goal = truth.pixels(truth.log["X_WT_goal"], cam)
        worst = [np.linalg.norm(truth.pixels(X, cam) - goal, axis=0).max() for X in truth.poses]
        np.testing.assert_allclose(ln.get_ydata(), worst, atol=1e-6)

    figures.joint_trajectories([folder], tmp_path / "e.png")
    top, bottom = drawn[-1].axes
    q = np.degrees(truth.log["monitor_q"])
    speed = np.degrees(np.abs(truth.log.series("monitor_joint_speed", "joint3")))
    for j in range(6):
        np.testing.assert_allclose(_line_data(top)[j][1], q[j])
    np.testing.assert_allclose(_line_data(bottom)[2][1], speed)
    assert top.get_ylabel().startswith("joint angle") and bottom.get_xlabel() == "time (s)"
    assert len(list(tmp_path.glob("*.png"))) == 5


def test_the_summary_is_the_runs_metrics(bench):
    """summary.json and summary.md report each run's own metrics.json; the A_c deviation is the
    ground truth recomputed from the logged joints."""
    out, rows, _ = bench
    table = {}
    for line in (out / "summary.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] in LAWS:
            table[cells[0]] = cells
    assert set(table) == set(LAWS)
    for law in LAWS:
        m = json.loads((out / law / "metrics.json").read_text())
        row = rows[law]
        for key in METRIC_KEYS:
            assert row[key] == m[key], (law, key)
        dev_mm = Truth(out / law).centre_line_deviation().max() * 1e3
        assert row["centre_line_deviation_mm"] == pytest.approx(dev_mm, abs=1e-6)
        t_conv = m["time_to_converge_s"]
        expected = [
            law,
            m["status"],
            "—" if t_conv is None else f"{t_conv:.1f}",
            f"{m['final_marker_error_mm']:.1f}",
            f"{m['final_image_error_px']:.1f}",
            f"{m['min_visibility_cosine']:.2f}",
            str(m["occluded_frames"]),
            f"{dev_mm:.1f}",
            f"{np.degrees(m['max_joint_speed_rad_s']):.1f}",
        ]
        assert table[law] == expected


def test_benchmark_docs_gets_the_readmes_figures_and_the_summary(bench):
    """`--docs DIR`: the figures the README shows (its docs/figures/*.png links), as small
    palette PNGs of the benchmark's own figures, and summary.md."""
    out, _, docs = bench
    readme = (REPO / "README.md").read_text()
    shown = set(re.findall(r"\(docs/figures/([^/()]+\.png)\)", readme))
    assert len(shown) == 4
    assert {p.name for p in docs.iterdir()} == shown | {"summary.md"}
    assert (docs / "summary.md").read_text() == (out / "summary.md").read_text()
    for name in shown:
        small, full = Image.open(docs / name), Image.open(out / "figures" / name)
        assert small.mode == "P" and small.size == full.size
        a = np.asarray(small.convert("RGB"), float)
        b = np.asarray(full.convert("RGB"), float)
        assert np.abs(a - b).mean() < 1.0, name  # the same picture in 128 colours (0.03-0.14)
        assert (docs / name).stat().st_size < (out / "figures" / name).stat().st_size


def test_direct_two_converges_keeping_the_face_visible(bench):
    r = bench[1]["direct_two"]
    # Measured: converged at 11.6 s, min visibility cosine 0.32, A_c off its line 3.6 mm
    # (the task turns the face about A_c: the line is a point).
    assert r["status"] == "converged"
    assert r["time_to_converge_s"] < 15.0
    assert r["occluded_frames"] == 0 and r["out_of_image_frames"] == 0
    assert r["min_visibility_cosine"] > 0.2
    assert r["final_marker_error_mm"] < 2.0 and r["final_image_error_px"] < 1.0
    assert r["centre_line_deviation_mm"] < 5.0


def test_stacked_pinv_turns_the_face_away_on_a_detour_then_converges(bench):
    """The paper's law (a): translates off the line, self-occlusion, converges late."""
    rows = bench[1]
    r = rows["stacked_pinv"]
    # Measured: face turned away from the left camera (47 samples, min cosine -0.07), A_c up
    # to 121 mm off its line, converged at 15.7 s (before the dynamic arm's joint-limit fix:
    # 64 samples, 148 mm, 17.6 s).
    assert r["min_visibility_cosine"] < 0.0
    assert r["occluded_frames"] > 20
    assert r["centre_line_deviation_mm"] > 50.0
    assert r["status"] == "converged"
    assert r["time_to_converge_s"] > rows["direct_two"]["time_to_converge_s"] + 3.0


def test_euclidean_points_turns_the_face_away_and_stops(bench):
    """Law (c): the face turns away from the left camera and stays so; the face markers
    vanish from that image and the safety latch stops the arm (the paper's run escaped)."""
    r = bench[1]["euclidean_points"]
    # Measured: face turned away from 2.12 s to the end (448 samples), stopped_unsafe.
    assert r["min_visibility_cosine"] < 0.0
    assert r["occluded_frames"] > 100
    assert r["status"] == "stopped_unsafe"
    assert not r["converged"]


def test_blockwise_pinv_makes_a_huge_excursion(bench):
    """Law (b): the paper's run diverges to infinity. Ours does not reproduce that: the
    tool flies 0.6 m off and through self-occlusion within a second, then comes back."""
    rows = bench[1]
    r = rows["blockwise_pinv"]
    # Measured: A_c 549 mm off its line, min cosine -0.33, joint speeds up to 175 deg/s
    # (direct_two: 77), converged at 17.5 s. It drives joints 3 and 5 into their limits:
    # before the dynamic arm's fix (its desired positions wound up past the limits and the
    # tracking swung the other joints) 607 mm and 583 deg/s.
    assert r["centre_line_deviation_mm"] > 300.0
    assert r["min_visibility_cosine"] < 0.0
    assert r["max_joint_speed_rad_s"] > 2 * rows["direct_two"]["max_joint_speed_rad_s"]
    assert r["status"] == "converged"


def test_direct_two_errors_decay_exponentially_at_the_gain(gains):
    # Measured fitted rates of θs: 0.52 (gain 0.5), 1.06 (1.0), 2.23 (2.0).
    for gain, row in gains.items():
        assert row["status"] == "converged", gain
        rate = row["decay_rate_per_s"]["theta_s"]
        assert rate == pytest.approx(gain, rel=0.2), gain


def test_direct_two_projective_rotation_angle_matches_the_euclidean_one(bench):
    run = figures.Run(bench[1]["direct_two"]["out_dir"])
    t, e = run.guidance()
    truth = np.interp(t, run.t, figures.euclidean_task_angles(run)[:, 3])
    big = truth > np.radians(5.0)
    assert big.sum() > 50
    # Measured (at the frames' capture times): median 0.32 deg, 95th percentile 0.80.
    err = np.degrees(np.abs(e["theta_s"][big] - truth[big]))
    assert np.median(err) < 0.6
    assert np.percentile(err, 95) < 1.5


def test_centre_path_deviation_shrinks_as_the_gain_falls(gains):
    # Measured on the benchmark (A_c, the face frame's origin): 9.7 mm (gain 1.0),
    # 3.6 (0.5), 2.1 (0.2); 2.4 with the 5 deg/s limit.
    dev = [gains[g]["centre_line_deviation_mm"] for g in (2.0, 1.0, 0.5)]
    assert dev[0] > 2 * dev[1] > 2 * dev[2]
    face = [gains[g]["center_path_deviation_mm"] for g in (2.0, 1.0, 0.5)]
    assert face[0] > face[1] > face[2]
