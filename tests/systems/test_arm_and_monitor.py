"""Velocity interface tracking, the monitor's visibility cosine, and safety."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from projservo_drake.observations import pack_observation, unpack_observation
from projservo_drake.scenario import ControllerConfig, Scenario
from projservo_drake.status import ControllerStatus
from projservo_drake.systems.arm import add_joint_velocity_interface
from projservo_drake.systems.controllers import ControllerSetup
from projservo_drake.systems.controllers.calibrated import StackedPinvCalibrated
from projservo_drake.systems.monitor import GroundTruthMonitor
from projservo_drake.world import (
    ToolGeometry,
    build_world,
    cameras_of,
    face_normal_and_centre,
    marker_positions,
)


def test_velocity_interface_tracks_a_commanded_joint_velocity():
    scenario = Scenario()
    builder = DiagramBuilder()
    world = build_world(builder, scenario, with_rig=False)
    qdot = np.radians([10.0, -5.0, 8.0, 20.0, -15.0, 30.0])
    src = builder.AddSystem(ConstantVectorSource(qdot))
    q0 = np.radians(scenario.task.start_q_deg)
    arm = add_joint_velocity_interface(
        builder, world, scenario.arm_interface, q_start=q0, step_s=scenario.plant_step_s
    )
    builder.Connect(src.get_output_port(), arm.command)
    world.plant.SetDefaultPositions(world.arm, q0)
    log = LogVectorOutput(world.plant.get_state_output_port(), builder, 0.01)
    diagram = builder.Build()
    # The default context is the start: at rest at q0, with the desired state there too.
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    sim.AdvanceTo(1.0)
    data = log.FindLog(ctx)
    t = data.sample_times()
    q = data.data()[:6]
    v = data.data()[6:]
    late = t > 0.5
    # After the start transient: the velocity is the command, the position follows.
    tol = np.radians(0.5)
    np.testing.assert_allclose(v[:, late], qdot[:, None] * np.ones(late.sum()), atol=tol)
    expected = q0[:, None] + qdot[:, None] * t[None, :]
    np.testing.assert_allclose(q[:, late], expected[:, late], atol=np.radians(0.5))


def _monitor_with_pose(X_WT):
    scenario = Scenario()
    cams = cameras_of(scenario)[:2]
    tool = ToolGeometry(np.array([[0.0], [0.0], [0.0]]), np.array([True]), np.eye(4))
    mon = GroundTruthMonitor(
        cameras=cams,
        tool=tool,
        tool_body_index=0,
        X_WT_start=X_WT,
        X_WT_goal=X_WT,
        period=0.04,
        image_tol_px=1.0,
        marker_tol_m=0.002,
        hold_s=1.0,
        stop_when_converged=False,
    )
    ctx = mon.CreateDefaultContext()
    mon.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make([RigidTransform(X_WT)]))
    mon.GetInputPort("state").FixValue(ctx, np.zeros(12))
    mon.GetInputPort("command").FixValue(ctx, np.zeros(6))
    mon.GetInputPort("controller_status").FixValue(ctx, np.zeros(2))
    y = mon.get_output_port(0).Eval(ctx)
    return cams, y[mon.layout.slices["visibility_cosine"]]


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 60.0, 89.0, 91.0, 120.0, 180.0])
def test_monitor_visibility_cosine_on_hand_built_poses(tilt_deg):
    """Face normal tilted from the direction to camera 1 by tilt: cos(tilt)."""
    cam1, cam2, _ = cameras_of(Scenario())
    centre = np.array([0.68, 0.1, 0.7])
    d = cam1.p_WC - centre
    d /= np.linalg.norm(d)
    # Rotate d about an axis perpendicular to it.
    axis = np.cross(d, [0, 0, 1.0])
    axis /= np.linalg.norm(axis)
    from pydrake.common.eigen_geometry import AngleAxis

    n = RotationMatrix(AngleAxis(np.radians(tilt_deg), axis)).matrix() @ d
    x = np.cross(axis, n)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x / np.linalg.norm(x), axis, n])
    X[:3, 2] = n
    X[:3, 0] = np.cross(axis, n)
    X[:3, 1] = np.cross(n, X[:3, 0])
    X[:3, 3] = centre
    _, vis = _monitor_with_pose(X)
    assert vis[0] == pytest.approx(np.cos(np.radians(tilt_deg)), abs=1e-9)
    d2 = cam2.p_WC - centre
    assert vis[1] == pytest.approx(n @ d2 / np.linalg.norm(d2), abs=1e-9)


def test_monitor_sample_equals_the_cameras_one_by_one():
    """The monitor's errors, pixels, out-of-image counts and face centre against the rig's
    per-camera projection (rig.PinholeCamera.project, in_image) and numpy norms, on random poses
    of a tool whose markers leave the image or go behind a camera, and a non-finite command."""
    scenario = Scenario()
    cams = cameras_of(scenario)[:2]
    rng = np.random.default_rng(5)
    X_TF = np.eye(4)
    X_TF[:3, 3] = [0.01, -0.02, 0.03]
    tool = ToolGeometry(rng.uniform(-0.05, 0.05, (3, 8)), np.arange(8) < 6, X_TF)

    def pose(spread):
        X = np.eye(4)
        X[:3, :3] = RotationMatrix(RollPitchYaw(*rng.uniform(-np.pi, np.pi, 3))).matrix()
        X[:3, 3] = np.array([0.68, 0.1, 0.7]) + rng.normal(scale=spread, size=3)
        return X

    X_goal = pose(0.02)
    goal_p = marker_positions(X_goal, tool)
    mon = GroundTruthMonitor(
        cameras=cams,
        tool=tool,
        tool_body_index=0,
        X_WT_start=pose(0.02),
        X_WT_goal=X_goal,
        period=0.04,
        image_tol_px=1.0,
        marker_tol_m=0.002,
        hold_s=1.0,
        stop_when_converged=False,
    )
    ctx = mon.CreateDefaultContext()
    L = mon.layout.slices
    left = 0
    for k, spread in enumerate([0.0, 0.05, 0.3, 1.0, 3.0] * 4):
        X = pose(spread)
        cmd = rng.normal(size=6)
        if k % 5 == 4:
            cmd[2] = np.nan
        mon.GetInputPort("body_poses").FixValue(ctx, AbstractValue.Make([RigidTransform(X)]))
        mon.GetInputPort("state").FixValue(ctx, rng.normal(size=12))
        mon.GetInputPort("command").FixValue(ctx, cmd)
        mon.GetInputPort("controller_status").FixValue(ctx, [1.0, 123.0])
        y = mon.get_output_port(0).Eval(ctx)
        p = marker_positions(X, tool)
        np.testing.assert_allclose(
            y[L["marker_error_m"]], np.linalg.norm(p - goal_p, axis=0), rtol=1e-12, atol=1e-15
        )
        px, err, out = [], [], []
        for cam in cams:
            uv, depth = cam.project(p)
            px.append(uv.ravel())
            err.append(np.linalg.norm(uv - cam.project(goal_p)[0], axis=0))
            out.append(np.count_nonzero(~cam.in_image(uv, depth)))
        np.testing.assert_allclose(y[L["true_px"]], np.concatenate(px), rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(
            y[L["image_error_px"]], np.concatenate(err), rtol=1e-12, atol=1e-9
        )
        assert y[L["out_of_image"]].tolist() == out
        left += sum(out)
        _, centre = face_normal_and_centre(X, tool)
        np.testing.assert_allclose(y[L["centre"]], centre, atol=1e-15)
        assert y[L["nan_command"]][0] == float(k % 5 == 4)
        np.testing.assert_array_equal(y[L["command"]], np.nan_to_num(cmd))
        assert y[L["controller_step_us"]][0] == 123.0
    assert 0 < left < 8 * 2 * 20  # some markers left the images, not all


def _calibrated_block(**gains):
    scenario = Scenario()
    cams = cameras_of(scenario)[:2]
    setup = ControllerSetup(
        n_markers=8,
        rate_hz=25.0,
        q_lower=-np.ones(6) * 3,
        q_upper=np.ones(6) * 3,
        v_limit=np.ones(6),
        on_face=np.arange(8) < 6,
        cameras=cams,
        models=scenario.models,
    )
    config = ControllerConfig(gains={"stacked_pinv_calibrated": gains})
    return StackedPinvCalibrated(setup=setup, config=config)


def _step(block, obs, goal, q):
    ctx = block.CreateDefaultContext()
    block.GetInputPort("observations").FixValue(ctx, obs)
    block.GetInputPort("goal_observations").FixValue(ctx, goal)
    block.GetInputPort("joint_positions").FixValue(ctx, q)
    ctx.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(ctx))
    cmd = block.GetOutputPort("joint_velocity_command").Eval(ctx)
    status = block.GetOutputPort("status").Eval(ctx)
    return ctx, cmd, ControllerStatus(int(status[0]))


def _obs(shift=0.0, valid=True, t=0.1):
    rng = np.random.default_rng(0)
    m1 = rng.uniform(250, 400, (2, 8)) + shift
    m2 = m1 - [[20.0], [0.0]]
    v = np.full(8, valid)
    return pack_observation(m1, m2, v, v, t)


def test_safety_latch_on_missing_markers_and_nan():
    block = _calibrated_block()
    q = np.radians(Scenario().task.start_q_deg)
    _, cmd, status = _step(block, _obs(5.0), _obs(), q)
    assert status == ControllerStatus.OK and np.linalg.norm(cmd) > 0 and np.all(np.isfinite(cmd))
    _, cmd, status = _step(block, _obs(5.0, valid=False), _obs(), q)
    assert status == ControllerStatus.MARKERS_MISSING and not cmd.any()
    bad = _obs(5.0)
    bad[0] = np.nan  # a valid marker with a NaN pixel
    _, cmd, status = _step(block, bad, _obs(), q)
    assert status == ControllerStatus.NAN_INPUT and not cmd.any()
    _, cmd, status = _step(block, _obs(5.0), _obs(), q * np.nan)
    assert status == ControllerStatus.NAN_INPUT and not cmd.any()


def test_latched_block_stays_stopped():
    block = _calibrated_block()
    q = np.radians(Scenario().task.start_q_deg)
    ctx, _, status = _step(block, _obs(5.0, valid=False), _obs(), q)
    assert status == ControllerStatus.MARKERS_MISSING
    block.GetInputPort("observations").FixValue(ctx, _obs(5.0))
    ctx.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(ctx))
    assert not block.GetOutputPort("joint_velocity_command").Eval(ctx).any()


def test_joint_speed_limit_scales_uniformly():
    block = _calibrated_block(**{"lambda": 50.0})
    q = np.radians(Scenario().task.start_q_deg)
    _, cmd, _ = _step(block, _obs(30.0), _obs(), q)
    raw = block.compute(unpack_observation(_obs(30.0), 8), unpack_observation(_obs(), 8), q)
    assert np.max(np.abs(cmd)) == pytest.approx(1.0)  # v_limit = 1 rad/s
    np.testing.assert_allclose(cmd / np.linalg.norm(cmd), raw / np.linalg.norm(raw), atol=1e-12)


def test_monitor_reads_the_tool_pose_input_as_the_body_poses():
    """The monitor fed the tool_pose vector (the kinematic loop's wiring) gives the sample it
    gives fed the same pose as a body_poses list, bit for bit, and the same convergence."""
    scenario = Scenario()
    cams = cameras_of(scenario)[:2]
    rng = np.random.default_rng(3)
    tool = ToolGeometry(rng.uniform(-0.05, 0.05, (3, 7)), np.arange(7) < 4, np.eye(4))
    X_goal = np.eye(4)
    X_goal[:3, 3] = scenario.rig.look_at
    mons = [
        GroundTruthMonitor(
            cameras=cams,
            tool=tool,
            tool_body_index=0,
            X_WT_start=X_goal,
            X_WT_goal=X_goal,
            period=0.04,
            image_tol_px=1.0,
            marker_tol_m=0.002,
            hold_s=0.0,
            stop_when_converged=False,
        )  # fmt: skip
        for _ in range(2)
    ]
    ctxs = [m.CreateDefaultContext() for m in mons]
    for d in (0.01, 0.002, 0.0):  # off, off, on the goal
        X = X_goal.copy()
        X[:3, 3] += d
        X4 = RigidTransform(X).GetAsMatrix4()
        state, cmd = rng.normal(size=12), rng.normal(size=6)
        for m, c in zip(mons, ctxs):
            for name, value in (("state", state), ("command", cmd), ("controller_status", [0, 5])):
                m.GetInputPort(name).FixValue(c, value)
        poses = AbstractValue.Make([RigidTransform(X)])
        mons[0].GetInputPort("body_poses").FixValue(ctxs[0], poses)
        mons[1].GetInputPort("tool_pose").FixValue(ctxs[1], X4.ravel(order="F"))
        y0, y1 = (m.get_output_port(0).Eval(c) for m, c in zip(mons, ctxs))
        np.testing.assert_array_equal(y0, y1)
        for m, c in zip(mons, ctxs):
            m._update(c, c.get_mutable_discrete_state())
        assert mons[0].converged_at(ctxs[0]) == mons[1].converged_at(ctxs[1])
        assert (mons[1].converged_at(ctxs[1]) >= 0) == (d == 0.0)
