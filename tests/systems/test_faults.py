"""Fault knobs: dropped frames and outliers (the FrameFaults block after any sensor), rig bump,
joint-velocity lag, validation."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from projservo_drake.errors import ScenarioError
from projservo_drake.identify import cache_key
from projservo_drake.observations import unpack_observation
from projservo_drake.scenario import FaultsConfig, Scenario, load_scenario
from projservo_drake.systems.faults import FrameFaults, add_outliers, frame_faults
from projservo_drake.systems.sensors import IdealStereoSensor, StereoSensor, capture
from projservo_drake.world import ToolGeometry, cameras_of

RATE = 25.0


def _tool():
    p_TM = np.array(
        [
            [0.0, 0.05, -0.05, 0.03, -0.02, 0.0],
            [0.0, 0.0, 0.02, -0.03, -0.04, 0.0],
            [0, 0, 0, 0, 0, 0.05],
        ]
    )
    return ToolGeometry(p_TM, np.array([True] * 5 + [False]), np.eye(4))


def _facing_pose(cams):
    """Face at the rig's target, its normal towards the midpoint of the cameras."""
    at = np.array(Scenario().rig.look_at)
    z = 0.5 * (cams[0].p_WC + cams[1].p_WC) - at
    z /= np.linalg.norm(z)
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    X[:3, 3] = at
    return X


def _frames(n_frames, latency=0, drop_prob=0.0, outlier_prob=0.0, fault_seed=0):
    """Observations at the middle of each frame of a sensor watching a still tool, through
    the fault block when a fault is on."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    cams = cameras_of(Scenario())[:2]
    tool = _tool()
    X = _facing_pose(cams)
    builder = DiagramBuilder()
    sensor = builder.AddSystem(
        IdealStereoSensor(
            cameras=cams, tool=tool, tool_body_index=0, rate_hz=RATE, latency_frames=latency
        )
    )
    poses = builder.AddSystem(ConstantValueSource(AbstractValue.Make([RigidTransform(X)])))
    builder.Connect(poses.get_output_port(), sensor.get_input_port(0))
    out_port = sensor.get_output_port(0)
    if drop_prob or outlier_prob:
        faults = builder.AddSystem(
            FrameFaults(
                n_markers=tool.n_markers,
                image_sizes=[(c.width, c.height) for c in cams],
                rate_hz=RATE,
                drop_prob=drop_prob,
                outlier_prob=outlier_prob,
                seed=fault_seed,
            )
        )
        builder.Connect(out_port, faults.get_input_port(0))
        out_port = faults.get_output_port(0)
    builder.ExportOutput(out_port, "observations")
    diagram = builder.Build()
    sim = Simulator(diagram)
    context = sim.get_mutable_context()
    out = []
    for k in range(n_frames):
        sim.AdvanceTo((k + 0.5) / RATE)
        out.append(unpack_observation(diagram.get_output_port(0).Eval(context), tool.n_markers))
    clean = capture(cams, X, tool)
    return out, clean


def test_no_faults_by_default_every_frame_is_new_and_exact():
    obs, clean = _frames(40)
    t = np.array([o.t_capture for o in obs])
    np.testing.assert_allclose(t, np.arange(40) / RATE, atol=1e-9)
    for o in obs:
        assert o.valid1.all() and o.valid2.all()
        np.testing.assert_allclose(o.m1, clean[0][0], atol=1e-9)
        np.testing.assert_allclose(o.m2, clean[1][0], atol=1e-9)


def test_dropped_frames_repeat_the_previous_capture_at_the_rate_asked():
    obs, _ = _frames(400, drop_prob=0.3, fault_seed=4)
    t = np.array([o.t_capture for o in obs])
    repeated = np.diff(t) == 0
    assert abs(repeated.mean() - 0.3) < 0.07
    # A dropped frame delivers the last capture made, never a newer or an empty one.
    assert np.all(np.diff(t) >= 0) and t[0] == 0.0
    again, _ = _frames(400, drop_prob=0.3, fault_seed=4)
    np.testing.assert_array_equal(t, [o.t_capture for o in again])


def test_dropped_frames_with_latency_deliver_old_captures_only():
    obs, _ = _frames(200, latency=2, drop_prob=0.2, fault_seed=1)
    for k, o in enumerate(obs):
        newest_possible = (k - 2) / RATE
        assert o.t_capture <= newest_possible + 1e-9


def test_outliers_replace_detections_by_points_in_the_image():
    obs, clean = _frames(200, outlier_prob=0.1, fault_seed=2)
    cams = cameras_of(Scenario())[:2]
    wrong, total = 0, 0
    for o in obs:
        for m, valid, (uv, _), cam in zip((o.m1, o.m2), (o.valid1, o.valid2), clean, cams):
            assert valid.all()  # an outlier is a false detection, still marked valid
            off = np.linalg.norm(m - uv, axis=0) > 1e-6
            wrong += np.count_nonzero(off)
            total += off.size
            assert np.all((m[0] >= 0) & (m[0] <= cam.width - 1))
            assert np.all((m[1] >= 0) & (m[1] <= cam.height - 1))
    assert abs(wrong / total - 0.1) < 0.03


def test_rig_bump_moves_one_camera_in_its_own_frame_and_keeps_the_cache_key():
    base = Scenario()
    bumped = dataclasses.replace(
        base,
        faults=FaultsConfig(
            bump_camera=2, bump_translation_m=[0.01, 0.0, 0.0], bump_rotation_deg=[0.0, 2.0, 0.0]
        ),
    )
    c1, c2, X_WR = cameras_of(base)
    b1, b2, Y_WR = cameras_of(bumped)
    n1, n2, _ = cameras_of(bumped, bumped=False)
    np.testing.assert_allclose(b1.P, c1.P)
    np.testing.assert_allclose(n2.P, c2.P)
    np.testing.assert_allclose(Y_WR, X_WR)
    # 1 cm along the camera's own x axis, and a 2 degree turn about its y axis.
    np.testing.assert_allclose(b2.p_WC - c2.p_WC, 0.01 * c2.R_WC[:, 0], atol=1e-12)
    R = c2.R_WC.T @ b2.R_WC
    assert np.degrees(np.arccos(np.clip(R[0, 0], -1, 1))) == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_allclose(R[:, 1], [0, 1, 0], atol=1e-12)
    # The identified model is the one of the rig before the bump.
    assert cache_key(bumped) == cache_key(base)


def _joint_velocities(tau: float, qdot, duration: float = 1.5):
    """(t, v (6, T)) of the arm under a constant velocity command, with lag ``tau``."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

    from projservo_drake.systems.arm import add_joint_velocity_interface
    from projservo_drake.world import build_world

    s = load_scenario(overrides=[f"faults.joint_lag_s={tau}"])
    builder = DiagramBuilder()
    world = build_world(builder, s, with_rig=False)
    q0 = np.radians(s.task.start_q_deg)
    world.plant.SetDefaultPositions(world.arm, q0)
    arm = add_joint_velocity_interface(
        builder, world, s.arm_interface, q_start=q0, step_s=s.plant_step_s, joint_lag_s=tau
    )
    src = builder.AddSystem(ConstantVectorSource(qdot))
    builder.Connect(src.get_output_port(), arm.command)
    log = LogVectorOutput(arm.state, builder, 0.005)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(duration)
    data = log.FindLog(sim.get_context())
    return data.sample_times(), data.data()[6:]


def test_joint_lag_makes_the_joints_follow_the_command_with_its_time_constant():
    """faults.joint_lag_s = τ: the joints follow the command through 1 / (τ s + 1).

    The arm's tracking is linear in the command, so the lagged run's joint velocities are the
    unlagged run's passed through the first-order lag, computed here independently
    (scipy.signal.lsim); the lag also shows on its own: at t = τ the joints are near
    1 - 1/e of the commanded speed, and without it they are almost there.
    """
    from scipy import signal

    tau = 0.3
    qdot = np.radians([6.0, -4.0, 5.0, 10.0, -8.0, 12.0])
    t, v_free = _joint_velocities(0.0, qdot)
    t_lag, v_lag = _joint_velocities(tau, qdot)
    np.testing.assert_allclose(t_lag, t)
    lag = signal.lti([1.0], [tau, 1.0])
    for j in range(6):
        _, expected, _ = signal.lsim(lag, v_free[j], t)
        np.testing.assert_allclose(v_lag[j], expected, atol=0.01 * abs(qdot[j]))
    k = int(np.searchsorted(t, tau))
    ratio_lag, ratio_free = v_lag[:, k] / qdot, v_free[:, k] / qdot
    np.testing.assert_allclose(ratio_lag, 1 - np.exp(-1), atol=0.1)
    assert np.all(ratio_free > 0.95)


@pytest.mark.parametrize(
    "item, field",
    [
        ("faults.drop_prob=1.0", "faults.drop_prob"),
        ("faults.outlier_prob=-0.1", "faults.outlier_prob"),
        ("faults.bump_camera=3", "faults.bump_camera"),
        ("faults.bump_translation_m=[0.1, 0.0]", "faults.bump_translation_m"),
        ("faults.joint_lag_s=-1", "faults.joint_lag_s"),
        ("faults.joint_lag_s=1e-9", "faults.joint_lag_s"),  # shorter than the plant step
        ("faults.joint_lag_s=0.0009", "faults.joint_lag_s"),
        ("faults.nope=1", "faults.nope"),
    ],
)
def test_fault_validation_names_the_field(item, field):
    with pytest.raises(ScenarioError, match=f"^{field}"):
        load_scenario(overrides=[item])


class _Replay(StereoSensor):
    """A sensor whose capture k shows the markers at pixels 100 + k + marker index."""

    def __init__(self, *, unrestricted, latency):
        super().__init__(
            n_markers=3, rate_hz=RATE, latency_frames=latency, unrestricted=unrestricted
        )

    def measure(self, context):
        from projservo_drake.observations import pack_observation

        k = self.frame_index(context.get_time())
        uv = 100.0 + k + np.array([[0.0, 1.0, 2.0], [10.0, 11.0, 12.0]])
        return pack_observation(uv, uv + 50, [True] * 3, [True, True, False], 0.0)


def _through_faults(sensor, n_frames, **faults):
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    builder.AddSystem(sensor)
    block = builder.AddSystem(
        FrameFaults(n_markers=3, image_sizes=[(640, 480), (640, 480)], rate_hz=RATE, **faults)
    )
    builder.Connect(sensor.get_output_port(0), block.get_input_port(0))
    builder.ExportOutput(block.get_output_port(0), "observations")
    diagram = builder.Build()
    sim = Simulator(diagram)
    out = []
    for k in range(n_frames):
        sim.AdvanceTo((k + 0.5) / RATE)
        out.append(diagram.get_output_port(0).Eval(sim.get_context()).copy())
    return np.array(out)


@pytest.mark.parametrize("latency", [0, 2])
def test_fault_block_delivers_the_last_kept_capture_after_either_kind_of_sensor(latency):
    """Dropped frames: the delivered capture is the newest one not dropped, whether the sensor
    updates discretely or unrestricted (the two orders of updates at a frame time). The drops
    are recomputed here from the documented seeding, (seed, capture frame, 7)."""
    faults = dict(drop_prob=0.3, outlier_prob=0.1, seed=5)
    n = 120
    discrete = _through_faults(_Replay(unrestricted=False, latency=latency), n, **faults)
    unrestricted = _through_faults(_Replay(unrestricted=True, latency=latency), n, **faults)
    np.testing.assert_array_equal(discrete, unrestricted)
    dropped = [np.random.default_rng([5, j, 7]).random() < 0.3 for j in range(n)]
    dropped[0] = False  # nothing earlier to deliver
    for k in range(n):
        newest = k - latency  # capture the sensor delivers at frame k
        if newest < 0:
            assert discrete[k, -1] < 0
            continue
        kept = max(j for j in range(newest + 1) if not dropped[j])
        assert discrete[k, -1] == pytest.approx(kept / RATE, abs=1e-12)
    # Outliers: the invalid marker stays invalid (NaN), some valid ones moved.
    # layout [u1 v1 u2 v2 (3 each), valid1, valid2, t]: camera 2's marker 2 is u2[2], v2[2]
    assert np.all(np.isnan(discrete[latency:, [8, 11]]))
    moved = np.abs(discrete[latency:, 0] - (100.0 + discrete[latency:, -1] * RATE)) > 1e-9
    assert 0.03 < moved.mean() < 0.2


def test_fault_block_without_faults_is_a_pass_through():
    clean = _through_faults(_Replay(unrestricted=False, latency=1), 30)
    same = _through_faults(_Replay(unrestricted=False, latency=1), 30, drop_prob=0.0, seed=1)
    np.testing.assert_array_equal(clean, same)


def test_outliers_stay_inside_each_camera_image():
    rng = np.random.default_rng(0)
    uv = np.zeros((2, 500))
    valid = np.ones(500, bool)
    (a, _), (b, _) = add_outliers([(uv, valid), (uv, valid)], [(100, 50), (30, 20)], 1.0, rng)
    assert a[0].max() <= 99 and a[1].max() <= 49 and b[0].max() <= 29 and b[1].max() <= 19
    assert a.min() >= 0 and b.min() >= 0 and a[0].max() > 90 and b[1].max() > 17


def test_frame_faults_draw_from_the_capture_frame_not_the_delivery_time():
    from projservo_drake.observations import pack_observation

    uv = np.full((2, 3), 5.0)
    obs = pack_observation(uv, uv, [True] * 3, [True] * 3, 7 / RATE)
    kw = dict(n_markers=3, image_sizes=[(640, 480)] * 2, rate_hz=RATE, outlier_prob=0.5)
    a = frame_faults(obs, drop_prob=0.5, seed=2, **kw)
    b = frame_faults(obs, drop_prob=0.5, seed=2, **kw)
    assert a[0] == b[0] and np.array_equal(a[1], b[1])
    assert a[0] == (np.random.default_rng([2, 7, 7]).random() < 0.5)


def test_rendered_sensor_accepts_faults():
    from pathlib import Path

    rendered = Path(__file__).parents[2] / "diagrams" / "roll180_rendered.yaml"
    s = load_scenario(rendered, overrides=["faults.drop_prob=0.1", "faults.outlier_prob=0.01"])
    assert s.sensor.kind == "rendered" and s.faults.drop_prob == 0.1
