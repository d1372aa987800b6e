"""Projective self-calibration of the arm against the synthetic ground-truth world.

The identified operators are compared with the true ones, ``H_PE^-1 T̂_j H_PE``, in
the identified frame. ``H_PE`` of that frame is fitted (4D DLT) on the model's own
triangulation of noise-free pixels of the markers over held-out configurations
within ±30° of home: the frame the model's cameras build over the workspace. (The
camera-based fit ``h_pe_from_cameras`` is exact without noise and is checked
there; with noise it is dominated by the directions of ``P2`` that a 15 cm
workspace barely constrains, which do not matter inside the workspace.)
"""

import numpy as np
import pytest

from projservo_drake.projective import identification as idf
from projservo_drake.projective.identification import (
    RECOMMENDED_TRIAL_ANGLES_DEG,
    HomeObservation,
    ProjectiveArmModel,
    TrialObservation,
    dlt_homography_4d,
    identify_arm,
    upgrade_from_operators,
)
from projservo_drake.projective.lie import is_rotation_operator, normalize_rotation
from projservo_drake.projective.stereo import ProjectiveError, triangulate
from tests.projective.synthetic import (
    configurations_around_home,
    h_pe_from_cameras,
    h_pe_from_points,
    make_world,
    true_projective_operators,
)

# The noisy tests use the recommended schedule: 4 angles per joint, 24 trials.
ANGLES_DEG = RECOMMENDED_TRIAL_ANGLES_DEG


def observe(world, q, noise_px, rng):
    """Pixels (2, 8) of both cameras, with validity = in front and inside the image."""
    X = world.marker_points(q)
    out = []
    for cam in world.cameras:
        uv, depth = cam.project(X)
        valid = (depth > 0) & (uv[0] >= 0) & (uv[0] < cam.width)
        valid &= (uv[1] >= 0) & (uv[1] < cam.height)
        if noise_px > 0:
            uv = uv + rng.normal(scale=noise_px, size=uv.shape)
        out.append((uv, valid))
    (m1, v1), (m2, v2) = out
    return m1, m2, v1, v2


def make_data(world, noise_px, seed, angles_deg=ANGLES_DEG):
    rng = np.random.default_rng(seed)
    home = HomeObservation(*observe(world, world.q_home, noise_px, rng))
    trials = []
    for j, angles in enumerate(angles_deg):
        for a in np.radians(angles):
            q = world.q_home.copy()
            q[j] += a
            trials.append(TrialObservation(j, float(a), *observe(world, q, noise_px, rng)))
    return home, trials


def held_out(world, n=30, seed=7):
    return configurations_around_home(world, n, np.radians(30.0), np.random.default_rng(seed))


def workspace_frame(model, world, qs):
    """H_PE (4, 4) of the model's frame, from its triangulation of exact pixels at qs."""
    M, X = [], []
    for q in qs:
        Xq = world.marker_points(q)
        m1, m2 = world.pixels_of(Xq)
        M.append(triangulate(model.stereo.P1, model.stereo.P2, m1, m2))
        X.append(Xq)
    return h_pe_from_points(np.hstack(M), np.hstack(X))


def operator_errors(model, world, H_PE):
    """(6,) relative Frobenius errors ||Ĥ_j - Ĥ_j^true|| / ||Ĥ_j^true||.

    Both are unit rotation operators; no sign flip is allowed (the trial angles fix it).
    """
    true = true_projective_operators(world, H_PE)
    errs = []
    for H, T in zip(model.H_hat, true):
        T = normalize_rotation(T)
        errs.append(np.linalg.norm(H - T) / np.linalg.norm(T))
    return np.array(errs)


def prediction_rms(model, world, qs):
    """RMS (px) of predicted minus exact marker pixels over configurations qs, both cameras."""
    r = []
    for q in qs:
        m1, m2 = world.pixels(q)
        p1, p2 = model.predict_pixels(q)
        r.append(np.concatenate([p1 - m1, p2 - m2]).ravel())
    return float(np.sqrt(np.mean(np.concatenate(r) ** 2)))


@pytest.fixture(scope="module")
def world():
    return make_world()


@pytest.fixture(scope="module")
def exact_model(world):
    home, trials = make_data(world, 0.0, 0, angles_deg=[(-20.0, 20.0)] * 6)
    return identify_arm(home=home, trials=trials, q_home=world.q_home)


@pytest.fixture(scope="module", params=[0.3, 0.5])
def noisy(request, world):
    noise = request.param
    home, trials = make_data(world, noise, 11)
    return noise, identify_arm(home=home, trials=trials, q_home=world.q_home)


# -- noise-free: exact recovery -----------------------------------------------------
def test_exact_operators_equal_truth_in_camera_frame(exact_model, world):
    errs = operator_errors(exact_model, world, h_pe_from_cameras(exact_model.stereo, world))
    np.testing.assert_array_less(errs, 1e-6)
    for H in exact_model.H_hat:
        assert is_rotation_operator(H, rtol=1e-9)


def test_exact_operators_equal_truth_in_workspace_frame(exact_model, world):
    H_PE = workspace_frame(exact_model, world, held_out(world))
    np.testing.assert_array_less(operator_errors(exact_model, world, H_PE), 1e-6)


def test_exact_prediction_and_fit(exact_model, world):
    assert prediction_rms(exact_model, world, held_out(world)) < 1e-6
    assert exact_model.summary["rms_px"] < 1e-6
    np.testing.assert_array_less(exact_model.trial_residuals_px, 1e-6)
    # The home markers are the oriented triangulation of the home pixels.
    m1, m2 = world.pixels(world.q_home)
    np.testing.assert_allclose(exact_model.stereo.project(exact_model.M_home)[0], m1, atol=1e-6)
    # F of the refined cameras is their epipolar geometry.
    x1, x2 = np.vstack([m1, np.ones(8)]), np.vstack([m2, np.ones(8)])
    F = exact_model.stereo.F
    np.testing.assert_allclose(
        np.sum(x2 * (F @ x1), axis=0) / np.linalg.norm(F @ x1, axis=0)[None], 0, atol=1e-6
    )
    assert np.all(exact_model.stereo.P1[2] @ exact_model.M_home > 0)


def test_linear_start_alone_is_exact_without_noise(world):
    home, trials = make_data(world, 0.0, 0, angles_deg=[(-20.0, 20.0)] * 6)
    model = identify_arm(home=home, trials=trials, q_home=world.q_home, starts=("linear",))
    assert model.summary["start"] == "linear"
    errs = operator_errors(model, world, h_pe_from_cameras(model.stereo, world))
    np.testing.assert_array_less(errs, 1e-6)


def test_upgrade_makes_operators_euclidean(exact_model):
    G = exact_model.upgrade
    for H in exact_model.H_hat:
        T = G @ H @ np.linalg.inv(G)
        np.testing.assert_allclose(T[3], 0.0, atol=1e-9)
        np.testing.assert_allclose(T[:3, :3], -T[:3, :3].T, atol=1e-9)


# -- noisy: accuracy targets --------------------------------------------------------
def test_noisy_operator_error(noisy, world):
    noise, model = noisy
    qs = held_out(world)
    errs = operator_errors(model, world, workspace_frame(model, world, qs))
    # Targets: about 1 % at 0.3 px, <= 2 % at 0.5 px (mean over joints). Joint 4
    # (forearm roll, axis close to the tool) is the worst, about twice the mean
    # (over 20 seeds: 1.4 % at 0.3 px, 2.4 % at 0.5 px on average).
    mean_tol, max_tol = {0.3: (0.012, 0.03), 0.5: (0.02, 0.05)}[noise]
    assert errs.mean() < mean_tol, errs
    assert errs.max() < max_tol, errs
    for H in model.H_hat:
        assert is_rotation_operator(H, rtol=1e-9)


def test_noisy_prediction_at_held_out_configurations(noisy, world):
    noise, model = noisy
    assert prediction_rms(model, world, held_out(world)) < {0.3: 0.6, 0.5: 1.0}[noise]
    # The fit leaves about the noise, per pixel coordinate.
    assert 0.8 * noise < model.summary["rms_px"] < 1.2 * noise
    assert model.summary["fit_ok"]


def test_partial_visibility_is_used(world):
    """Markers missing in some trial views (and one never seen at home) are handled."""
    home, trials = make_data(world, 0.0, 0, angles_deg=[(-20.0, 20.0)] * 6)
    home = HomeObservation(home.m1, home.m2, home.valid1, home.valid2.copy())
    home.valid2[7] = False  # marker 7 not modelled
    rng = np.random.default_rng(3)
    for t in trials:
        t.valid1[rng.integers(8)] = False
        t.m1[:, ~t.valid1] = np.nan
    model = identify_arm(home=home, trials=trials, q_home=world.q_home)
    assert np.isnan(model.M_home[:, 7]).all()
    assert model.summary["n_markers"] == 7
    H_PE = h_pe_from_cameras(model.stereo, world)
    np.testing.assert_array_less(operator_errors(model, world, H_PE), 1e-6)


# -- save / load -------------------------------------------------------------------
def test_save_load_round_trip(exact_model, world, tmp_path):
    path = tmp_path / "arm.npz"
    exact_model.save(path)
    loaded = ProjectiveArmModel.load(path)
    for name in ("P1", "P2", "F"):
        np.testing.assert_array_equal(
            getattr(loaded.stereo, name), getattr(exact_model.stereo, name)
        )
    np.testing.assert_array_equal(loaded.H_hat, exact_model.H_hat)
    np.testing.assert_array_equal(loaded.kinematics.q_home, exact_model.kinematics.q_home)
    np.testing.assert_array_equal(loaded.M_home, exact_model.M_home)
    np.testing.assert_array_equal(loaded.trial_residuals_px, exact_model.trial_residuals_px)
    np.testing.assert_array_equal(loaded.upgrade, exact_model.upgrade)
    assert loaded.summary == exact_model.summary
    q = held_out(world, n=1)[0]
    np.testing.assert_array_equal(loaded.predict_pixels(q)[1], exact_model.predict_pixels(q)[1])


@pytest.mark.parametrize(
    "key, change, says",
    [
        ("P1", lambda a: np.zeros_like(a), "P1: not a camera matrix"),
        ("P2", lambda a: np.vstack([a[:2], a[1:2]]), "P2: not a camera matrix"),
        ("H_hat", lambda a: a * 1e300, "H_hat: entries up to"),
    ],
)
def test_a_degenerate_model_file_is_refused_when_loaded(exact_model, tmp_path, key, change, says):
    path = tmp_path / "arm.npz"
    exact_model.save(path)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[key] = change(arrays[key])
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match=says):
        ProjectiveArmModel.load(path)


# -- building blocks ---------------------------------------------------------------
def test_dlt_homography_4d_recovers_displacement(world):
    rng = np.random.default_rng(0)
    M = np.vstack([rng.normal(size=(3, 8)), np.ones((1, 8))])
    H = np.eye(4) + 0.3 * rng.normal(size=(4, 4))
    assert np.linalg.det(H) > 0  # the seeded draw is a proper homography
    H /= np.linalg.det(H) ** 0.25
    H = H if np.trace(H) > 0 else -H
    Mb = (H @ M) * rng.uniform(0.5, 2.0, size=8)  # arbitrary projective scales
    np.testing.assert_allclose(dlt_homography_4d(M, Mb), H, atol=1e-9)


def test_linear_upgrade_is_a_similarity_of_the_truth(world):
    """The closed-form upgrade from exact operators equals H_PE up to a similarity."""
    rng = np.random.default_rng(1)
    H_PE = np.eye(4) + 0.2 * rng.normal(size=(4, 4))
    H_PE[3, 3] = 1.0
    H_inv = np.linalg.inv(H_PE)
    ops = np.array([H_inv @ T @ H_PE for T in world.euclidean_operators_at(world.q_home)])
    G = upgrade_from_operators(ops)
    S = G @ H_inv  # maps the Euclidean frame to the G frame
    S /= S[3, 3]
    np.testing.assert_allclose(S[3, :3], 0.0, atol=1e-9)
    R = S[:3, :3] / np.cbrt(abs(np.linalg.det(S[:3, :3])))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-8)


# -- bad input ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean(world):
    return make_data(world, 0.2, 5, angles_deg=[(-20.0, 20.0)] * 6)


def _replace(ob, **kw):
    fields = {k: getattr(ob, k) for k in ("m1", "m2", "valid1", "valid2")}
    fields.update(kw)
    if isinstance(ob, TrialObservation):
        return TrialObservation(ob.joint, ob.angle, **fields)
    return HomeObservation(**fields)


def test_too_few_markers(world, clean):
    home, trials = clean
    valid = home.valid1.copy()
    valid[:3] = False
    with pytest.raises(ProjectiveError, match="too few markers"):
        identify_arm(home=_replace(home, valid1=valid), trials=trials, q_home=world.q_home)


def test_coplanar_markers(world, clean):
    home, trials = clean
    face = slice(0, 6)

    def cut(ob):
        return _replace(
            ob, m1=ob.m1[:, face], m2=ob.m2[:, face], valid1=ob.valid1[face], valid2=ob.valid2[face]
        )

    with pytest.raises(ProjectiveError, match="coplanar markers"):
        identify_arm(home=cut(home), trials=[cut(t) for t in trials], q_home=world.q_home)


def test_joint_that_does_not_move_the_tool(world, clean):
    home, trials = clean
    frozen = [_replace(t, m1=home.m1, m2=home.m2) if t.joint == 2 else t for t in trials]
    # trial joint 2 (0-based) is the arm's third joint
    with pytest.raises(ProjectiveError, match=r"joint\(s\) \[3\] \(1-based\) do not move the tool"):
        identify_arm(home=home, trials=frozen, q_home=world.q_home)


def test_degenerate_fundamental_matrix(world, clean):
    home, trials = clean
    # Camera 2 sees exactly a shifted copy of camera 1: a homography, no epipolar geometry.
    shift = np.array([[25.0], [-4.0]])
    views = [_replace(ob, m2=ob.m1 + shift, valid2=ob.valid1) for ob in [home, *trials]]
    with pytest.raises(ProjectiveError, match="degenerate fundamental matrix"):
        identify_arm(home=views[0], trials=views[1:], q_home=world.q_home)


def test_nan_pixels(world, clean):
    home, trials = clean
    m2 = trials[3].m2.copy()
    m2[0, 4] = np.nan
    bad = list(trials)
    bad[3] = _replace(trials[3], m2=m2)
    with pytest.raises(ProjectiveError, match="NaN.*camera 2"):
        identify_arm(home=home, trials=bad, q_home=world.q_home)


def test_missing_joint_and_bad_angle(world, clean):
    home, trials = clean
    with pytest.raises(ProjectiveError, match=r"no trial motion for joint\(s\) \[4\]"):
        identify_arm(home=home, trials=[t for t in trials if t.joint != 4], q_home=world.q_home)
    bad = list(trials)
    bad[0] = TrialObservation(
        0, 0.0, trials[0].m1, trials[0].m2, trials[0].valid1, trials[0].valid2
    )
    with pytest.raises(ProjectiveError, match="trial angle"):
        identify_arm(home=home, trials=bad, q_home=world.q_home)


def test_planarity_ratio_of_the_real_tool_is_far_from_the_threshold(clean, world):
    home, trials = clean
    model = identify_arm(home=home, trials=trials, q_home=world.q_home)
    assert model.summary["planarity_ratio"] > 5 * idf.PLANARITY_RATIO
