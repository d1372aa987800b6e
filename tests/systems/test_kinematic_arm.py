"""The kinematic arm interface: exact joint motion under a held command, and the loop on it."""

import os

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from scipy import signal

from projservo_drake.scenario import load_scenario
from projservo_drake.simulate import run_scenario
from projservo_drake.systems.arm import add_kinematic_interface
from projservo_drake.world import build_world

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "..", "diagrams", "roll180.yaml")
PERIOD, OFFSET = 0.04, 0.001


class HeldCommand(LeafSystem):
    """A command that changes at the controller's update times and is held in between."""

    def __init__(self, table):
        super().__init__()
        self._table = np.asarray(table, float)  # (K, n): the command after the k-th update
        n = self._table.shape[1]
        self._x = self.DeclareDiscreteState(np.zeros(n + 1))
        self.DeclarePeriodicDiscreteUpdateEvent(PERIOD, OFFSET, self._update)
        self.DeclareVectorOutputPort(
            "u",
            BasicVector(n),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[:n]),
            prerequisites_of_calc={self.discrete_state_ticket(self._x)},
        )

    def _update(self, context, state):
        x = context.get_discrete_state(self._x).get_value()
        k = int(x[-1])
        row = self._table[min(k, len(self._table) - 1)]
        state.get_mutable_vector(self._x).set_value(np.concatenate([row, [k + 1]]))


def _run(table, lag_s=0.0, duration=1.0, q_start=None):
    s = load_scenario(ROLL180)
    builder = DiagramBuilder()
    world = build_world(builder, s, with_rig=False, kinematic=True)
    q0 = np.radians(s.task.start_q_deg) if q_start is None else q_start
    arm = add_kinematic_interface(
        builder, world, q_start=q0, period=PERIOD, offset=OFFSET, joint_lag_s=lag_s
    )
    src = builder.AddSystem(HeldCommand(table))
    builder.Connect(src.get_output_port(), arm.command)
    log = LogVectorOutput(arm.state, builder, 0.002)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(duration)
    data = log.FindLog(sim.get_context())
    return world, q0, data.sample_times(), data.data()


def _held(table, t):
    """(T, n) the command in force at times t (update k at OFFSET + k PERIOD)."""
    k = np.floor((t - OFFSET) / PERIOD + 1e-9).astype(int)
    table = np.asarray(table, float)
    out = np.zeros((len(t), table.shape[1]))
    on = k >= 0
    out[on] = table[np.minimum(k[on], len(table) - 1)]
    return out


def test_joints_integrate_the_held_command_exactly():
    rng = np.random.default_rng(0)
    table = rng.uniform(-0.3, 0.3, size=(30, 6))
    world, q0, t, x = _run(table)
    u = _held(table, t)
    # Independent: the exact integral of a piecewise-constant signal, on a fine grid.
    fine = np.linspace(0, t[-1], 200001)
    uf = _held(table, fine)
    qf = q0 + np.concatenate([np.zeros((1, 6)), np.cumsum(uf[:-1] * np.diff(fine)[:, None], 0)])
    expected = np.array([np.interp(t, fine, qf[:, j]) for j in range(6)])
    np.testing.assert_allclose(x[:6], expected, atol=1e-4)
    np.testing.assert_allclose(x[6:], u.T, atol=1e-12)


def test_tool_pose_is_the_plants_pose_of_the_tool_body():
    """KinematicJoints' tool_pose output: the tool body's pose from the plant's own kinematics
    at the joints it outputs (EvalBodyPoseInWorld on a context of our own, and the tool's entry
    of its body_poses output), column by column (what tool_pose_input reads back)."""
    s = load_scenario(ROLL180)
    builder = DiagramBuilder()
    world = build_world(builder, s, with_rig=False, kinematic=True)
    q0 = np.radians(s.task.start_q_deg)
    arm = add_kinematic_interface(builder, world, q_start=q0, period=PERIOD, offset=OFFSET)
    table = np.random.default_rng(2).uniform(-0.5, 0.5, size=(30, 6))
    src = builder.AddSystem(HeldCommand(table))
    builder.Connect(src.get_output_port(), arm.command)
    diagram = builder.Build()
    sim = Simulator(diagram)
    joints = arm.tool_pose.get_system()
    plant_ctx = world.plant.CreateDefaultContext()
    idx = int(world.tool_body.index())
    for t in (0.0, 0.0371, 0.5, 1.0):
        sim.AdvanceTo(t)
        ctx = joints.GetMyContextFromRoot(sim.get_context())
        v = arm.tool_pose.Eval(ctx)
        world.plant.SetPositions(plant_ctx, arm.state.Eval(ctx)[:6])
        X_ref = world.plant.EvalBodyPoseInWorld(plant_ctx, world.tool_body).GetAsMatrix4()
        np.testing.assert_array_equal(v, X_ref.ravel(order="F"))
        np.testing.assert_array_equal(v, arm.body_poses.Eval(ctx)[idx].GetAsMatrix4().ravel("F"))
    assert not np.allclose(v, np.eye(4).ravel())


def test_joint_limits_stop_the_joint():
    s = load_scenario(ROLL180)
    world = build_world(DiagramBuilder(), s, with_rig=False, kinematic=True)
    q0 = np.clip(np.zeros(6), world.q_lower, world.q_upper)
    q0[0] = world.q_upper[0] - 0.01
    table = np.tile([0.5, 0, 0, 0, 0, 0], (40, 1))
    _, _, t, x = _run(table, q_start=q0)
    assert x[0].max() <= world.q_upper[0] + 1e-12
    late = t > 0.2
    np.testing.assert_allclose(x[0, late], world.q_upper[0])
    np.testing.assert_allclose(x[6, late], 0.0)


def test_lag_is_the_first_order_response_of_the_held_command():
    table = np.tile(np.radians([6.0, -4.0, 5.0, 10.0, -8.0, 12.0]), (40, 1))
    tau = 0.3
    _, q0, t, x = _run(table, lag_s=tau, duration=1.5)
    u = _held(table, t)
    lag = signal.lti([1.0], [tau, 1.0])
    for j in range(6):
        _, v, _ = signal.lsim(lag, u[:, j], t)
        np.testing.assert_allclose(x[6 + j], v, atol=2e-3 * abs(table[0, j]) + 1e-9)


@pytest.fixture(scope="module")
def both_kinds():
    out = {}
    for kind in ("dynamic", "kinematic"):
        s = load_scenario(ROLL180, overrides=[f"arm_interface.kind={kind}"])
        out[kind] = run_scenario(s)
    return out


def test_roll180_ends_the_same_on_both_arm_interfaces(both_kinds):
    dyn, kin = both_kinds["dynamic"], both_kinds["kinematic"]
    assert dyn.status == kin.status == "converged"
    assert abs(dyn.metrics["time_to_converge_s"] - kin.metrics["time_to_converge_s"]) <= 0.2
    for key in ("final_marker_error_mm", "final_image_error_px"):
        assert abs(dyn.metrics[key] - kin.metrics[key]) < 0.1, key
    assert kin.metrics["occluded_frames"] == 0
    # The same timing: frames at the same times, the same capture times delivered.
    n = min(len(dyn.log["t"]), len(kin.log["t"]))
    np.testing.assert_array_equal(dyn.log["t"][:n], kin.log["t"][:n])
    np.testing.assert_array_equal(
        dyn.log.series("observations", "t_capture")[:n],
        kin.log.series("observations", "t_capture")[:n],
    )
    # The tool paths agree within a few mm.
    centre_dyn, centre_kin = dyn.log["monitor_centre"][:, :n], kin.log["monitor_centre"][:, :n]
    gap = np.linalg.norm(centre_dyn - centre_kin, axis=0)
    assert gap.max() < 3e-3, gap.max()


def test_the_kinematic_loop_holds_the_command_between_frames(both_kinds):
    log = both_kinds["kinematic"].log
    cmd = log["monitor_command"]
    # Sampled at the frames, each sample is the command of the update after the previous frame:
    # it equals the joints' velocity at the frame (the arm follows it exactly).
    np.testing.assert_allclose(log["monitor_joint_speed"], np.abs(cmd), atol=1e-12)


def test_the_kinematic_loop_reads_the_tool_pose_as_it_would_the_body_poses():
    """The kinematic loop wires the arm's tool_pose (not body_poses) to the ideal sensor and the
    monitor; rewired to body_poses (an ``extend`` callback) the same run logs the same values,
    bit for bit."""
    s = load_scenario(ROLL180, overrides=["duration_s=2.0", "arm_interface.kind=kinematic"])

    def rewire(builder, loop):
        for block in (loop.sensor, loop.monitor):
            builder.Disconnect(loop.arm.tool_pose, block.GetInputPort("tool_pose"))
            builder.Connect(loop.arm.body_poses, block.GetInputPort("body_poses"))

    a, b = run_scenario(s), run_scenario(s, extend=rewire)
    assert sorted(a.log) == sorted(b.log) and len(a.log["t"]) == 51

    def timing(name):
        return any(word in name for word in ("step_us", "compute_us", "wall"))

    for name in a.log:
        if timing(name):
            continue
        x, y = np.asarray(a.log[name]), np.asarray(b.log[name])
        rows = a.log.rows(name)
        if rows and len(rows) == len(x):  # a vector channel: its timing rows left out
            keep = [i for i, row in enumerate(rows) if not timing(row)]
            x, y = x[keep], y[keep]
        np.testing.assert_array_equal(x, y, err_msg=name)


def test_the_state_output_is_advance_exactly():
    """KinematicJoints' state output (its float fast path when no joint reaches a limit) is
    advance() of the numpy arrays, bit for bit: joints inside, at and beyond the limits, NaN."""
    from projservo_drake.systems.arm import KinematicJoints

    s = load_scenario(ROLL180)
    world = build_world(DiagramBuilder(), s, with_rig=False, kinematic=True)
    lo, hi = world.q_lower, world.q_upper
    joints = KinematicJoints(
        plant=world.plant, q_start=np.zeros(6), q_lower=lo, q_upper=hi, period=PERIOD, offset=0.0
    )
    ctx = joints.CreateDefaultContext()
    rng = np.random.default_rng(4)
    reached = 0
    for k in range(300):
        q = rng.uniform(lo, hi)
        u = rng.normal(scale=rng.choice([0.1, 3.0]), size=6)
        if k % 50 == 7:
            u[k % 6] = np.nan
        t_k = 0.04 * rng.integers(0, 10)
        dt = rng.uniform(0.0, 0.2)
        ctx.get_mutable_discrete_state(0).set_value(np.concatenate([q, rng.normal(size=6), [t_k]]))
        joints.get_input_port(0).FixValue(ctx, u)
        ctx.SetTime(t_k + dt)
        w = ctx.get_discrete_state(0).get_value()[6:12]
        q_ref, w_ref = joints.advance(q, w, u, ctx.get_time() - t_k)  # the block's dt
        x = joints.GetOutputPort("state").Eval(ctx)
        np.testing.assert_array_equal(x, np.concatenate([q_ref, w_ref]))
        reached += not ((q_ref > lo) & (q_ref < hi)).all()
    assert 20 < reached < 280


def _push_law(joint: int, speed: float, reverse_at: float):
    """A plain LeafSystem law: joint ``joint`` at ``speed`` rad/s, reversed after
    ``reverse_at`` s; every other joint commanded to hold still."""

    class Push(LeafSystem):
        def __init__(self, *, setup, config):
            super().__init__()
            self.DeclareVectorOutputPort("joint_velocity_command", 6, self._calc)

        def _calc(self, context, output):
            v = np.zeros(6)
            v[joint] = speed if context.get_time() < reverse_at else -speed
            output.SetFromVector(v)

    return Push


def test_a_joint_pushed_into_its_limit_on_the_dynamic_arm_holds_the_others_still():
    # Joint 3 (index 2) at 1 rad/s from 90.9 deg into its 150 deg limit, held there for about
    # 2 s, then reversed. Its integrator winding up past the limit used to let the tracking
    # error grow without bound: joint 4, commanded to hold still, turned by 130 deg.
    s = load_scenario(
        ROLL180, overrides=["duration_s=3.5", "convergence.stop_when_converged=false"]
    )
    world = build_world(DiagramBuilder(), s, with_rig=False)
    upper = np.degrees(world.q_upper[2])
    r = run_scenario(s, controller=_push_law(2, 1.0, reverse_at=3.0))
    q = np.degrees(r.log["monitor_q"])
    t = r.log["t"]
    assert upper - 0.5 < q[2].max() <= upper + 0.5  # it reached the limit and stayed at it
    at_limit = (t > 1.5) & (t < 3.0)
    assert np.all(q[2, at_limit] > upper - 0.5)
    others = np.abs(q[3:] - q[3:, :1])
    assert others.max() < 5.0  # deg: the impact at the limit, no wind-up
    assert np.all(others[:, t > 2.5] < 0.5)
    # Reversed at 3 s: the joint leaves the limit at once (no wound-up integrator to unwind).
    assert q[2, -1] < upper - 10.0
