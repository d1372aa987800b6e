"""The paper's section-6 benchmark on the 180° roll: outcomes per law, decay, centre path.

Full-length runs of the real scenario (20 s simulated, stop when converged),
four laws and two extra directTWO gains, each in its own process. The numbers
in the comments were measured on roll180.yaml with 0.5 px noise.
"""

import json
import os

import numpy as np
import pytest

from projservo_drake.analysis import figures
from projservo_drake.analysis.benchmark import (
    VARIANT_FILES,
    VARIANTS,
    gain_overrides,
    summarise_run,
)
from projservo_drake.batch import Job, run_job, run_jobs
from projservo_drake.cli import main
from projservo_drake.scenario import load_scenario

DIAGRAMS = os.path.join(os.path.dirname(__file__), "..", "diagrams")
ROLL180 = os.path.join(DIAGRAMS, "roll180.yaml")
LAWS = ("direct_two", "stacked_pinv", "blockwise_pinv", "euclidean_points")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """`projservo benchmark` on roll180 with four laws; rows by label."""
    out = tmp_path_factory.mktemp("bench")
    args = ["benchmark", ROLL180, "--controllers", ",".join(LAWS), "--no-variants"]
    assert main(args + ["--workers", "2", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    return out, {r["label"]: r for r in summary["runs"]}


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
    out, rows = bench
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
    } <= names
    # No directTHREE run, so no Fig 11.
    assert "fig11_control_errors_direct_three.png" not in names
    for name in names:
        assert (out / "figures" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_accept_any_results_folder(bench, tmp_path):
    out, _ = bench
    folder = out / "stacked_pinv"  # a classical law: no generator log
    figures.image_trajectories([folder], tmp_path / "a.png")
    figures.centre_paths([folder], tmp_path / "b.png")
    figures.control_errors(folder, tmp_path / "c.png")
    figures.image_errors([folder], tmp_path / "d.png")
    figures.joint_trajectories([folder], tmp_path / "e.png")
    assert len(list(tmp_path.glob("*.png"))) == 5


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
    # Measured: face turned away from the left camera 1.96-4.48 s (64 samples, min
    # cosine -0.08), A_c up to 148 mm off its line, converged at 17.6 s.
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
    # Measured: A_c 607 mm off its line (at 0.64 s), min cosine -0.88, joint speeds up
    # to 583 deg/s (direct_two: 78), converged at 17.5 s.
    assert r["centre_line_deviation_mm"] > 300.0
    assert r["min_visibility_cosine"] < 0.0
    assert r["max_joint_speed_rad_s"] > 4 * rows["direct_two"]["max_joint_speed_rad_s"]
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
