"""Ideal stereo sensor: projection, missing-marker rules, rate and latency."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from projservo_drake.observations import unpack_observation
from projservo_drake.scenario import Scenario
from projservo_drake.systems.sensors import FrameGenerators, IdealStereoSensor, capture
from projservo_drake.world import ToolGeometry, build_world, cameras_of


@pytest.fixture(scope="module")
def rig():
    cam1, cam2, X_WR = cameras_of(Scenario())
    return cam1, cam2, X_WR


def test_projection_matches_opencv(rig):
    cam = rig[0]
    rng = np.random.default_rng(1)
    p_W = np.array(Scenario().rig.look_at)[:, None] + rng.uniform(-0.2, 0.2, (3, 20))
    uv, depth = cam.project(p_W)
    R_CW = cam.R_WC.T
    rvec, _ = cv2.Rodrigues(R_CW)
    tvec = -R_CW @ cam.p_WC
    uv_cv, _ = cv2.projectPoints(p_W.T.copy(), rvec, tvec, cam.K, np.zeros(5))
    np.testing.assert_allclose(uv.T, uv_cv[:, 0, :], atol=1e-9)
    assert np.all(depth > 0)


def _tool():
    p_TM = np.array([[0.0, 0.05, -0.05, 0.0], [0.0, 0.0, 0.02, 0.0], [0.0, 0.0, 0.0, 0.05]])
    return ToolGeometry(p_TM, np.array([True, True, True, False]), np.eye(4))


def _pose_facing(cam, towards=True, at=None):
    """Tool pose at ``at`` with the face normal (tool z) towards/away from cam."""
    at = np.asarray(at if at is not None else [0.68, 0.1, 0.7], float)
    z = cam.p_WC - at
    z /= np.linalg.norm(z)
    if not towards:
        z = -z
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    X = np.eye(4)
    X[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    X[:3, 3] = at
    return X


def test_face_turned_away_hides_face_markers_only(rig):
    cam1, cam2, _ = rig
    tool = _tool()
    (uv1, v1), (uv2, v2) = capture((cam1, cam2), _pose_facing(cam1, True), tool)
    assert v1.all() and v2.all()
    (uv1, v1), (uv2, v2) = capture((cam1, cam2), _pose_facing(cam1, False), tool)
    np.testing.assert_array_equal(v1, [False, False, False, True])
    np.testing.assert_array_equal(v2, [False, False, False, True])


def test_out_of_image_and_behind_camera_are_missing(rig):
    cam1, cam2, _ = rig
    tool = _tool()
    # Far to the side: outside both images.
    X = _pose_facing(cam1, True, at=[0.68, 3.0, 0.7])
    (_, v1), (_, v2) = capture((cam1, cam2), X, tool)
    assert not v1.any() and not v2.any()
    # Behind camera 1.
    behind = cam1.p_WC - 0.5 * cam1.R_WC[:, 2]
    X = _pose_facing(cam1, True, at=behind)
    (_, v1), _ = capture((cam1, cam2), X, tool)
    assert not v1.any()


def test_noise_statistics_and_seed(rig):
    cam1, cam2, _ = rig
    tool = _tool()
    X = _pose_facing(cam1, True)
    clean = capture((cam1, cam2), X, tool)[0][0]
    draws = np.array(
        [
            capture((cam1, cam2), X, tool, 0.5, np.random.default_rng([3, k]))[0][0]
            for k in range(400)
        ]
    )
    err = draws - clean
    assert abs(err.std() - 0.5) < 0.03 and abs(err.mean()) < 0.03
    again = capture((cam1, cam2), X, tool, 0.5, np.random.default_rng([3, 0]))[0][0]
    np.testing.assert_array_equal(again, draws[0])


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_rate_and_latency_of_the_sample_times(latency):
    scenario = Scenario()
    builder = DiagramBuilder()
    world = build_world(builder, scenario, with_rig=False)
    rate = 20.0
    sensor = builder.AddSystem(
        IdealStereoSensor(
            cameras=world.cameras,
            tool=world.tool,
            tool_body_index=world.tool_body.index(),
            rate_hz=rate,
            latency_frames=latency,
        )
    )
    builder.Connect(world.plant.get_body_poses_output_port(), sensor.get_input_port(0))
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(6)))
    builder.Connect(zero.get_output_port(), world.plant.get_actuation_input_port())
    # Log at 1 kHz to see exactly when the output changes.
    log = LogVectorOutput(sensor.get_output_port(0), builder, 0.001)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.5)
    data = log.FindLog(sim.get_context())
    n = world.tool.n_markers
    t_cap = np.array([unpack_observation(x, n).t_capture for x in data.data().T])
    times = data.sample_times()
    checked = 0
    for t, tc in zip(times, t_cap):
        if abs(t * rate - round(t * rate)) < 1e-6:
            continue  # at a frame time the log may precede the update
        checked += 1
        k = np.floor(t * rate)  # frames taken so far: 0 .. k
        expected = (k - latency) / rate
        if expected < 0:
            assert tc < 0
        else:
            assert tc == pytest.approx(expected, abs=1e-9), (t, tc)
    assert checked > 400


def test_the_sensor_measures_what_capture_returns(rig):
    """IdealStereoSensor.measure (both cameras stacked) against capture (one camera at a time):
    the same pixels to rounding, the same noise draws and the same missing markers, on poses
    facing either camera, turned away, partly out of the images and behind a camera."""
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    cam1, cam2, _ = rig
    rng = np.random.default_rng(8)
    tool = ToolGeometry(rng.uniform(-0.08, 0.08, (3, 8)), np.arange(8) < 6, np.eye(4))
    poses = [
        _pose_facing(cam1, True),
        _pose_facing(cam2, False),
        _pose_facing(cam2, True, cam1.p_WC - 0.3 * cam1.R_WC[:, 2]),
    ]
    for _ in range(20):
        X = np.eye(4)
        X[:3, :3] = RotationMatrix(RollPitchYaw(*rng.uniform(-np.pi, np.pi, 3))).matrix()
        X[:3, 3] = np.array([0.68, 0.1, 0.7]) + rng.normal(scale=rng.choice([0.05, 0.5]), size=3)
        poses.append(X)
    missing = 0
    for noise in (0.0, 0.5):
        sensor = IdealStereoSensor(
            cameras=(cam1, cam2), tool=tool, tool_body_index=0, rate_hz=25.0, noise_px=noise, seed=4
        )
        ctx = sensor.CreateDefaultContext()
        for k, X in enumerate(poses):
            ctx.SetTime(k / 25.0)
            sensor.get_input_port(0).FixValue(ctx, AbstractValue.Make([RigidTransform(X)]))
            obs = unpack_observation(sensor.measure(ctx), 8)
            rng_k = np.random.default_rng([4, k]) if noise > 0 else None
            (uv1, v1), (uv2, v2) = capture((cam1, cam2), X, tool, noise, rng_k)
            np.testing.assert_array_equal(obs.valid1, v1)
            np.testing.assert_array_equal(obs.valid2, v2)
            np.testing.assert_allclose(obs.m1[:, v1], uv1[:, v1], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(obs.m2[:, v2], uv2[:, v2], rtol=1e-12, atol=1e-9)
            missing += np.count_nonzero(~v1) + np.count_nonzero(~v2)
            # The same pose through the tool_pose input (the kinematic loop's): the same vector.
            ctx2 = sensor.CreateDefaultContext()
            ctx2.SetTime(k / 25.0)
            X4 = RigidTransform(X).GetAsMatrix4()
            sensor.GetInputPort("tool_pose").FixValue(ctx2, X4.ravel(order="F"))
            np.testing.assert_array_equal(sensor.measure(ctx2), sensor.measure(ctx))
    assert missing > 0


def test_marker_projection_is_each_camera_s_and_keeps_the_last_pose(rig):
    """rig.MarkerProjection (shared by the loop's sensor and monitor): the markers of a pose
    through each PinholeCamera one by one; the same pose gives the kept result, another pose
    a new one; the arrays are read-only (a shared result cannot be changed by one reader)."""
    from projservo_drake.rig import MarkerProjection

    cam1, cam2, _ = rig
    tool = _tool()
    proj = MarkerProjection((cam1, cam2), tool.p_TM)
    X1, X2 = _pose_facing(cam1, True), _pose_facing(cam2, False, [0.7, 0.0, 0.65])
    for X in (X1, X2):
        p, uv, depth = proj(X)
        p_ref = X[:3, :3] @ tool.p_TM + X[:3, 3:4]
        np.testing.assert_allclose(p, p_ref, rtol=0, atol=1e-15)
        for k, cam in enumerate((cam1, cam2)):
            uv_k, depth_k = cam.project(p_ref)
            np.testing.assert_allclose(uv[k], uv_k, rtol=1e-13, atol=1e-9)
            np.testing.assert_allclose(depth[k], depth_k, rtol=1e-13, atol=1e-15)
        assert not (p.flags.writeable or uv.flags.writeable or depth.flags.writeable)
        with pytest.raises(ValueError):
            uv[0, 0, 0] = 0.0
    a = proj(X1)
    assert proj(X1.copy()) is a  # the kept result for an equal pose
    assert proj(X2)[1] is not a[1] and not np.allclose(proj(X2)[1], a[1])


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    frames=st.lists(st.integers(0, 2**33), min_size=1, max_size=6),
    tail=st.lists(st.integers(0, 2**32 - 1), max_size=2),
)
def test_frame_generators_are_numpys_default_rng(seed, frames, tail):
    """FrameGenerators' frame k draws what np.random.default_rng([seed, k, *tail]) draws (same
    state, same normals) for any seed and frame, consecutive or not, past 2**32 too."""
    gens = FrameGenerators(head=(seed,), tail=tuple(tail), block=8)
    for f in [*frames, frames[0] + 1, frames[0] + 9, 0]:
        ours, numpys = gens(f), np.random.default_rng([seed, f, *tail])
        assert ours.bit_generator.state == numpys.bit_generator.state
        np.testing.assert_array_equal(ours.normal(0.0, 0.5, 7), numpys.normal(0.0, 0.5, 7))


def test_frame_generators_fall_back_outside_numpys_one_word_ints():
    """Entropy that is not one 32-bit word an entry (a seed of 2**32 or more, more than 4 entries
    in all) still gets numpy's stream (default_rng itself); a negative frame numpy's error."""
    for head, tail in [((2**32,), ()), ((1, 2, 3), (4,))]:
        gens = FrameGenerators(head=head, tail=tail)
        for f in (0, 5):
            expected = np.random.default_rng([*head, f, *tail]).random(3)
            np.testing.assert_array_equal(gens(f).random(3), expected)
    with pytest.raises(ValueError):
        FrameGenerators(head=(0,))(-1)
