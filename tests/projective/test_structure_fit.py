"""The rigid structure fit against the synthetic world and an independent Euclidean fit.

The model here is exact: cameras ``P_k = P_k^E H_PE`` of a random projective frame, the markers
``M_home = H_PE^-1 X_home`` and the upgrade ``G = S H_PE`` (S a random similarity, the gauge the
identification leaves). The maximum-likelihood pose is then also the minimizer of the
reprojection error over Euclidean poses of the true tool seen by the true cameras, which
scipy's least_squares finds independently (rotation vector and translation in the world).
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from projservo_drake.projective.identification import identify_arm
from projservo_drake.projective.stereo import ProjectiveError, triangulate
from projservo_drake.projective.structure_fit import MarkerStructure, kabsch, se3_exp
from tests.projective.synthetic import (
    N_FACE_MARKERS,
    homogeneous,
    make_world,
    revolute_twist,
)
from tests.projective.test_identification import ANGLES_DEG, make_data


def random_frame(rng):
    """A well-conditioned random projective frame H_PE (X_E ~ H_PE M_P)."""
    H = np.eye(4) + 0.25 * rng.normal(size=(4, 4))
    return H / abs(np.linalg.det(H)) ** 0.25


def similarity(rng, scale=3.0):
    S = np.eye(4)
    S[:3, :3] = scale * Rotation.random(random_state=rng).as_matrix()
    S[:3, 3] = rng.normal(size=3)
    return S


def exact_model(world, rng, *, gauge=True):
    H_PE = random_frame(rng)
    P1, P2 = (cam.P @ H_PE for cam in world.cameras)
    M_home = np.linalg.solve(H_PE, homogeneous(world.marker_points(world.q_home)))
    G = similarity(rng) @ H_PE if gauge else H_PE
    return MarkerStructure(P1=P1, P2=P2, M_home=M_home, upgrade=G), H_PE


def to_world(H_PE, M):
    Y = H_PE @ M
    return Y[:3] / Y[3]


def euclidean_ml_fit(world, m1, m2, X_ref, sigma=(1.0, 1.0)):
    """Markers (3, N) of the pose minimizing the weighted reprojection error (scipy, world)."""
    c = X_ref.mean(axis=1, keepdims=True)

    def moved(p):
        return Rotation.from_rotvec(p[:3]).as_matrix() @ (X_ref - c) + c + p[3:, None]

    def residual(p):
        X = moved(p)
        return np.concatenate(
            [
                ((cam.project(X)[0] - m) / s).ravel()
                for cam, m, s in zip(world.cameras, (m1, m2), sigma)
            ]
        )

    sol = least_squares(residual, np.zeros(6), method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14)
    return moved(sol.x)


WORLDS = {"standard": dict(), "narrow": dict(distance=0.8, baseline=0.12)}


@pytest.fixture(scope="module", params=sorted(WORLDS))
def world(request):
    return make_world(**WORLDS[request.param])


def test_se3_exp_is_the_matrix_exponential():
    rng = np.random.default_rng(0)
    for scale in (1e-10, 1e-3, 0.5, 3.0):
        xi = scale * rng.normal(size=6)
        X = np.zeros((4, 4))
        X[:3, :3] = [[0, -xi[2], xi[1]], [xi[2], 0, -xi[0]], [-xi[1], xi[0], 0]]
        X[:3, 3] = xi[3:]
        np.testing.assert_allclose(se3_exp(xi), expm(X), atol=1e-12)


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(1)
    X0 = rng.normal(size=(3, 6))
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(size=3)
    T = kabsch(X0, R @ X0 + t[:, None])
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], t, atol=1e-12)


def test_noise_free_fit_recovers_the_displacement(world):
    rng = np.random.default_rng(2)
    S, H_PE = exact_model(world, rng)
    T_home = world.tool_pose(world.q_home)
    for _ in range(5):
        q = world.q_home + rng.uniform(-0.6, 0.6, size=6)
        m1, m2 = world.pixels(q)
        v = np.ones(8, bool)
        fit = S.fit(m1, m2, v, v)
        T_true = world.tool_pose(q) @ np.linalg.inv(T_home)
        H_true = np.linalg.solve(H_PE, T_true @ H_PE)
        H_true /= np.linalg.det(H_true) ** 0.25
        np.testing.assert_allclose(fit.H, H_true, atol=1e-8)
        np.testing.assert_allclose(np.linalg.det(fit.H), 1.0, atol=1e-10)
        np.testing.assert_allclose(to_world(H_PE, fit.points), world.marker_points(q), atol=1e-9)
        assert fit.rms_px < 1e-8 and fit.rejected == 0
        # oriented: first camera's depth scale > 0
        assert np.all(S.P1[2] @ fit.points > 0)


def test_noisy_fit_is_the_euclidean_maximum_likelihood_pose(world):
    rng = np.random.default_rng(3)
    S, H_PE = exact_model(world, rng)
    X_home = world.marker_points(world.q_home)
    for _ in range(4):
        q = world.q_home + rng.uniform(-0.4, 0.4, size=6)
        m1, m2 = world.pixels(q, 0.5, rng)
        v = np.ones(8, bool)
        fit = S.fit(m1, m2, v, v, sigma_px=0.5)
        X_ml = euclidean_ml_fit(world, m1, m2, X_home)
        np.testing.assert_allclose(to_world(H_PE, fit.points), X_ml, atol=1e-6)


def test_weights_follow_the_pixel_noise(world):
    rng = np.random.default_rng(4)
    S, H_PE = exact_model(world, rng)
    X_home = world.marker_points(world.q_home)
    q = world.q_home + rng.uniform(-0.4, 0.4, size=6)
    X = world.marker_points(q)
    m1 = world.cameras[0].project(X)[0] + rng.normal(scale=0.2, size=(2, 8))
    m2 = world.cameras[1].project(X)[0] + rng.normal(scale=2.0, size=(2, 8))
    v = np.ones(8, bool)
    sigma = np.vstack([np.full(8, 0.2), np.full(8, 2.0)])
    fit = S.fit(m1, m2, v, v, sigma_px=sigma, outlier_px=np.inf)
    X_ml = euclidean_ml_fit(world, m1, m2, X_home, sigma=(0.2, 2.0))
    np.testing.assert_allclose(to_world(H_PE, fit.points), X_ml, atol=1e-6)
    unweighted = S.fit(m1, m2, v, v, outlier_px=np.inf)
    assert np.abs(to_world(H_PE, unweighted.points) - X_ml).max() > 1e-5


def test_the_gauge_of_the_upgrade_does_not_matter(world):
    rng = np.random.default_rng(5)
    S, H_PE = exact_model(world, rng, gauge=False)
    other = MarkerStructure(P1=S.P1, P2=S.P2, M_home=S.M_home, upgrade=similarity(rng) @ S.G)
    q = world.q_home + rng.uniform(-0.4, 0.4, size=6)
    m1, m2 = world.pixels(q, 0.5, rng)
    v = np.ones(8, bool)
    np.testing.assert_allclose(S.fit(m1, m2, v, v).H, other.fit(m1, m2, v, v).H, atol=1e-6)


def test_covariance_matches_the_spread_of_the_estimates():
    world = make_world(distance=0.8, baseline=0.12)
    rng = np.random.default_rng(6)
    S, _ = exact_model(world, rng)
    q = world.q_home + np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.4])
    X = world.marker_points(q)
    v = np.ones(8, bool)
    T_true = S.fit(*world.pixels(q), v, v).T
    xs, covs = [], []
    for _ in range(300):
        m1, m2 = world.pixels_of(X, 0.5, rng)
        fit = S.fit(m1, m2, v, v, sigma_px=0.5, outlier_px=np.inf)
        D = fit.T @ np.linalg.inv(T_true)  # the left perturbation exp(δ^) T = T_fit
        xs.append(np.r_[Rotation.from_matrix(D[:3, :3]).as_rotvec(), D[:3, 3]])
        covs.append(fit.covariance)
    xs = np.array(xs)
    emp = np.cov(xs.T)
    pred = np.mean(covs, axis=0)
    # Whitened by the prediction, the empirical covariance is the identity within sampling error.
    L = np.linalg.cholesky(np.linalg.inv(pred))
    W = L.T @ emp @ L
    assert np.all(np.abs(np.linalg.eigvalsh(W) - 1.0) < 0.3)


def face_tilt_deg(X, X_true):
    def normal(Y):
        F = Y[:, :N_FACE_MARKERS]
        return np.linalg.svd(F - F.mean(axis=1, keepdims=True))[0][:, 2]

    return np.degrees(np.arccos(min(1.0, abs(normal(X) @ normal(X_true)))))


def test_the_fit_tilts_the_face_less_than_triangulation_on_a_narrow_rig():
    """The issue's point: per-marker depth noise turns into a face tilt; the rigid fit
    spreads it over the whole structure and both images."""
    world = make_world(distance=0.8, baseline=0.12)
    rng = np.random.default_rng(7)
    S, H_PE = exact_model(world, rng)
    q = world.q_home + np.array([0.1, 0.1, -0.1, 0.3, 0.2, 0.5])
    X = world.marker_points(q)
    v = np.ones(8, bool)
    tilt_tri, tilt_fit = [], []
    for _ in range(100):
        m1, m2 = world.pixels_of(X, 0.5, rng)
        tilt_tri.append(face_tilt_deg(to_world(H_PE, triangulate(S.P1, S.P2, m1, m2)), X))
        fit = S.fit(m1, m2, v, v, sigma_px=0.5)
        tilt_fit.append(face_tilt_deg(to_world(H_PE, fit.points), X))
    assert np.mean(tilt_fit) < 0.5 * np.mean(tilt_tri)


def test_an_outlier_is_rejected(world):
    rng = np.random.default_rng(8)
    S, _ = exact_model(world, rng)
    q = world.q_home + rng.uniform(-0.3, 0.3, size=6)
    m1, m2 = world.pixels(q, 0.3, rng)
    v = np.ones(8, bool)
    bad = m2.copy()
    bad[:, 3] += [25.0, -12.0]
    fit = S.fit(m1, bad, v, v, sigma_px=0.3)
    assert fit.rejected == 1 and not fit.used2[3] and fit.used1.all()
    v2 = v.copy()
    v2[3] = False
    np.testing.assert_allclose(fit.H, S.fit(m1, m2, v, v2, sigma_px=0.3).H, atol=1e-6)
    assert fit.residual_px[1, 3] > 20.0


def test_missing_markers_and_a_given_start(world):
    rng = np.random.default_rng(9)
    S, H_PE = exact_model(world, rng)
    q = world.q_home + rng.uniform(-0.3, 0.3, size=6)
    m1, m2 = world.pixels(q)
    v1 = np.ones(8, bool)
    v2 = v1.copy()
    v1[[1, 6]] = False
    v2[[2]] = False
    m1[:, ~v1] = np.nan
    fit = S.fit(m1, m2, v1, v2)
    np.testing.assert_allclose(to_world(H_PE, fit.points), world.marker_points(q), atol=1e-9)
    assert np.isnan(fit.residual_px[0, 1]) and np.isfinite(fit.residual_px[1, 1])
    # From a start 10 degrees and a few cm off, the same optimum.
    H0 = S.displacement(se3_exp(np.r_[0.1, -0.1, 0.1, 0.05, 0.0, -0.05]) @ fit.T)
    np.testing.assert_allclose(S.fit(m1, m2, v1, v2, H0=H0).H, fit.H, atol=1e-6)


def test_bad_input_is_refused(world):
    rng = np.random.default_rng(10)
    S, _ = exact_model(world, rng)
    m1, m2 = world.pixels(world.q_home)
    v = np.ones(8, bool)
    nan = m1.copy()
    nan[0, 2] = np.nan
    with pytest.raises(ProjectiveError, match="NaN"):
        S.fit(nan, m2, v, v)
    few = np.zeros(8, bool)
    few[:2] = True
    with pytest.raises(ProjectiveError, match="start needs"):
        S.fit(m1, m2, few, few)
    with pytest.raises(ProjectiveError, match="sigma_px"):
        S.fit(m1, m2, v, v, sigma_px=0.0)
    with pytest.raises(ProjectiveError, match="pixels must be"):
        S.fit(m1[:, :5], m2, v, v)


def test_unmodelled_markers_are_left_out(world):
    rng = np.random.default_rng(11)
    _, H_PE = exact_model(world, rng)
    P1, P2 = (cam.P @ H_PE for cam in world.cameras)
    M_home = np.linalg.solve(H_PE, homogeneous(world.marker_points(world.q_home)))
    M_home[:, 4] = np.nan
    S = MarkerStructure(P1=P1, P2=P2, M_home=M_home, upgrade=H_PE)
    q = world.q_home + rng.uniform(-0.3, 0.3, size=6)
    m1, m2 = world.pixels(q)
    m1[:, 4] += 50.0  # would be an outlier if it were used
    v = np.ones(8, bool)
    fit = S.fit(m1, m2, v, v)
    assert fit.rejected == 0 and not fit.used1[4] and np.isnan(fit.points[:, 4]).all()
    keep = np.arange(8) != 4
    np.testing.assert_allclose(
        to_world(H_PE, fit.points[:, keep]), world.marker_points(q)[:, keep], atol=1e-9
    )


def test_with_an_identified_model_the_fit_agrees_with_its_kinematics():
    """Identified at 0.3 px: the fit of exact images at q and the model's own prediction
    H̄(q) M_home (two independent routes from the same model) project within half a pixel."""
    world = make_world()
    home, trials = make_data(world, 0.3, seed=12, angles_deg=ANGLES_DEG)
    model = identify_arm(home=home, trials=trials, q_home=world.q_home)
    S = MarkerStructure.from_model(model)
    rng = np.random.default_rng(12)
    v = np.ones(8, bool)
    for _ in range(3):
        q = world.q_home + rng.uniform(-0.3, 0.3, size=6)
        fit = S.fit(*world.pixels(q), v, v)
        p_fit = model.stereo.project(fit.points)
        p_kin = model.predict_pixels(q)
        for a, b in zip(p_fit, p_kin):
            assert np.abs(a - b).max() < 0.5
        assert fit.rms_px < 0.5


def test_joint_twists_generate_the_fitted_group():
    """A displacement by one joint is in the group the fit searches: its exact images are fitted
    with zero residual (the operators are twists in the G frame)."""
    world = make_world()
    rng = np.random.default_rng(13)
    S, H_PE = exact_model(world, rng)
    T = expm(0.7 * revolute_twist((0, 1, 0), (0.1, 0.2, 0.9)))
    X = (T @ homogeneous(world.marker_points(world.q_home)))[:3]
    m1, m2 = world.pixels_of(X)
    v = np.ones(8, bool)
    fit = S.fit(m1, m2, v, v)
    assert fit.rms_px < 1e-8
    T_G = S.G @ np.linalg.solve(H_PE, T @ H_PE) @ np.linalg.inv(S.G)
    np.testing.assert_allclose(S.rigid_motion(fit.H), T_G / T_G[3, 3], atol=1e-8)


def test_the_bound_reconstructor_is_reconstruct_points(world):
    # points_reconstructor (the reconstruction block's call) gives reconstruct_points' vector
    # and its reference's: an outlier, a missing marker, read-only and strided pixels, and too
    # few markers for a fit (every marker triangulated alone instead).
    rng = np.random.default_rng(12)
    S, H_PE = exact_model(world, rng)
    q = world.q_home + rng.uniform(-0.3, 0.3, size=6)
    m1, m2 = world.pixels(q, 0.3, rng)
    m2[:, 3] += [25.0, -12.0]
    v1, v2 = np.ones(8, bool), np.ones(8, bool)
    v1[5] = False
    m1[:, 5] = np.nan
    f = S.points_reconstructor(sigma_px=0.3, max_reprojection_px=3.0)
    ro = m2.copy()
    ro.flags.writeable = False
    strided = np.repeat(m1, 2, axis=1)[:, ::2]
    few = v2.copy()
    few[2:] = False
    for a, b, va, vb in ((m1, m2, v1, v2), (strided, ro, v1, v2), (m1, m2, v1, few)):
        out = f(a, b, va, vb, 0.25)
        kw = dict(sigma_px=0.3, max_reprojection_px=3.0)
        np.testing.assert_array_equal(out, S.reconstruct_points(a, b, va, vb, 0.25, **kw))
        ref = S.reconstruct_points_reference(a, b, va, vb, 0.25, **kw)
        np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
        np.testing.assert_allclose(out, ref, rtol=1e-9, atol=1e-12)
        assert out[-1] == 0.25
    valid = out[4 * 8 : 5 * 8] > 0.5
    assert valid.sum() == 2 and not valid[2:].any()  # the few: triangulated, the rest invalid
    assert not (f(m1, m2, v1, v2, 0.0)[4 * 8 : 5 * 8] > 0.5)[[3, 5]].any()  # outlier, missing
