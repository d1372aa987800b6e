"""On-site identification in the simulated world, checked against Drake's ground truth."""

import os

import numpy as np
import pytest

from projservo_drake.analysis.ground_truth import (
    euclidean_joint_operators,
    evaluate_model,
    true_projective_frame,
)
from projservo_drake.identify import cache_key, identify, projective_model_for
from projservo_drake.observations import pack_observation, unpack_observation, unpack_points
from projservo_drake.scenario import load_scenario
from projservo_drake.systems.reconstruction import reconstruct
from projservo_drake.world import cameras_of, kinematic_plant, marker_positions, tool_pose

ROLL180 = os.path.join(os.path.dirname(__file__), "..", "diagrams", "roll180.yaml")


@pytest.fixture(scope="module")
def noiseless():
    s = load_scenario(ROLL180, overrides=["sensor.noise_px=0", "identification.cache=false"])
    return s, identify(s)


def test_identified_operators_match_drake_joint_axes(noiseless):
    s, model = noiseless
    gt = evaluate_model(model, s, n_configs=20)
    assert gt["operator_error"] < 2e-3, gt
    assert gt["prediction_rms_px"] < 0.02, gt


def test_projective_forward_kinematics_predicts_pixels(noiseless):
    s, model = noiseless
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    cams = cameras_of(s)[:2]
    q = model.kinematics.q_home + np.radians([15, -10, 12, -25, 20, 30])
    plant.SetPositions(ctx, q)
    p_W = marker_positions(tool_pose(plant, ctx, tool_body), tool)
    for cam, m in zip(cams, model.predict_pixels(q)):
        np.testing.assert_allclose(m, cam.project(p_W)[0], atol=0.05)


def test_reconstruction_is_the_true_points_through_the_projective_frame(noiseless):
    """M ~ H_PE^-1 (X, 1) with a positive scale for every marker."""
    s, model = noiseless
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    cams = cameras_of(s)[:2]
    H_PE = true_projective_frame(model.stereo.P1, model.stereo.P2, cams)
    q = model.kinematics.q_home + np.radians([5, 5, -5, 10, -10, 20])
    plant.SetPositions(ctx, q)
    p_W = marker_positions(tool_pose(plant, ctx, tool_body), tool)
    (uv1, _), (uv2, _) = [cam.project(p_W) for cam in cams]
    obs = unpack_observation(pack_observation(uv1, uv2, np.ones(8), np.ones(8), 0.0), 8)
    M, valid, _ = unpack_points(reconstruct(model.stereo, obs), 8)
    assert valid.all()
    E = H_PE @ M
    scale = E[3]
    assert np.all(scale > 0)
    # 0.3 mm: the noise-free model still carries the bundle adjustment residual.
    np.testing.assert_allclose(E[:3] / scale, p_W, atol=3e-4)


def test_operators_of_a_known_twist_are_conjugated_exactly():
    """The ground-truth operator builder itself: exp(theta T) rotates about the joint axis."""
    from scipy.linalg import expm

    s = load_scenario(ROLL180)
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    q0 = np.radians(s.task.start_q_deg)
    plant.SetPositions(ctx, q0)
    from pydrake.multibody.tree import JointIndex

    joints = [plant.get_joint(JointIndex(i)) for i in range(plant.num_joints())]
    joints = [j for j in joints if j.num_positions() == 1]
    T = euclidean_joint_operators(plant, ctx, joints)
    p0 = marker_positions(tool_pose(plant, ctx, tool_body), tool)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = 0.3
        plant.SetPositions(ctx, q0 + dq)
        p1 = marker_positions(tool_pose(plant, ctx, tool_body), tool)
        pred = expm(0.3 * T[j]) @ np.vstack([p0, np.ones(8)])
        np.testing.assert_allclose(pred[:3], p1, atol=1e-9)


def test_model_cache_is_keyed_by_rig_and_settings(tmp_path, monkeypatch):
    monkeypatch.setenv("PROJSERVO_CACHE", str(tmp_path))
    s = load_scenario(ROLL180, overrides=["identification.trial_angles_deg=[-10, 10]"])
    other = load_scenario(
        ROLL180, overrides=["identification.trial_angles_deg=[-10, 10]", "rig.baseline=0.35"]
    )
    assert cache_key(s) != cache_key(other)
    assert cache_key(s) == cache_key(
        load_scenario(
            ROLL180, overrides=["identification.trial_angles_deg=[-10, 10]", "duration_s=3"]
        )
    )
    m1, src1 = projective_model_for(s)
    m2, src2 = projective_model_for(s)
    assert (src1, src2) == ("identified", "cache")
    np.testing.assert_array_equal(m1.H_hat, m2.H_hat)


def test_saved_model_is_used_by_name(tmp_path, noiseless):
    s, model = noiseless
    path = tmp_path / "m.npz"
    model.save(path)
    named = load_scenario(ROLL180, overrides=[f"identification.model={path}"])
    loaded, source = projective_model_for(named)
    assert source == "file"
    np.testing.assert_array_equal(loaded.H_hat, model.H_hat)


def test_point_jacobians_match_drake_through_the_projective_frame(noiseless):
    """J_M = [Ĥ_j|Q M] [12], mapped to Euclidean velocities, is Drake's Jacobian."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from projservo_drake.analysis.ground_truth import workspace_projective_frame
    from projservo_drake.projective.kinematics import point_jacobians

    s, model = noiseless
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    rng = np.random.default_rng(4)
    qs = [model.kinematics.q_home + np.radians(rng.uniform(-20, 20, 6)) for _ in range(12)]
    cams = cameras_of(s)[:2]
    recon, truth = [], []
    for q in qs:
        plant.SetPositions(ctx, q)
        p_W = marker_positions(tool_pose(plant, ctx, tool_body), tool)
        recon.append(model.stereo.triangulate(*[c.project(p_W)[0] for c in cams]))
        truth.append(p_W)
    H_PE = workspace_projective_frame(np.hstack(recon), np.hstack(truth))
    for q in qs[:4]:
        plant.SetPositions(ctx, q)
        Jv = plant.CalcJacobianTranslationalVelocity(
            ctx,
            JacobianWrtVariable.kV,
            tool_body.body_frame(),
            tool.p_TM,
            plant.world_frame(),
            plant.world_frame(),
        ).reshape(-1, 3, 6)
        M = model.predict_points(q)
        J_M = point_jacobians(model.kinematics.operators_at(q), M)  # (N, 4, 6)
        E = H_PE @ M  # (4, N)
        JE = np.einsum("ab,nbj->naj", H_PE, J_M)
        w = E[3][:, None, None]
        X = (E[:3] / E[3]).T[:, :, None]
        J_euclid = JE[:, :3] / w - X * JE[:, 3:4] / w
        scale = np.abs(Jv).max()
        np.testing.assert_allclose(J_euclid, Jv, atol=2e-3 * scale)
        # And against finite differences of the projective forward kinematics.
        h = 1e-6
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = h
            fd = (model.predict_points(q + dq) - model.predict_points(q - dq)) / (2 * h)
            np.testing.assert_allclose(J_M[:, :, j].T, fd, atol=1e-6 * np.abs(M).max())


def test_reconstruction_rejects_an_outlier_detection(noiseless):
    """A wrong point in one image is off its epipolar line: the marker is dropped."""
    s, model = noiseless
    plant, tool_body, tool = kinematic_plant(s.models)
    ctx = plant.CreateDefaultContext()
    cams = cameras_of(s)[:2]
    plant.SetPositions(ctx, model.kinematics.q_home)
    p_W = marker_positions(tool_pose(plant, ctx, tool_body), tool)
    uv1, uv2 = [c.project(p_W)[0] for c in cams]
    rng = np.random.default_rng(2)
    uv1 = uv1 + rng.normal(0, 0.5, uv1.shape)
    uv2 = uv2 + rng.normal(0, 0.5, uv2.shape)
    uv2[:, 3] = [100.0, 400.0]  # marker 3 replaced by a stray point in camera 2
    obs = unpack_observation(pack_observation(uv1, uv2, np.ones(8), np.ones(8), 0.0), 8)
    _, valid, _ = unpack_points(reconstruct(model.stereo, obs), 8)
    np.testing.assert_array_equal(valid, np.arange(8) != 3)
    _, valid_all, _ = unpack_points(reconstruct(model.stereo, obs, np.inf), 8)
    assert valid_all.all()


def test_a_model_far_above_its_noise_is_reported_on_stderr(capsys):
    # (a probe's case: stiff tracking gains on a coarse plant step, the arm never reached its
    # trial poses: RMS 26.2 px against 0.46 px of noise, and every run stopped markers_missing)
    from types import SimpleNamespace

    from projservo_drake.identify import warn_if_poor

    poor = SimpleNamespace(summary={"rms_px": 26.2, "noise_estimate_px": 0.461})
    assert warn_if_poor(poor)
    line = capsys.readouterr().err.strip()
    assert line.startswith("projservo: warning: identification: ") and "26.2 px" in line
    assert len(line.splitlines()) == 1
    # models of this repository's scenarios: RMS close to the noise, or a few times it with the
    # rendered sensor's detection bias; no model summary at all (an old file): no warning
    for rms, noise in ((0.49, 0.5), (1.58, 0.5), (1.96, 2.01), (0.6, 0.0)):
        assert not warn_if_poor(
            SimpleNamespace(summary={"rms_px": rms, "noise_estimate_px": noise})
        )
    assert not warn_if_poor(SimpleNamespace(summary={}))
    assert capsys.readouterr().err == ""
