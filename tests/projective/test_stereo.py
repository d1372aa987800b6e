"""Uncalibrated stereo against the true cameras of the synthetic world."""

import re

import cv2
import numpy as np
import pytest

from projservo_drake.projective.stereo import (
    ProjectiveError,
    ProjectiveStereo,
    build_stereo,
    canonical_cameras,
    estimate_fundamental,
    optical_centre,
    project,
    triangulate,
)
from tests.projective.synthetic import (
    configurations_around_home,
    h_pe_from_cameras,
    h_pe_from_points,
    homogeneous,
    identification_pixels,
    make_world,
    skew,
)

NOISE_PX = 0.3


@pytest.fixture(scope="module")
def data():
    """World, identification configurations, exact and noisy pixels (2, 240)."""
    world = make_world()
    rng = np.random.default_rng(42)
    qs = configurations_around_home(world, 30, 0.25, rng)
    exact = identification_pixels(world, qs)
    noisy = identification_pixels(world, qs, NOISE_PX, rng)
    X = np.hstack([world.marker_points(q) for q in qs])
    return world, qs, exact, noisy, X


@pytest.fixture(scope="module")
def exact_stereo(data):
    return build_stereo(*data[2])


def true_fundamental(world) -> np.ndarray:
    """F = [e2]_x P2 P1^+ of the true cameras, unit norm."""
    P1, P2 = world.cameras[0].P, world.cameras[1].P
    C1 = homogeneous(world.cameras[0].centre[:, None])[:, 0]
    F = skew(P2 @ C1) @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def sampson(F, m1, m2) -> np.ndarray:
    x1, x2 = homogeneous(m1), homogeneous(m2)
    l2, l1 = F @ x1, F.T @ x2
    return (x2 * l2).sum(0) / np.sqrt(l2[0] ** 2 + l2[1] ** 2 + l1[0] ** 2 + l1[1] ** 2)


def same_up_to_sign(A, B, atol):
    A = A / np.linalg.norm(A)
    B = B / np.linalg.norm(B)
    np.testing.assert_allclose(A * np.sign(np.vdot(A, B)), B, atol=atol)


def test_fundamental_exact_data_is_the_true_one(data):
    world, _, (m1, m2), _, _ = data
    F = estimate_fundamental(m1, m2)
    assert np.linalg.norm(F) == pytest.approx(1.0)
    assert np.linalg.svd(F, compute_uv=False)[2] < 1e-12  # rank 2
    assert np.abs(sampson(F, m1, m2)).max() < 1e-6
    same_up_to_sign(F, true_fundamental(world), atol=1e-6)


def test_fundamental_noisy_data_is_refined(data):
    world, _, exact, (n1, n2), _ = data
    F = estimate_fundamental(n1, n2)
    rms = lambda F, a, b: np.sqrt(np.mean(sampson(F, a, b) ** 2))  # noqa: E731
    # Close to the truth on the noise-free pixels.
    assert rms(F, *exact) < 0.1
    # The refinement beats OpenCV's linear 8-point estimate on the data it fits,
    # and fits them as well as the true F does (it minimizes that error).
    F8, _ = cv2.findFundamentalMat(n1.T, n2.T, cv2.FM_8POINT)
    assert rms(F, n1, n2) <= rms(F8, n1, n2)
    assert rms(F, n1, n2) <= rms(true_fundamental(world), n1, n2)


def test_canonical_cameras_reproduce_f():
    rng = np.random.default_rng(0)
    F = rng.normal(size=(3, 3))
    U, S, Vt = np.linalg.svd(F)
    F = U @ np.diag([S[0], S[1], 0.0]) @ Vt
    P1, P2 = canonical_cameras(F)
    np.testing.assert_array_equal(P1, np.hstack([np.eye(3), np.zeros((3, 1))]))
    # F of a camera pair, computed independently: [e2]_x P2 P1^+ with e2 = P2 C1.
    C1 = np.array([0.0, 0.0, 0.0, 1.0])
    same_up_to_sign(skew(P2 @ C1) @ P2 @ np.linalg.pinv(P1), F, atol=1e-10)


@pytest.mark.parametrize("seed", range(3))
def test_reconstruction_is_true_points_in_frame_with_positive_scale(data, exact_stereo, seed):
    world = data[0]
    H_PE = h_pe_from_cameras(exact_stereo, world)
    q = configurations_around_home(world, 1, 0.4, np.random.default_rng(seed))[0]
    M = exact_stereo.triangulate(*world.pixels(q))
    np.testing.assert_allclose(np.linalg.norm(M, axis=0), 1.0)
    assert (exact_stereo.P1[2] @ M > 0).all() and (exact_stereo.P2[2] @ M > 0).all()
    Y = H_PE @ M
    assert (Y[3] > 0).all()  # positive scale: orientation survives
    np.testing.assert_allclose(Y[:3] / Y[3], world.marker_points(q), atol=1e-9)
    # Reprojection reproduces the input pixels.
    for est, true in zip(exact_stereo.project(M), world.pixels(q)):
        np.testing.assert_allclose(est, true, atol=1e-7)


def test_h_pe_from_points_agrees_with_cameras(data, exact_stereo):
    world, _, exact, _, X = data
    H_cam = h_pe_from_cameras(exact_stereo, world)
    H_pts = h_pe_from_points(exact_stereo.triangulate(*exact), X)
    np.testing.assert_allclose(H_pts, H_cam, atol=1e-8)


def test_noisy_reconstruction_is_metric_within_millimetres(data):
    world, _, _, noisy, X = data
    stereo = build_stereo(*noisy)
    M = stereo.triangulate(*noisy)
    assert (stereo.P1[2] @ M > 0).all()
    assert np.mean(stereo.P2[2] @ M > 0) > 0.99
    H_PE = h_pe_from_points(M, X)
    Y = H_PE @ M
    assert (Y[3] > 0).all()
    err = np.linalg.norm(Y[:3] / Y[3] - X, axis=0)
    assert np.sqrt(np.mean(err**2)) < 0.01  # metres; depth noise ~ Z² σ / (f b) ≈ 4 mm


def test_conditioned_frame_is_normalized(data, exact_stereo):
    M = exact_stereo.triangulate(*data[2])
    assert (M[3] > 0).all()
    X = M[:3] / M[3]
    np.testing.assert_allclose(X.mean(axis=1), 0.0, atol=1e-8)
    np.testing.assert_allclose(np.cov(X), np.eye(3), atol=1e-8)


def test_project_matches_cv2_for_a_calibrated_camera():
    rng = np.random.default_rng(5)
    K = np.array([[800.0, 0.0, 320.0], [0.0, 790.0, 240.0], [0.0, 0.0, 1.0]])
    rvec = rng.normal(scale=0.3, size=3)
    tvec = np.array([0.1, -0.05, 1.5])
    R = cv2.Rodrigues(rvec)[0]
    X = rng.uniform(-0.3, 0.3, size=(3, 20))
    ref = cv2.projectPoints(X.T, rvec, tvec, K, None)[0][:, 0, :].T
    P = K @ np.hstack([R, tvec[:, None]])
    np.testing.assert_allclose(project(P, homogeneous(X)), ref, atol=1e-9)
    # Scaling a point (even negatively) does not move its image.
    np.testing.assert_allclose(project(P, -3.0 * homogeneous(X)), ref, atol=1e-9)


def test_optical_centres_map_to_true_camera_centres(data, exact_stereo):
    world = data[0]
    H_PE = h_pe_from_cameras(exact_stereo, world)
    for P, O, cam in zip(
        (exact_stereo.P1, exact_stereo.P2), exact_stereo.optical_centres(), world.cameras
    ):
        np.testing.assert_allclose(P @ O, 0.0, atol=1e-12)
        assert O[3] >= 0 and np.linalg.norm(O) == pytest.approx(1.0)
        Y = H_PE @ O
        np.testing.assert_allclose(Y[:3] / Y[3], cam.centre, atol=1e-7)
    np.testing.assert_allclose(
        optical_centre(-3.0 * exact_stereo.P2), exact_stereo.optical_centres()[1]
    )


def test_triangulation_is_independent_of_batching_and_skips_nan(data):
    _, _, _, noisy, _ = data
    stereo = build_stereo(*noisy)
    m1, m2 = noisy[0][:, :16].copy(), noisy[1][:, :16].copy()
    full = stereo.triangulate(m1, m2)
    np.testing.assert_allclose(stereo.triangulate(m1[:, 3:5], m2[:, 3:5]), full[:, 3:5], atol=1e-12)
    m1[0, 7] = np.nan
    part = stereo.triangulate(m1, m2)
    assert np.isnan(part[:, 7]).all()
    np.testing.assert_allclose(np.delete(part, 7, axis=1), np.delete(full, 7, axis=1), atol=1e-12)


def test_serialization_round_trip(exact_stereo):
    back = ProjectiveStereo.from_dict(exact_stereo.to_dict())
    for name in ("P1", "P2", "F"):
        np.testing.assert_array_equal(getattr(back, name), getattr(exact_stereo, name))


def test_bad_input_raises_projective_error(data):
    world, _, (m1, m2), _, _ = data
    assert issubclass(ProjectiveError, ValueError)
    with pytest.raises(ProjectiveError, match="at least 8"):
        estimate_fundamental(m1[:, :7], m2[:, :7])
    bad = m1.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ProjectiveError, match="NaN"):
        build_stereo(bad, m2)
    bad[1, 3] = np.inf
    with pytest.raises(ProjectiveError, match="NaN or inf"):
        estimate_fundamental(bad, m2)
    with pytest.raises(ProjectiveError, match=r"\(2, N\)"):
        estimate_fundamental(m1, m2[:, :-1])
    with pytest.raises(ProjectiveError, match=r"\(2, N\)"):
        triangulate(np.eye(3, 4), np.eye(3, 4), m1.T, m2.T)
    with pytest.raises(ProjectiveError, match="degenerate"):  # one point seen 20 times
        estimate_fundamental(np.repeat(m1[:, :1], 20, 1), np.repeat(m2[:, :1], 20, 1))


@pytest.mark.parametrize("noise_px", [0.0, NOISE_PX, 1.0])
def test_coplanar_points_are_degenerate(data, noise_px):
    world = data[0]
    rng = np.random.default_rng(8)
    centre = world.marker_points(world.q_home).mean(axis=1)
    # 60 points on a plane through the tool, inside the images.
    u, v = rng.uniform(-0.25, 0.25, size=(2, 60))
    X = centre[:, None] + np.outer([0.3, -0.9, 0.3], u) + np.outer([0.2, 0.1, 0.95], v)
    m1, m2 = world.pixels_of(X, noise_px, rng)
    with pytest.raises(ProjectiveError, match="degenerate"):
        build_stereo(m1, m2)


def test_fundamental_is_robust_to_mismatches(data):
    world, _, exact, (n1, n2), _ = data
    rng = np.random.default_rng(3)
    bad = rng.choice(n1.shape[1], size=20, replace=False)
    o2 = n2.copy()
    o2[:, bad] += rng.uniform(15, 40, size=(2, 20)) * rng.choice([-1, 1], size=(2, 20))
    F = estimate_fundamental(n1, o2)
    assert np.sqrt(np.mean(sampson(F, *exact) ** 2)) < 0.15


def _two_views(N=8):
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([np.eye(3), [[-0.1], [0.0], [0.0]]])
    rng = np.random.default_rng(3)
    M = np.vstack([rng.uniform(-0.2, 0.2, (2, N)), np.full((1, N), 3.0), np.ones((1, N))])
    x1, x2 = P1 @ M, P2 @ M
    return P1, P2, x1[:2] / x1[2], x2[:2] / x2[2]


@pytest.mark.parametrize(
    "change, names",
    [
        (lambda P1, P2, m1, m2: (P1, P2, np.vstack([m1, m1[:1]]), m2), "m1: pixels must be (2, N)"),
        (lambda P1, P2, m1, m2: (P1, P2, m1, m2[:, :5]), "m1, m2: the same N markers"),
        (lambda P1, P2, m1, m2: (P1[:, :3], P2, m1, m2), "P1: a camera must be (3, 4)"),
        (lambda P1, P2, m1, m2: (P1, P2, m1[:, 0], m2[:, 0]), "m1: pixels must be (2, N)"),
    ],
)
def test_a_wrong_shape_names_the_argument_on_both_paths(change, names):
    # (a probe found broadcast errors, OpenCV assertions, and 1-D pixels read as 2 points)
    from projservo_drake.projective.stereo import (
        reconstruct_points,
        reconstruct_points_reference,
        triangulate_linear,
        triangulate_linear_reference,
    )

    args = change(*_two_views())
    for f in (triangulate_linear, triangulate_linear_reference):
        with pytest.raises(ProjectiveError, match=re.escape(names)):
            f(*args)
    for f in (reconstruct_points, reconstruct_points_reference):
        with pytest.raises(ProjectiveError, match=re.escape(names)):
            f(*args, np.ones(np.shape(args[2])[-1], bool), 0.0, 3.0)


def test_a_valid_mask_of_another_length_and_lists_on_both_paths():
    from projservo_drake.projective.stereo import (
        reconstruct_points,
        reconstruct_points_reference,
        triangulate_linear,
        triangulate_linear_reference,
    )

    P1, P2, m1, m2 = _two_views()
    for f in (reconstruct_points, reconstruct_points_reference):
        with pytest.raises(ProjectiveError, match=re.escape("valid: (8,) expected")):
            f(P1, P2, m1, m2, np.ones(5, bool), 0.0, 3.0)
    lists = [x.tolist() for x in (P1, P2, m1, m2)]
    (Mk, rk), (Mr, rr) = triangulate_linear(*lists), triangulate_linear_reference(*lists)
    np.testing.assert_allclose(Mk, Mr, rtol=1e-9, atol=1e-12)
    assert rk.max() < 1e-9 and rr.max() < 1e-9
