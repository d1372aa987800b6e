"""The run-outcome rules (README: Converged / Diverged) against hand-made monitor columns.

``compute_metrics`` gets a log built here sample by sample in the monitor's own layout
(``MonitorLayout``); every expected time and status is worked out by hand from the schedule
written in the test (25 Hz samples, hold 1 s, tolerances 1 px and 2 mm). The monitor's
latched convergence (its discrete update) is driven the same way with hand-made poses.
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import EventStatus

from projservo_drake.analysis.metrics import compute_metrics
from projservo_drake.rig import make_rig
from projservo_drake.status import ControllerStatus
from projservo_drake.systems.monitor import GroundTruthMonitor, MonitorLayout
from projservo_drake.world import ToolGeometry

N = 8
DT = 0.04  # the frame period of the samples
T = np.round(np.arange(0, 251) * DT, 10)  # 0 .. 10 s
LOWER = np.full(6, -2.0)
UPPER = np.full(6, 2.0)


def log(marker_mm, image_px=None, *, out=None, q_end=None, status=None):
    """A monitor log: every marker ``marker_mm`` (T,) mm off its goal, every image point
    ``image_px`` (T,) px (default: the same number as the mm), the face seen by both
    cameras, ``out``: (2, T) markers out of each image, ``q_end``: the last joint
    configuration (the others 0), ``status``: (T,) controller codes."""
    marker_mm = np.broadcast_to(np.asarray(marker_mm, float), T.shape)
    image_px = marker_mm if image_px is None else np.broadcast_to(image_px, T.shape)
    layout = MonitorLayout(N)
    data = np.zeros((layout.size, T.size))
    cols = layout.split(data)
    cols["marker_error_m"][:] = marker_mm / 1e3
    cols["image_error_px"][:] = image_px
    cols["visibility_cosine"][:] = 0.5
    if out is not None:
        cols["out_of_image"][:] = out
    if q_end is not None:
        cols["q"][:, -1] = q_end
    if status is not None:
        cols["controller_status"][0] = status
    return cols


def outcome(cols, *, converged_at=None, failed=False, hold_s=1.0):
    return compute_metrics(
        scenario_name="hand",
        controller="law",
        t=T,
        columns=cols,
        image_tol_px=1.0,
        marker_tol_mm=2.0,
        hold_s=hold_s,
        wall_time_s=1.0,
        q_lower=LOWER,
        q_upper=UPPER,
        failed=failed,
        converged_at=converged_at,
    )


def within(a, b):
    """1 where a <= t <= b (with a little slack for the float grid), else 0."""
    return ((T >= a - 1e-9) & (T <= b + 1e-9)).astype(float)


def test_converged_at_the_start_of_the_first_hold_of_one_second():
    # 10 mm/px away, then 0.5 from t = 5 s to the end.
    m = outcome(log(10.0 - 9.5 * within(5.0, 10.0)))
    assert m["status"] == "converged" and m["converged"]
    assert m["time_to_converge_s"] == pytest.approx(5.0)


def test_a_dip_shorter_than_the_hold_does_not_count():
    # Within tolerance 2.00 .. 2.92 s (0.92 s), out again, then within from 6 s on.
    err = 10.0 - 9.5 * (within(2.0, 2.92) + within(6.0, 10.0))
    m = outcome(log(err))
    assert m["time_to_converge_s"] == pytest.approx(6.0)


def test_a_hold_of_exactly_one_second_counts_and_one_frame_less_does_not():
    exactly = 10.0 - 9.5 * within(2.0, 3.0)  # samples at 2.00 and 3.00 both within
    assert outcome(log(exactly))["time_to_converge_s"] == pytest.approx(2.0)
    short = 10.0 - 9.5 * within(2.0, 2.96)
    m = outcome(log(short))
    assert m["status"] == "not_converged" and m["time_to_converge_s"] is None


def test_the_hold_length_is_the_scenario_s():
    err = 10.0 - 9.5 * (within(2.0, 2.6) + within(6.0, 10.0))
    assert outcome(log(err), hold_s=0.5)["time_to_converge_s"] == pytest.approx(2.0)
    assert outcome(log(err), hold_s=1.0)["time_to_converge_s"] == pytest.approx(6.0)


def test_both_tolerances_are_needed_and_both_are_inclusive():
    late = within(5.0, 10.0)
    # Pixels within (0.5 px), space not (3 mm): not converged; and the other way round.
    assert outcome(log(10.0 - 7.0 * late, 10.0 - 9.5 * late))["status"] == "not_converged"
    assert outcome(log(10.0 - 9.5 * late, 10.0 - 8.5 * late))["status"] == "not_converged"
    # Exactly on both tolerances (2 mm, 1 px) counts.
    m = outcome(log(10.0 - 8.0 * late, 10.0 - 9.0 * late))
    assert m["status"] == "converged" and m["time_to_converge_s"] == pytest.approx(5.0)


def test_the_monitor_s_own_convergence_time_decides_when_it_converged():
    cols = log(10.0 - 9.5 * within(6.0, 10.0))
    assert outcome(cols, converged_at=5.5)["time_to_converge_s"] == 5.5
    never = log(10.0)
    m = outcome(never, converged_at=7.0)
    assert m["status"] == "converged" and m["time_to_converge_s"] == 7.0


@pytest.mark.parametrize(
    "start_mm, end_mm, status",
    [
        (10.0, 20.5, "diverged"),  # past twice its start
        (10.0, 19.5, "not_converged"),  # grew, not twice
        (10.0, 3.0, "not_converged"),  # shrank, not within 2 mm
        (0.2, 2.1, "diverged"),  # a start under 1 mm counts as 1 mm: past 2 mm
        (0.2, 1.9, "not_converged"),  # (image error 10 px: not converged)
    ],
)
def test_diverged_when_the_error_grows_past_twice_its_start(start_mm, end_mm, status):
    marker = start_mm + (end_mm - start_mm) * T / T[-1]
    m = outcome(log(marker, 10.0))
    assert m["status"] == status, (m["final_marker_error_mm"], m["status"])


def test_diverged_when_a_marker_has_left_an_image_for_good():
    out = np.zeros((2, T.size))
    out[1, -25:] = 1  # one marker outside image 2 for the last second, to the end
    assert outcome(log(10.0, out=out))["status"] == "diverged"
    out = np.zeros((2, T.size))
    out[0, 100:150] = 3  # out of image 1 for 2 s, then back
    m = outcome(log(10.0, out=out))
    assert m["status"] == "not_converged" and m["out_of_image_frames"] == 50


@pytest.mark.parametrize(
    "joint, q, status",
    [
        (2, 2.0 - np.radians(0.4), "diverged"),  # 0.4 deg under the upper limit
        (2, 2.0 - np.radians(0.6), "not_converged"),
        (4, -2.0 + np.radians(0.3), "diverged"),  # near the lower limit
        (5, 2.0, "diverged"),  # on it
        (0, 0.0, "not_converged"),
    ],
)
def test_diverged_when_the_arm_ends_on_a_joint_limit(joint, q, status):
    q_end = np.zeros(6)
    q_end[joint] = q
    assert outcome(log(10.0, q_end=q_end))["status"] == status


def test_the_order_of_the_outcomes():
    growing = 10.0 + 20.0 * T / T[-1]  # diverging error (10 -> 30 mm)
    stop = np.where(T >= 3.0, ControllerStatus.MARKERS_MISSING, ControllerStatus.OK)
    # A latched safety stop is stopped_unsafe, whatever the error did after.
    m = outcome(log(growing, status=stop))
    assert m["status"] == "stopped_unsafe" and m["controller_status"] == "markers_missing"
    # Waiting for the first capture is not a fault.
    wait = np.where(T < 0.2, ControllerStatus.NO_OBSERVATION, ControllerStatus.OK)
    assert outcome(log(growing, status=wait))["status"] == "diverged"
    # A run that converged is converged even if a marker then leaves an image.
    out = np.zeros((2, T.size))
    out[0, -1] = 1
    assert outcome(log(10.0 - 9.5 * within(5.0, 10.0), out=out))["status"] == "converged"
    # A failed simulation is an error, whatever its log says.
    assert outcome(log(0.5), failed=True)["status"] == "error"


# ----------------------------------------------------------------------------- the monitor


def _monitor(hold_s=1.0):
    cam1, cam2, _ = make_rig(
        position=[1.45, 0.1, 0.95],
        look_at=[0.68, 0.1, 0.7],
        baseline=0.3,
        focal_px=800.0,
        width=640,
        height=480,
    )
    rng = np.random.default_rng(3)
    tool = ToolGeometry(rng.uniform(-0.05, 0.05, (3, N)), np.arange(N) < 6, np.eye(4))
    X_goal = np.eye(4)
    X_goal[:3, 3] = [0.68, 0.1, 0.7]
    mon = GroundTruthMonitor(
        cameras=(cam1, cam2),
        tool=tool,
        tool_body_index=0,
        X_WT_start=X_goal,
        X_WT_goal=X_goal,
        period=DT,
        image_tol_px=1.0,
        marker_tol_m=0.002,
        hold_s=hold_s,
        stop_when_converged=True,
    )
    ctx = mon.CreateDefaultContext()
    mon.GetInputPort("state").FixValue(ctx, np.zeros(12))
    mon.GetInputPort("command").FixValue(ctx, np.zeros(6))
    mon.GetInputPort("controller_status").FixValue(ctx, np.zeros(2))
    return mon, ctx, X_goal


def _drive(mon, ctx, X_goal, offsets_mm):
    """Runs the monitor's update at every sample time with the tool ``offsets_mm`` (T,)
    off its goal (along x); returns (converged_at after each update, termination time)."""
    port = mon.GetInputPort("body_poses")
    seen, stopped = [], None
    for t, d in zip(T, offsets_mm):
        X = X_goal.copy()
        X[0, 3] += d / 1e3
        port.FixValue(ctx, AbstractValue.Make([RigidTransform(X)]))
        ctx.SetTime(float(t))
        status = mon._update(ctx, ctx.get_mutable_discrete_state())
        seen.append(mon.converged_at(ctx))
        if stopped is None and status.severity() == EventStatus.Severity.kReachedTermination:
            stopped = float(t)
    return np.array(seen), stopped


def test_monitor_latches_the_first_hold_and_ends_the_run_then():
    mon, ctx, X_goal = _monitor()
    # 10 mm off; on the goal 1.00 .. 1.60 s; off; 0.2 mm off from 2.00 s on.
    offsets = 10.0 - 10.0 * within(1.0, 1.6) - 9.8 * within(2.0, 10.0)
    seen, stopped = _drive(mon, ctx, X_goal, offsets)
    assert np.all(seen[T < 3.0 - 1e-9] == -1.0)
    assert np.all(seen[T >= 3.0 - 1e-9] == pytest.approx(2.0))
    assert stopped == pytest.approx(3.0)


def test_monitor_convergence_stays_latched_when_the_tool_leaves():
    mon, ctx, X_goal = _monitor(hold_s=0.5)
    offsets = 10.0 - 10.0 * within(1.0, 1.6)  # held 0.6 s, then 10 mm off for good
    seen, stopped = _drive(mon, ctx, X_goal, offsets)
    # The hold is complete at the first sample 0.5 s after 1.00 s: 1.52 s (25 Hz samples).
    assert stopped == pytest.approx(1.52)
    assert np.all(seen[T >= 1.52 - 1e-9] == pytest.approx(1.0))


def test_monitor_update_tests_the_pose_it_sees_not_the_last_sample_s():
    """The update reuses the logged sample's errors only at the same tool pose: a sample
    evaluated at the goal, then an update at a pose 10 mm off (the dynamic loop's case: the
    logger and the update see the plant on either side of its step) is not converged, and
    the reverse is."""
    mon, ctx, X_goal = _monitor(hold_s=0.0)
    port = mon.GetInputPort("body_poses")
    X_off = X_goal.copy()
    X_off[0, 3] += 0.01
    for sampled, updated, converged in ((X_goal, X_off, False), (X_off, X_goal, True)):
        c = mon.CreateDefaultContext()
        c.SetTimeStateAndParametersFrom(ctx)
        for name in ("state", "command", "controller_status"):
            mon.GetInputPort(name).FixValue(c, mon.GetInputPort(name).Eval(ctx))
        port.FixValue(c, AbstractValue.Make([RigidTransform(sampled)]))
        y = mon.get_output_port(0).Eval(c)
        err = y[mon.layout.slices["marker_error_m"]].max()
        assert (err < 1e-12) == (sampled is X_goal)
        port.FixValue(c, AbstractValue.Make([RigidTransform(updated)]))
        mon._update(c, c.get_mutable_discrete_state())
        assert (mon.converged_at(c) >= 0) == converged
