"""Visibility of directTWO's fused rotation [30]-[32] (section 4.2): closed form against scans."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from projservo_drake.control.direct import fused_rotation
from projservo_drake.projective import lie
from projservo_drake.projective.visibility import (
    fused_rotation_threshold,
    fused_rotation_thresholds,
)
from tests.projective.test_partition import FACE, make_scene, random_targets, rigid, run

# A start seen at a grazing angle and a 163° turn about an axis through the face centre, with a
# 3.7 cm translation: both ends are visible (cosines 0.29 / 0.44 and 0.26 / 0.21), the fused
# rotation turns the face's back to the right camera on its way (found by a seeded search).
GRAZING_START = np.array([0.74, -0.0381, 0.8006, 0.7956, 0.9562, -0.263])
GRAZING_AXIS = np.array([0.5208, 0.4974, 0.6938])
GRAZING_ANGLE_DEG = 163.01
GRAZING_T = np.array([0.0163, 0.0167, -0.0296])


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def grazing_partition(scene):
    """(partition, Ĥs, θs) of the grazing task from its start (exact operators)."""
    q = GRAZING_START
    X = scene.world.marker_points(q)
    c = X[:, FACE].mean(axis=1)
    R = Rotation.from_rotvec(np.radians(GRAZING_ANGLE_DEG) * GRAZING_AXIS).as_matrix()
    p = run(scene, scene.points(q), scene.from_euclid(rigid(X, R, c, GRAZING_T)), q)
    assert p.ok
    _, Hs, ts = fused_rotation(p, scene.ops(q))
    return p, Hs, ts


def _partitions(scene):
    rng = np.random.default_rng(11)
    q = scene.world.q_home
    ops = scene.ops(q)
    for qs in random_targets(scene, rng, 8, spread=0.9):
        p = run(scene, scene.points(q), scene.points(qs), q)
        assert p.ok
        _, Hs, ts = fused_rotation(p, ops)
        yield p, Hs, ts
    yield grazing_partition(scene)


def _side(a, H, X):
    """a @ H^-1 X: the side of X from the face plane moved by H."""
    return float(a @ np.linalg.solve(H, X))


def _rows(a, Hs, theta_max, n):
    """(thetas (n,), a @ expm(-θ Ĥs) (n, 4)) on a uniform grid, by powers of one scipy expm."""
    thetas = np.linspace(0.0, theta_max, n)
    step = expm(-thetas[1] * Hs)
    rows = np.empty((n, 4))
    rows[0] = a
    for k in range(1, n):
        rows[k] = rows[k - 1] @ step
    return thetas, rows


def test_threshold_is_the_first_crossing_of_a_brute_force_scan(scene):
    finite = inf = 0
    for p, Hs, _ in _partitions(scene):
        assert lie.is_rotation_operator(Hs, 1e-9)
        a = p.face_plane
        grid, rows = _rows(a, Hs, 2.0 * np.pi, 8001)  # exp(-θ Ĥs), not the closed form [8]
        step = grid[1]
        Ht = lie.translation_exp(p.translation.H_hat, -p.tau)
        for O in (scene.O1, scene.O2):
            s = np.sign(a @ O)
            for X in (O, Ht @ O):  # the camera here, and relative to the face after τ
                for level in (0.0, 0.2 * abs(a @ O)):
                    th = fused_rotation_threshold(a, Hs, X, s, level)
                    f = s * (rows @ X) - level
                    below = np.flatnonzero(f <= 0.0)
                    if below.size == 0:
                        assert th == np.inf
                        inf += 1
                        continue
                    assert np.isfinite(th)
                    finite += 1
                    first = grid[below[0]]
                    assert first - step - 1e-9 <= th <= first + 1e-9
                    if th > 0.0:
                        # A root of the level, and above it just before.
                        assert s * _side(a, expm(th * Hs), X) - level == pytest.approx(
                            0.0, abs=1e-9 * abs(a @ O)
                        )
                        assert np.all(f[grid < th - step] > 0.0)
    assert finite >= 4 and inf >= 4


def test_threshold_is_where_the_euclidean_normal_is_perpendicular_to_the_camera(scene):
    found = 0
    for p, Hs, _ in _partitions(scene):
        for O, cam in zip((scene.O1, scene.O2), scene.world.cameras):
            th = fused_rotation_threshold(p.face_plane, Hs, O, np.sign(p.face_plane @ O))
            if not np.isfinite(th):
                continue
            found += 1
            H = lie.rotation_exp(Hs, th)
            aw = np.linalg.solve(scene.H_PE.T, np.linalg.solve(H.T, p.face_plane))
            n = aw[:3] / np.linalg.norm(aw[:3])
            c = scene.to_euclid((H @ p.centre)[:, None])[:, 0]
            np.testing.assert_allclose(c, scene.to_euclid(p.centre[:, None])[:, 0], atol=1e-9)
            r = cam.centre - c
            assert abs(n @ r) / np.linalg.norm(r) < 1e-9
    assert found > 0


def test_thresholds_certify_every_simultaneous_progress(scene):
    """Clearing θs from both positions keeps the side above the margin for every (μt, θ)."""
    cleared = refused = 0
    for p, Hs, ts in _partitions(scene):
        a = p.face_plane
        _, rows = _rows(a, Hs, ts, 2001)
        for margin in (0.0, 0.2):
            v = fused_rotation_thresholds(p, Hs, (scene.O1, scene.O2), margin=margin)
            np.testing.assert_allclose(
                v.levels, [margin * abs(a @ O) for O in (scene.O1, scene.O2)], rtol=1e-12
            )
            clears = v.clears(ts)
            # The camera moved back by H_t(-μt τ), μt on a grid (0 and 1: the two edges).
            mus = np.linspace(0.0, 1.0, 11 if clears else 2)
            low = np.inf
            for O, level in zip((scene.O1, scene.O2), v.levels):
                Ht = [lie.translation_exp(p.translation.H_hat, -m * p.tau) for m in mus]
                X = np.array([H @ O for H in Ht])
                sides = np.sign(a @ O) * (rows @ X.T) - level  # (θ, μt)
                low = min(low, sides.min() / abs(a @ O))
            if clears:
                cleared += 1
                assert low > -1e-12
            else:
                # Refused only if one of the two edges comes down to the level.
                refused += 1
                assert low < 1e-3
    assert cleared > 0 and refused > 0


def test_the_grazing_task_is_refused_here_and_there(scene):
    p, Hs, ts = grazing_partition(scene)
    v = fused_rotation_thresholds(p, Hs, (scene.O1, scene.O2), margin=0.0)
    assert not v.clears(ts)
    assert v.theta_s0 < ts  # turns its back already from where it is


def test_edge_cases_never_give_nan():
    a = np.array([0.0, 0.0, 1.0, -1.0])
    O = np.array([0.0, 0.0, 3.0, 1.0])  # side a @ O = 2 > 0
    Hz = np.zeros((4, 4))
    Hz[0, 1], Hz[1, 0] = -1.0, 1.0  # rotation about the z axis: the plane z = 1 is kept
    assert fused_rotation_threshold(a, Hz, O, 1.0) == np.inf
    assert fused_rotation_threshold(a, np.zeros((4, 4)), O, 1.0) == np.inf
    assert fused_rotation_threshold(a, Hz, O, 1.0, level=2.0) == 0.0  # at the level already
    assert fused_rotation_threshold(a, Hz, O, -1.0) == 0.0  # on the hidden side
    assert fused_rotation_threshold(a, Hz, O * np.nan, 1.0) == 0.0
    # About the x axis through the origin: side(θ) = 3 cos θ - 1, first zero at arccos(1/3).
    Hx = np.zeros((4, 4))
    Hx[1, 2], Hx[2, 1] = -1.0, 1.0
    assert fused_rotation_threshold(a, Hx, O, 1.0) == pytest.approx(np.arccos(1.0 / 3.0))
    assert fused_rotation_threshold(a, Hx, O, 1.0, level=0.5) == pytest.approx(np.arccos(0.5))


@pytest.mark.parametrize("margin", [-0.1, -1e-300, float("nan"), float("inf"), "x", None])
def test_a_negative_or_non_finite_margin_is_refused_on_both_paths(scene, margin):
    from projservo_drake.projective import _jit
    from projservo_drake.projective.stereo import ProjectiveError
    from projservo_drake.projective.visibility import fused_rotation_thresholds_reference

    p, Hs, _ = grazing_partition(scene)
    for f in (fused_rotation_thresholds, fused_rotation_thresholds_reference):
        with pytest.raises(ProjectiveError, match="margin"):
            f(p, Hs, (scene.O1, scene.O2), margin=margin)
    with _jit.reference_path(), pytest.raises(ProjectiveError, match="margin"):
        fused_rotation_thresholds(p, Hs, (scene.O1, scene.O2), margin=margin)
    for m in (0.999, 1.0, 2.5):  # 1 or more: the level is the present side, nothing clears
        ok = fused_rotation_thresholds(p, Hs, (scene.O1, scene.O2), margin=m)
        assert np.all(np.isfinite(ok.levels))
        assert m < 1.0 or not ok.clears(1e-3)
