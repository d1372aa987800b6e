"""The direct controller blocks: safety latch for each fault, speed limit, agreement."""

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue

from projservo_drake.identify import projective_model_for
from projservo_drake.observations import pack_observation, unpack_observation, unpack_points
from projservo_drake.scenario import ControllerConfig, load_scenario
from projservo_drake.status import ControllerStatus
from projservo_drake.systems.controllers import ControllerSetup
from projservo_drake.systems.controllers.base import limit_speed
from projservo_drake.systems.controllers.direct import DirectThree, DirectTwo
from projservo_drake.systems.generator import TrajectoryGenerator
from projservo_drake.systems.reconstruction import reconstruct
from projservo_drake.world import cameras_of, kinematic_plant, marker_positions, tool_pose

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "..", "diagrams", "roll180.yaml")


@pytest.fixture(scope="module")
def bench():
    s = load_scenario(ROLL180, overrides=["sensor.noise_px=0"])
    model, _ = projective_model_for(s)
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    cams = cameras_of(s)[:2]

    def obs_at(q):
        plant.SetPositions(ctx, q)
        p_W = marker_positions(tool_pose(plant, ctx, tool_body), tool)
        (u1, _), (u2, _) = [c.project(p_W) for c in cams]
        return pack_observation(u1, u2, np.ones(8), np.ones(8), 0.1)

    setup = ControllerSetup(
        n_markers=8,
        rate_hz=25.0,
        q_lower=plant.GetPositionLowerLimits(),
        q_upper=plant.GetPositionUpperLimits(),
        v_limit=plant.GetVelocityUpperLimits(),
        on_face=tool.on_face,
        projective_model=model,
    )
    gen = TrajectoryGenerator(
        model=model, on_face=tool.on_face, config=s.trajectory, rate_hz=25, offset_s=0
    )
    return s, model, obs_at, setup, gen


def _guidance(gen, model, obs, goal, q):
    A, v, _ = unpack_points(reconstruct(model.stereo, unpack_observation(obs, 8)), 8)
    At, vt, _ = unpack_points(reconstruct(model.stereo, unpack_observation(goal, 8)), 8)
    return gen.compute(A, v, At, vt, q)


def _step(block, obs, goal, q, guidance, ctx=None):
    ctx = ctx or block.CreateDefaultContext()
    block.GetInputPort("observations").FixValue(ctx, obs)
    block.GetInputPort("goal_observations").FixValue(ctx, goal)
    block.GetInputPort("joint_positions").FixValue(ctx, q)
    block.GetInputPort("guidance").FixValue(ctx, AbstractValue.Make(guidance))
    ctx.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(ctx))
    cmd = block.GetOutputPort("joint_velocity_command").Eval(ctx)
    return ctx, cmd, ControllerStatus(int(block.GetOutputPort("status").Eval(ctx)[0]))


def _block(cls, setup, s, **kw):
    return cls(setup=setup, config=ControllerConfig(name=cls.name, gains=s.controller.gains, **kw))


def test_direct_two_commands_a_finite_motion_and_latches_on_missing_markers(bench):
    s, model, obs_at, setup, gen = bench
    q0 = np.radians(s.task.start_q_deg)
    goal = obs_at(q0 + np.radians([0, 0, 0, 10, -10, 15]))
    obs = obs_at(q0)
    block = _block(DirectTwo, setup, s)
    ctx, cmd, status = _step(block, obs, goal, q0, _guidance(gen, model, obs, goal, q0))
    assert status == ControllerStatus.OK and np.all(np.isfinite(cmd)) and np.linalg.norm(cmd) > 0
    # Five face markers lost: fewer than three on the face are left.
    o = unpack_observation(obs, 8)
    lost = o.valid1.copy()
    lost[:5] = False
    bad = pack_observation(o.m1, o.m2, lost, lost, 0.14)
    g = _guidance(gen, model, bad, goal, q0)
    assert g.status == ControllerStatus.MARKERS_MISSING
    ctx, cmd, status = _step(block, bad, goal, q0, g, ctx)
    assert status == ControllerStatus.MARKERS_MISSING and not cmd.any()
    # Latched: a good frame afterwards does not restart the motion.
    ctx, cmd, _ = _step(block, obs, goal, q0, _guidance(gen, model, obs, goal, q0), ctx)
    assert not cmd.any()


def test_singular_wrist_is_detected_and_stops_the_block(bench):
    s, model, obs_at, setup, gen = bench
    q = np.radians(s.task.start_q_deg)
    q[4] = 0.0  # joints 4 and 6 aligned: the wrist singularity
    goal = obs_at(q + np.radians([0, 0, 5, 10, 10, 15]))
    obs = obs_at(q)
    g = _guidance(gen, model, obs, goal, q)
    assert g.status in (ControllerStatus.SINGULAR, ControllerStatus.NOT_REACHABLE)
    for cls in (DirectTwo, DirectThree):
        _, cmd, status = _step(_block(cls, setup, s), obs, goal, q, g)
        assert status == g.status and not cmd.any()


def test_nan_upstream_never_reaches_the_command(bench):
    s, model, obs_at, setup, gen = bench
    q0 = np.radians(s.task.start_q_deg)
    goal = obs_at(q0 + np.radians([0, 0, 0, 10, -10, 15]))
    obs = obs_at(q0)
    bad = obs.copy()
    bad[3] = np.nan  # a valid marker with a NaN pixel
    g = _guidance(gen, model, obs, goal, q0)
    _, cmd, status = _step(_block(DirectTwo, setup, s), bad, goal, q0, g)
    assert status == ControllerStatus.NAN_INPUT and not cmd.any()
    nan_q = q0 * np.nan
    g = _guidance(gen, model, obs, goal, nan_q)
    assert g.status == ControllerStatus.NAN_INPUT
    _, cmd, status = _step(_block(DirectThree, setup, s), obs, goal, nan_q, g)
    assert status == ControllerStatus.NAN_INPUT and np.all(np.isfinite(cmd)) and not cmd.any()


def _large_motion(bench):
    """(q0, obs, goal, guidance) of a task whose command exceeds 5 deg/s in some joint."""
    s, model, obs_at, _, gen = bench
    q0 = np.radians(s.task.start_q_deg)
    goal = obs_at(q0 + np.radians([5, -5, 10, 40, -30, 60]))
    obs = obs_at(q0)
    return q0, obs, goal, _guidance(gen, model, obs, goal, q0)


def test_joint_speed_limit_scales_the_whole_velocity(bench):
    s, setup = bench[0], bench[3]
    q0, obs, goal, g = _large_motion(bench)
    _, free, _ = _step(_block(DirectTwo, setup, s), obs, goal, q0, g)
    _, slow, _ = _step(_block(DirectTwo, setup, s, joint_speed_limit_deg_s=5.0), obs, goal, q0, g)
    assert np.max(np.abs(free)) > np.radians(5.0)
    assert np.max(np.abs(slow)) == pytest.approx(np.radians(5.0))
    np.testing.assert_allclose(slow / np.linalg.norm(slow), free / np.linalg.norm(free), atol=1e-12)


def test_a_blocks_own_limit_speed_replaces_the_uniform_limit(bench):
    # The base class limits an ok command in floats, unless a subclass defines limit_speed.
    s, setup = bench[0], bench[3]
    q0, obs, goal, g = _large_motion(bench)

    class HalfSpeed(DirectTwo):
        def limit_speed(self, qdot):
            return 0.5 * qdot

    block = _block(DirectTwo, setup, s)
    _, cmd, _ = _step(block, obs, goal, q0, g)
    _, half, status = _step(_block(HalfSpeed, setup, s), obs, goal, q0, g)
    assert status == ControllerStatus.OK
    # the command is the law's, limited by the block's own limit_speed
    np.testing.assert_array_equal(cmd, block.limit_speed(block.law(g)))
    np.testing.assert_allclose(half, 0.5 * block.law(g), rtol=1e-15)


def test_direct_two_equals_direct_three_for_small_rotations(bench):
    s, model, obs_at, setup, gen = bench
    q0 = np.radians(s.task.start_q_deg)
    goal = obs_at(q0 + np.radians([0.2, -0.1, 0.15, 0.3, -0.2, 0.25]))
    obs = obs_at(q0)
    g = _guidance(gen, model, obs, goal, q0)
    equal = {"translation": 0.5, "rotation": 0.5, "hinge": 0.5, "planar": 0.5}
    gains = {
        "direct_two": {k: equal[k] for k in ("translation", "rotation")},
        "direct_three": {k: equal[k] for k in ("translation", "hinge", "planar")},
    }
    d2 = DirectTwo(setup=setup, config=ControllerConfig(name="direct_two", gains=gains))
    d3 = DirectThree(setup=setup, config=ControllerConfig(name="direct_three", gains=gains))
    _, c2, _ = _step(d2, obs, goal, q0, g)
    _, c3, _ = _step(d3, obs, goal, q0, g)
    assert np.linalg.norm(c2) > 0
    np.testing.assert_allclose(c2, c3, atol=0.02 * np.linalg.norm(c3))


def test_a_goal_that_changes_between_updates_is_read_anew(bench):
    """The block memoizes the unpacked goal on its content: a new goal (or a NaN in one) is
    seen at the next update, as by a fresh block."""
    from projservo_drake.systems.controllers.projective_image import StackedPinv

    s, model, obs_at, setup, _ = bench
    q0 = np.radians(s.task.start_q_deg)
    obs = obs_at(q0)
    goals = [obs_at(q0 + np.radians(d)) for d in ([0, 0, 0, 10, -10, 15], [5, 0, 0, 0, 0, -20])]
    block = _block(StackedPinv, setup, s)
    for goal in goals + goals[:1]:
        cmd, _ = _updated(block, obs, goal, q0)
        fresh_cmd, _ = _updated(_block(StackedPinv, setup, s), obs, goal, q0)
        np.testing.assert_array_equal(cmd, fresh_cmd)
        assert np.linalg.norm(cmd) > 0
    bad = goals[1].copy()
    bad[3] = np.nan  # a seen pixel of camera 1
    assert _updated(block, obs, bad, q0)[1] == ControllerStatus.NAN_INPUT


def _updated(block, obs, goal, q):
    """(command, status) of a block without a generator after one update on these inputs."""
    ctx = block.CreateDefaultContext()
    for name, v in (("observations", obs), ("goal_observations", goal), ("joint_positions", q)):
        block.GetInputPort(name).FixValue(ctx, v)
    ctx.SetDiscreteState(block.EvalUniquePeriodicDiscreteUpdate(ctx))
    status = ControllerStatus(int(block.GetOutputPort("status").Eval(ctx)[0]))
    return block.GetOutputPort("joint_velocity_command").Eval(ctx), status


@settings(max_examples=200, deadline=None)
@given(
    qdot=st.lists(
        st.one_of(
            st.floats(-50.0, 50.0),
            st.sampled_from([0.0, np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324]),
        ),
        min_size=6,
        max_size=6,
    ),
    limit_deg=st.sampled_from([0.0, 5.0, 90.0]),
)
def test_the_blocks_speed_limit_is_limit_speeds_result(bench, qdot, limit_deg):
    # The block's limit_speed in floats gives the numpy function's result bit for bit (NaN,
    # infinities and overflowing sums included: those take numpy's path).
    s, _, _, setup, _ = bench
    block = _block(DirectTwo, setup, s, joint_speed_limit_deg_s=limit_deg)
    x = np.array(qdot)
    with np.errstate(over="ignore", invalid="ignore"):  # inf / inf: numpy warns, both agree
        got = block.limit_speed(x)
        want = limit_speed(x, block._v_max)
    np.testing.assert_array_equal(got, want)
