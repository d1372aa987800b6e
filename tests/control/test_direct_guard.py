"""directTWO's visibility guard: the decision, each branch's law, a closed loop on the model."""

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from projservo_drake.control.direct import (
    ControlError,
    FusedBranch,
    Reference,
    direct_three,
    direct_two,
    fused_rotation,
    guard_fused_rotation,
)
from projservo_drake.projective.visibility import visibility_thresholds
from tests.control.test_direct import _partition as _direct_partition
from tests.projective import synthetic as syn
from tests.projective.test_partition import FACE, rigid
from tests.projective.test_visibility_fused import (
    GRAZING_ANGLE_DEG,
    GRAZING_AXIS,
    GRAZING_START,
    GRAZING_T,
)


def _partition(setup, q, A_target):
    p, ops = _direct_partition(setup, q, A_target)
    assert p.ok
    return p, ops


def _target(scene, q, angle_deg, axis, t=None):
    X = scene.world.marker_points(q)
    R = Rotation.from_rotvec(np.radians(angle_deg) * np.asarray(axis, float)).as_matrix()
    return scene.from_euclid(rigid(X, R, X[:, FACE].mean(axis=1), t))


def _visibility(setup, q):
    """Euclidean visibility cosines (2,) of the face from both cameras at joints q.

    The markers from the exact operators mapped to W (the world's own forward kinematics is
    two orders slower), the normal from three face markers, oriented like the world's.
    """
    scene, kin, A_home, _ = setup
    X = scene.to_euclid(kin.forward(q) @ A_home)
    n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
    n *= _ORIENT / np.linalg.norm(n)
    c = X[:, FACE].mean(axis=1)
    return np.array(
        [n @ (cam.centre - c) / np.linalg.norm(cam.centre - c) for cam in scene.world.cameras]
    )


# Sign of (X1 - X0) x (X2 - X0) along the face's outward normal (+z in the tool frame).
_M = syn.MARKERS_TOOL
_ORIENT = float(np.sign(np.cross(_M[:, 1] - _M[:, 0], _M[:, 2] - _M[:, 0])[2]))


def _world_visibility(scene, q):
    X = scene.world.marker_points(q)
    c, n = X[:, FACE].mean(axis=1), scene.world.face_normal(q)
    return np.array(
        [n @ (cam.centre - c) / np.linalg.norm(cam.centre - c) for cam in scene.world.cameras]
    )


def _grazing(setup):
    scene = setup[0]
    At = _target(scene, GRAZING_START, GRAZING_ANGLE_DEG, GRAZING_AXIS, GRAZING_T)
    p, ops = _partition(setup, GRAZING_START, At)
    return p, ops, At


def _guard(scene, p, ops, **kw):
    _, Hs, ts = fused_rotation(p, ops)
    return guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2), **kw)


def test_a_visible_fused_rotation_is_left_alone(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    p, ops = _partition(
        setup, q0, kin.forward(q0 + np.array([0.1, -0.1, 0.1, 0.4, -0.3, 0.5])) @ A_home
    )
    assert p.theta_r != 0.0 and p.theta_p != 0.0
    g = _guard(scene, p, ops)
    assert g.branch == FusedBranch.FUSED and g.fused.clears(fused_rotation(p, ops)[2])
    # Even with thresholds that would block every partitioned motion.
    blocked = replace(visibility_thresholds(p, (scene.O1, scene.O2)), theta0_plus=0.0, tau0=0.0)
    assert _guard(scene, p, ops, thresholds=blocked).branch == FusedBranch.FUSED
    np.testing.assert_array_equal(
        direct_two(p, [0.5, 0.7], ops, branch=g.branch), direct_two(p, [0.5, 0.7], ops)
    )


def test_the_branch_follows_the_partitions_thresholds(setup):
    scene = setup[0]
    p, ops, _ = _grazing(setup)
    assert p.tau > 0.0 and p.theta_r != 0.0
    v = visibility_thresholds(p, (scene.O1, scene.O2))
    # The fused rotation turns the face away, the hinge does not, the translation passes no τ0.
    assert v.theta0_minus < p.theta_r < v.theta0_plus and p.tau < v.tau0
    assert _guard(scene, p, ops).branch == FusedBranch.SPLIT
    assert _guard(scene, p, ops, thresholds=v).branch == FusedBranch.SPLIT
    # The threshold on the hinge's side of 0, moved to half its angle.
    here = "theta0_plus" if p.theta_r > 0.0 else "theta0_minus"
    there = here + "_translated"
    half = 0.5 * p.theta_r
    cases = [
        # (thresholds changed, branch)
        ({there: half}, FusedBranch.ROTATION_FIRST),
        ({"tau0": 0.5 * p.tau}, FusedBranch.ROTATION_FIRST),
        ({here: half}, FusedBranch.TRANSLATION_FIRST),
        ({here: half, "tau0": 0.5 * p.tau}, FusedBranch.UNCERTIFIED),
    ]
    for change, branch in cases:
        assert _guard(scene, p, ops, thresholds=replace(v, **change)).branch == branch, change
    # A zero margin only counts the sign: the fused rotation still crosses it here.
    assert _guard(scene, p, ops, margin=0.0).branch == FusedBranch.SPLIT


def test_the_margin_decides_a_rotation_that_only_comes_near_the_edge(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    p, ops = _partition(
        setup, q0, kin.forward(q0 + np.array([0.1, -0.1, 0.1, 0.4, -0.3, 0.5])) @ A_home
    )
    _, Hs, ts = fused_rotation(p, ops)
    # The smallest fraction of the present side kept along the fused rotation, from both ends.
    keep = guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2), margin=0.0).fused
    assert keep.clears(ts)
    lo, hi = 0.0, 1.0
    for _ in range(40):  # bisection on the margin
        mid = 0.5 * (lo + hi)
        g = guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2), margin=mid)
        lo, hi = (mid, hi) if g.branch == FusedBranch.FUSED else (lo, mid)
    assert 0.0 < lo < 1.0
    assert guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2), margin=lo + 1e-6).branch != 0
    assert guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2), margin=lo - 1e-6).branch == 0


def test_each_branch_is_the_partitioned_law(setup):
    p, ops, _ = _grazing(setup)
    lt, ls = 0.4, 0.7
    qt, qr, qp = p.translation.q_hat, p.hinge.q_hat, p.planar.q_hat
    tau, tr, tp = p.errors

    def law(branch, **kw):
        return direct_two(p, [lt, ls], ops, branch=branch, **kw)

    np.testing.assert_allclose(law(FusedBranch.SPLIT), direct_three(p, [lt, ls, ls]), atol=1e-15)
    np.testing.assert_allclose(law(FusedBranch.UNCERTIFIED), direct_three(p, [lt, ls, ls]))
    np.testing.assert_allclose(law(FusedBranch.ROTATION_FIRST), ls * (tr * qr + tp * qp))
    np.testing.assert_allclose(law(FusedBranch.TRANSLATION_FIRST), lt * tau * qt + ls * tp * qp)
    assert not np.allclose(law(FusedBranch.SPLIT), law(FusedBranch.FUSED))
    # The reference of a partitioned branch is on (τ, θr, θp).
    ref = Reference(0.5 * p.errors, np.array([-0.1, -0.2, -0.3]))
    np.testing.assert_allclose(
        law(FusedBranch.SPLIT, reference=ref), direct_three(p, [lt, ls, ls], reference=ref)
    )
    with pytest.raises(ControlError):
        direct_two(p, [lt, ls, ls], ops, branch=FusedBranch.SPLIT)
    with pytest.raises(ValueError):
        direct_two(p, [lt, ls], ops, branch=7)


def _servo(setup, At, *, guarded, steps=300, dt=0.05):
    """Integrates directTWO on the model; (lowest visibility cosine, final partition, branches)."""
    scene = setup[0]
    q = GRAZING_START.copy()
    low, branches = _visibility(setup, q).min(), []
    for _ in range(steps):
        p, ops = _partition(setup, q, At)
        qs, Hs, ts = fused_rotation(p, ops)
        branch = FusedBranch.FUSED
        if guarded:
            branch = guard_fused_rotation(p, Hs, ts, (scene.O1, scene.O2)).branch
        branches.append(branch)
        q = q + dt * direct_two(p, [0.5, 0.5], ops, fused=(qs, ts), branch=branch)
        low = min(low, _visibility(setup, q).min())
    return low, _partition(setup, q, At)[0], branches


def test_guarded_direct_two_keeps_the_face_visible_where_the_fused_rotation_turns_it_away(setup):
    scene = setup[0]
    At = _grazing(setup)[2]
    # Start and goal are seen by both cameras (the goal: the start turned about its centre).
    assert _visibility(setup, GRAZING_START).min() > 0.2
    np.testing.assert_allclose(
        _visibility(setup, GRAZING_START), _world_visibility(scene, GRAZING_START), atol=1e-9
    )
    X = scene.world.marker_points(GRAZING_START)
    R = Rotation.from_rotvec(np.radians(GRAZING_ANGLE_DEG) * GRAZING_AXIS).as_matrix()
    n1, c1 = R @ scene.world.face_normal(GRAZING_START), X[:, FACE].mean(axis=1) + GRAZING_T
    for cam in scene.world.cameras:
        assert n1 @ (cam.centre - c1) / np.linalg.norm(cam.centre - c1) > 0.2

    low, end, branches = _servo(setup, At, guarded=False)
    assert low < -0.1  # directTWO alone turns the face's back to a camera
    assert end.tau < 1e-4 and max(abs(end.theta_r), abs(end.theta_p)) < 1e-4  # ... and converges

    low, end, branches = _servo(setup, At, guarded=True)
    assert low > 0.1
    assert end.tau < 1e-4 and max(abs(end.theta_r), abs(end.theta_p)) < 1e-4
    assert branches[0] == FusedBranch.SPLIT and branches[-1] == FusedBranch.FUSED
    k = branches.index(FusedBranch.FUSED)  # back to the fused law for good
    assert 0 < k < 60 and all(b == FusedBranch.FUSED for b in branches[k:])
