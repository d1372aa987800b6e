"""Fast paths of the control loop against slow reference computations of the same quantities.

Triangulation (batched inverse iteration vs the batched SVD of the DLT systems), the operators at
Q (one pass over both chains vs explicit products and inverses), the fused rotation's joint
coordinates (QR vs lstsq) and the visibility thresholds (Python floats vs numpy).
"""

import numpy as np
import pytest
from scipy.linalg import expm

from projservo_drake.control.direct import fused_rotation
from projservo_drake.projective import stereo
from projservo_drake.projective.kinematics import ProjectiveKinematics
from projservo_drake.projective.partition import partition, plane_at_infinity
from projservo_drake.projective.visibility import (
    hinge_thresholds,
    translation_threshold,
    visibility_thresholds,
)
from tests.projective.synthetic import configurations_around_home, identification_pixels, make_world
from tests.projective.test_partition import FACE, make_scene


def reference_triangulate(P1, P2, m1, m2, iterations=2):
    """The iterative linear triangulation, literally: an SVD of each (4, 4) system per pass."""
    M = np.full((4, m1.shape[1]), np.nan)
    for k in range(m1.shape[1]):
        if not (np.isfinite(m1[:, k]).all() and np.isfinite(m2[:, k]).all()):
            continue
        rows = [m[0] * P[2] - P[0] for P, m in ((P1, m1[:, k]), (P2, m2[:, k]))]
        rows2 = [m[1] * P[2] - P[1] for P, m in ((P1, m1[:, k]), (P2, m2[:, k]))]
        R = [np.array([rows[c], rows2[c]]) for c in range(2)]
        w = [1.0 / np.linalg.norm(Rc) for Rc in R]
        for it in range(iterations + 1):
            X = np.linalg.svd(np.vstack([w[0] * R[0], w[1] * R[1]]))[2][3]
            if it < iterations:
                w = [1.0 / max(abs(X @ P[2]), 1e-12) for P in (P1, P2)]
        M[:, k] = X if X @ P1[2] >= 0 else -X
    return M


@pytest.fixture(scope="module")
def rig():
    world = make_world()
    rng = np.random.default_rng(3)
    qs = configurations_around_home(world, 30, 0.25, rng)
    return world, stereo.build_stereo(*identification_pixels(world, qs, 0.5, rng))


@pytest.mark.parametrize("noise_px", [0.0, 0.02, 0.5, 2.0, 20.0])
def test_triangulation_equals_the_svd_reference(rig, noise_px):
    world, st = rig
    rng = np.random.default_rng(int(noise_px * 100) + 1)
    for q in configurations_around_home(world, 10, 0.4, rng):
        X = world.marker_points(q)
        m1, m2 = world.pixels_of(X, noise_px, rng) if noise_px else world.pixels(q)
        ref = reference_triangulate(st.P1, st.P2, m1, m2)
        np.testing.assert_allclose(st.triangulate(m1, m2), ref, atol=1e-10)
        np.testing.assert_allclose(stereo.triangulate(st.P1, st.P2, m1, m2), ref, atol=1e-10)


def test_triangulation_fast_path_declines_what_it_cannot_solve(rig, monkeypatch):
    """Systems it cannot certify (here: any, by a zero bound) and exactly singular ones go to
    the SVD, with the same result."""
    world, st = rig
    rng = np.random.default_rng(5)
    c = stereo._DLTConstants(st.P1, st.P2)
    m1, m2 = world.pixels_of(world.marker_points(world.q_home), 0.5, rng)
    x = np.concatenate((m1, m2))
    assert stereo._triangulate_inverse(c, x, 2) is not None
    monkeypatch.setattr(stereo, "_MAX_EIGEN_RATIO", 0.0)
    assert stereo._triangulate_inverse(c, x, 2) is None
    np.testing.assert_allclose(
        st.triangulate(m1, m2), reference_triangulate(st.P1, st.P2, m1, m2), atol=1e-10
    )
    monkeypatch.undo()
    # Exact small-integer data: the 4 x 4 systems are exactly singular (no LU).
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([np.eye(3), [[1.0], [0.0], [0.0]]])
    X = np.array([[0.0, 1.0], [0.0, 0.0], [1.0, 2.0], [1.0, 1.0]])
    m1, m2 = stereo.project(P1, X), stereo.project(P2, X)
    M = stereo.triangulate(P1, P2, m1, m2)
    np.testing.assert_allclose(M, reference_triangulate(P1, P2, m1, m2), atol=1e-12)
    np.testing.assert_allclose(M, X / np.linalg.norm(X, axis=0), atol=1e-12)


def test_linear_triangulation_is_as_accurate_as_the_reweighted_one(rig):
    """The control loop's one-pass DLT (OpenCV) against the iterative linear triangulation:
    the same oriented points to within the noise's own scale, the same accuracy against the
    noise-free pixels, and a residual equal to the reprojection miss computed from scratch."""
    world, st = rig
    rng = np.random.default_rng(11)
    err_lin, err_it = [], []
    for q in configurations_around_home(world, 40, 0.4, rng):
        t1, t2 = world.pixels(q)
        m1, m2 = world.pixels_of(world.marker_points(q), 0.5, rng)
        M, residual = st.triangulate_linear(m1, m2)
        ref = st.triangulate(m1, m2)
        assert np.all((st.P1[2] @ M) > 0)
        np.testing.assert_allclose(np.linalg.norm(M, axis=0), 1.0, atol=1e-12)
        r1, r2 = st.project(M)
        miss = np.maximum(np.linalg.norm(r1 - m1, axis=0), np.linalg.norm(r2 - m2, axis=0))
        np.testing.assert_allclose(residual, miss, rtol=1e-9, atol=1e-12)
        for out, X in ((err_lin, M), (err_it, ref)):
            x1, x2 = st.project(X)
            out.append(np.r_[np.linalg.norm(x1 - t1, axis=0), np.linalg.norm(x2 - t2, axis=0)])
        # Same points: their pixels differ by far less than the noise.
        x1, x2 = st.project(M)
        y1, y2 = st.project(ref)
        assert np.abs(np.r_[x1 - y1, x2 - y2]).max() < 0.05
    rms_lin, rms_it = (np.sqrt(np.mean(np.square(e))) for e in (err_lin, err_it))
    assert rms_lin <= 1.02 * rms_it, (rms_lin, rms_it)
    # Exact cameras and noise-free pixels: the exact points, zero residual.
    sc = make_scene()
    X = sc.points(world.q_home)
    M, residual = stereo.triangulate_linear(sc.P1, sc.P2, *world.pixels(world.q_home))
    np.testing.assert_allclose(M, X / np.linalg.norm(X, axis=0) * np.sign(sc.P1[2] @ X), atol=1e-9)
    assert residual.max() < 1e-8


def test_triangulation_cache_follows_new_cameras(rig):
    world, st = rig
    m1, m2 = world.pixels(world.q_home)
    s2 = stereo.ProjectiveStereo(P1=st.P1, P2=st.P2, F=st.F)
    s2.triangulate(m1, m2)
    s2.P2 = -s2.P2  # the DLT is sign-blind; a changed camera must not reuse stale rows
    s2.P1 = 2.0 * s2.P1
    np.testing.assert_allclose(
        s2.triangulate(m1, m2), reference_triangulate(s2.P1, s2.P2, m1, m2), atol=1e-10
    )


def _unit_operators(rng, prismatic):
    """Joint operators of one projective frame: T^-1 (Euclidean twist) T, unit revolute axes."""
    T = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    H = []
    for p in prismatic:
        w = rng.standard_normal(3)
        w /= np.linalg.norm(w)
        X = np.zeros((4, 4))
        if p:
            X[:3, 3] = w
        else:
            X[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
            X[:3, 3] = -X[:3, :3] @ rng.standard_normal(3)
        H.append(np.linalg.solve(T, X @ T))
    return np.array(H)


def test_operators_at_q_equal_explicit_products_and_inverses():
    rng = np.random.default_rng(0)
    for prismatic in (np.zeros(6, bool), np.array([0, 0, 1, 0, 0, 0], bool)):
        kin = ProjectiveKinematics(
            _unit_operators(rng, prismatic), rng.standard_normal(6), prismatic
        )
        for _ in range(5):
            q = rng.standard_normal(6)
            E = [expm(x * H) for x, H in zip(q - kin.q_home, kin.H_hat)]
            G, ops = np.eye(4), []
            for j in range(6):
                ops.append(G @ kin.H_hat[j] @ np.linalg.inv(G))
                G = G @ E[j]
            fwd, ops_q = kin.forward_and_operators(q)
            np.testing.assert_allclose(fwd, G, atol=1e-10)
            np.testing.assert_allclose(ops_q, np.array(ops), atol=1e-10)
            np.testing.assert_allclose(kin.forward(q), G, atol=1e-10)
            np.testing.assert_allclose(kin.operators_at(q), np.array(ops), atol=1e-10)


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def _partitions(scene, k=8):
    rng = np.random.default_rng(2)
    q0 = scene.world.q_home
    for _ in range(k):
        q = q0 + rng.normal(scale=0.3, size=6)
        qs = q0 + rng.normal(scale=0.6, size=6)
        ops = scene.ops(q)
        p = partition(
            scene.points(q),
            scene.points(qs),
            face=FACE,
            ops_q=ops,
            P1=scene.P1,
            P2=scene.P2,
            a_inf=plane_at_infinity(ops),
        )
        yield p, ops


def test_fused_rotation_coordinates_equal_lstsq(scene):
    for p, ops in _partitions(scene):
        assert p.ok
        q_s, Hs, _ = fused_rotation(p, ops)
        ref = np.linalg.lstsq(ops.reshape(6, 16).T, Hs.ravel(), rcond=None)[0]
        np.testing.assert_allclose(q_s, ref, atol=1e-10)
    # Rank-deficient operators (two joints alike): the minimum-norm solution, as lstsq.
    ops = ops.copy()
    ops[5] = ops[3]
    q_s, Hs, _ = fused_rotation(p, ops)
    ref = np.linalg.lstsq(ops.reshape(6, 16).T, Hs.ravel(), rcond=None)[0]
    np.testing.assert_allclose(q_s, ref, atol=1e-10)


def test_visibility_thresholds_equal_the_numpy_formulas(scene):
    for p, _ in _partitions(scene):
        th = visibility_thresholds(p, (scene.O1, scene.O2))
        a, Ht, Hr = p.face_plane, p.translation.H_hat, p.hinge.H_hat
        t0, t0h, hm, hp, hmt, hpt = [], [], [], [], [], []
        Rm = np.eye(4) - np.sin(p.theta_r) * Hr + (1 - np.cos(p.theta_r)) * Hr @ Hr
        for O in (scene.O1, scene.O2):
            t0.append((a @ O) / (a @ Ht @ O))
            t0h.append(((a @ Rm) @ O) / ((a @ Rm) @ Ht @ O))
            for out_m, out_p, X in ((hm, hp, O), (hmt, hpt, O - p.tau * Ht @ O)):
                p0, ps, pc = a @ (X + Hr @ Hr @ X), -(a @ Hr @ X), -(a @ Hr @ Hr @ X)
                R = np.hypot(ps, pc)
                if abs(p0) >= R:
                    out_m.append(-np.inf)
                    out_p.append(np.inf)
                    continue
                r = np.mod(np.arctan2(ps, pc) + np.array([1, -1]) * np.arccos(-p0 / R), 2 * np.pi)
                out_m.append(r.max() - 2 * np.pi)
                out_p.append(r.min())
        pos = lambda v: min([x for x in v if x > 0], default=np.inf)  # noqa: E731
        np.testing.assert_allclose(
            [th.tau0, th.tau0_hinged, th.theta0_minus, th.theta0_plus],
            [pos(t0), pos(t0h), max(hm), min(hp)],
            rtol=1e-10,
        )
        np.testing.assert_allclose(
            [th.theta0_minus_translated, th.theta0_plus_translated],
            [max(hmt), min(hpt)],
            rtol=1e-10,
        )
        O = scene.O1
        assert translation_threshold(a, Ht, O) == pytest.approx(t0[0], rel=1e-12)
        assert hinge_thresholds(a, Hr, O) == pytest.approx((hm[0], hp[0]), rel=1e-12)


def test_positive_angles_and_a_prepared_target_change_nothing_but_signs(scene):
    """partition(..., positive_angles=True, target=face_side(...)) against the plain call:
    |θ| and the mechanisms flipped with them, so that θ Ĥ (the motion) is the same."""
    from projservo_drake.projective.partition import face_side

    rng = np.random.default_rng(4)
    q0 = scene.world.q_home
    flipped = 0
    for _ in range(30):
        q = q0 + rng.normal(scale=0.3, size=6)
        qs = q0 + rng.normal(scale=0.6, size=6)
        ops = scene.ops(q)
        ai = plane_at_infinity(ops)
        A, As = scene.points(q), scene.points(qs)
        kw = dict(face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2, a_inf=ai)
        p = partition(A, As, **kw)
        pp = partition(
            A, As[:, ::-1] * 0.0, target=face_side(As, FACE, ai), positive_angles=True, **kw
        )
        assert p.ok and pp.ok
        assert pp.theta_r >= 0.0 and pp.theta_p >= 0.0
        for th, m in (("theta_r", "hinge"), ("theta_p", "planar")):
            a, b = getattr(p, th), getattr(pp, th)
            np.testing.assert_allclose(abs(a), b, atol=1e-12)
            np.testing.assert_allclose(
                a * getattr(p, m).H_hat, b * getattr(pp, m).H_hat, atol=1e-10
            )
            np.testing.assert_allclose(
                a * getattr(p, m).q_hat, b * getattr(pp, m).q_hat, atol=1e-10
            )
            flipped += a < 0.0
        np.testing.assert_allclose(pp.tau, p.tau, rtol=1e-12)
        np.testing.assert_allclose(pp.translation.q_hat, p.translation.q_hat, atol=1e-12)
        np.testing.assert_allclose(pp.target_plane, p.target_plane, atol=1e-12)
    assert flipped > 0  # the sample exercised the flip
