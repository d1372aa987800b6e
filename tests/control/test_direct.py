"""Direct control [26]-[32] integrated on the projective kinematic model."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from projservo_drake.control.direct import (
    ControlError,
    direct_three,
    direct_two,
    fused_rotation,
    limit_joint_speed,
    reference_along,
)
from projservo_drake.projective.partition import partition
from tests.projective.test_partition import FACE, rigid


def _partition(setup, q, A_target):
    scene, kin, A_home, ai = setup
    H, ops = kin.forward_and_operators(q)
    p = partition(H @ A_home, A_target, face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2, a_inf=ai)
    return p, ops


def _simulate(setup, q, A_target, law, gains, dt, steps, **kw):
    errs = []
    for _ in range(steps):
        p, ops = _partition(setup, q, A_target)
        assert p.ok
        errs.append(p.errors)
        if law == "three":
            qd = direct_three(p, gains, **kw)
        else:
            qd = direct_two(p, gains, ops, **kw)
        q = q + dt * qd
    p, _ = _partition(setup, q, A_target)
    errs.append(p.errors)
    return q, np.array(errs)


def test_direct_three_errors_decay_exponentially(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    qs = q0 + np.array([0.15, -0.1, 0.12, 0.3, -0.2, 0.4])
    At = kin.forward(qs) @ A_home
    gains = np.array([1.0, 1.5, 2.0])
    dt, steps = 0.01, 100
    centre0 = scene.to_euclid(At[:, FACE]).mean(axis=1)
    dist = []
    q = q0
    e = []
    for _ in range(steps + 1):
        p, ops = _partition(setup, q, At)
        e.append(p.errors)
        dist.append(np.linalg.norm(scene.to_euclid(p.centre[:, None])[:, 0] - centre0))
        q = q + dt * direct_three(p, gains)
    e, dist = np.array(e), np.array(dist)
    e0 = e[0]
    assert np.all(np.abs(e0) > 0.05)
    # Each component decays (monotone in magnitude, no sign change) ...
    assert np.all(np.diff(np.abs(e), axis=0) < 1e-9)
    assert np.all(np.sign(e) == np.sign(e0))
    # ... the angles at their own rate exp(-λ t), to first order in the coupling [29]; τ has a
    # configuration-dependent unit (||q_hat_t|| = 1), so its metric twin, the Euclidean distance
    # of the centre to its target, is the one that decays as exp(-λt t).
    T = dt * steps
    np.testing.assert_allclose(np.abs(e[-1, 1:] / e0[1:]), np.exp(-gains[1:] * T), atol=0.03)
    assert dist[-1] / dist[0] == pytest.approx(np.exp(-gains[0] * T), abs=0.03)


def test_direct_two_converges_and_matches_direct_three_for_small_rotations(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    for scale in (2e-2, 5e-2):
        qs = q0 + scale * np.array([0.5, -0.4, 0.3, 0.8, -0.6, 0.9])
        p, ops = _partition(setup, q0, kin.forward(qs) @ A_home)
        q3 = direct_three(p, [1.0, 1.0, 1.0])
        q2 = direct_two(p, [1.0, 1.0], ops)
        # The fused rotation differs at second order: relative difference ~ the angle.
        assert p.theta_r != 0.0 and p.theta_p != 0.0
        rel = np.linalg.norm(q2 - q3) / np.linalg.norm(q3)
        assert rel < 2.0 * max(abs(p.theta_r), abs(p.theta_p))


def test_direct_two_errors_decay(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    qs = q0 + np.array([-0.1, 0.15, -0.1, -0.3, 0.25, -0.5])
    At = kin.forward(qs) @ A_home
    q, e = _simulate(setup, q0, At, "two", [1.0, 1.0], 0.02, 250)
    # The fused error θs: compute it at the start and end.
    p0, ops0 = _partition(setup, q0, At)
    p1, ops1 = _partition(setup, q, At)
    ts0 = fused_rotation(p0, ops0)[2]
    ts1 = fused_rotation(p1, ops1)[2]
    assert np.all(np.diff(e[:, 0]) < 1e-9)  # τ falls monotonically
    assert p1.tau < 0.02 * p0.tau and min(ts1, 2 * np.pi - ts1) < 0.02 * ts0
    np.testing.assert_allclose(q, qs, atol=2e-2)


def test_joint_speed_limit_scales_uniformly(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    p, ops = _partition(setup, q0, kin.forward(q0 + 0.3) @ A_home)
    free = direct_two(p, [1.0, 1.0], ops)
    lim = np.radians(5.0)
    cut = direct_two(p, [1.0, 1.0], ops, max_joint_speed=lim)
    assert np.max(np.abs(free)) > lim
    assert np.max(np.abs(cut)) == pytest.approx(lim)
    np.testing.assert_allclose(cut / np.linalg.norm(cut), free / np.linalg.norm(free), atol=1e-12)
    small = np.array([0.01, -0.02])
    np.testing.assert_array_equal(limit_joint_speed(small, lim), small)


def test_feed_forward_on_an_exponential_profile_is_the_gain_weighted_law(setup):
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    p, _ = _partition(setup, q0, kin.forward(q0 + 0.2) @ A_home)
    t_star, t = 0.5, 0.3
    mu = 1.0 - np.exp(-t / t_star)
    e0 = p.errors / (1.0 - mu)  # the reference is tracked exactly: e = e_ref
    ref = reference_along(e0, np.full(3, mu), np.full(3, np.exp(-t / t_star) / t_star))
    np.testing.assert_allclose(
        direct_three(p, np.full(3, 7.0), reference=ref),
        direct_three(p, np.full(3, 1.0 / t_star)),
        atol=1e-12,
    )
    # With a residual, the feed-back gain acts on it.
    ref2 = reference_along(e0, np.full(3, mu + 0.1), np.zeros(3))
    r = np.full(3, 2.0) * (p.errors - ref2.e_ref)
    Q = np.array([p.translation.q_hat, p.hinge.q_hat, p.planar.q_hat])
    np.testing.assert_allclose(direct_three(p, np.full(3, 2.0), reference=ref2), r @ Q, atol=1e-12)


def test_half_turn_about_an_axis_through_the_face_centre_converges_with_direct_two(setup):
    """The 180 deg benchmark task: about the rig's viewing direction, through the face centre."""
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    X = scene.world.marker_points(q0)
    c = X[:, FACE].mean(axis=1)
    cams = scene.world.cameras
    roll = c - 0.5 * (cams[0].centre + cams[1].centre)
    roll /= np.linalg.norm(roll)
    # Just past 180 deg so that the sense is defined (the exact half turn is a tie).
    R = Rotation.from_rotvec(np.radians(179.0) * roll).as_matrix()
    At = scene.from_euclid(rigid(X, R, c))
    q, e = _simulate(setup, q0, At, "two", [1.0, 1.0], 0.05, 160, max_joint_speed=np.radians(60.0))
    p, ops = _partition(setup, q, At)
    assert p.ok
    ts = fused_rotation(p, ops)[2]
    assert min(ts, 2 * np.pi - ts) < np.radians(1.0)
    Xq = scene.to_euclid(kin.forward(q) @ A_home)
    np.testing.assert_allclose(Xq, rigid(X, R, c), atol=2e-3)


def test_singular_partition_raises_instead_of_nan(setup):
    scene, kin, A_home, _ = setup
    q = scene.world.q_home.copy()
    q[4] = 0.0
    p, ops = _partition(setup, q, kin.forward(scene.world.q_home + 0.2) @ A_home)
    assert p.status == "singular"
    with pytest.raises(ControlError):
        direct_three(p, [1.0, 1.0, 1.0])
    with pytest.raises(ControlError):
        direct_two(p, [1.0, 1.0], ops)


def test_direct_two_with_a_precomputed_fusion_is_the_same_law(setup):
    """Passing the generator's (q_hat_s, θs) gives exactly what direct_two computes itself."""
    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    X = scene.world.marker_points(q0)
    c = X[:, FACE].mean(axis=1)
    R = Rotation.from_rotvec(np.radians([20.0, -35.0, 50.0])).as_matrix()
    part, ops = _partition(setup, q0, scene.from_euclid(rigid(X, R, c)))
    assert part.ok
    qs, _, ts = fused_rotation(part, ops)
    a = direct_two(part, [0.5, 0.7], ops)
    b = direct_two(part, [0.5, 0.7], ops, fused=(qs, ts))
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "fast", [1.0]])
def test_a_negative_or_nan_speed_limit_is_refused(setup, bad):
    # (a negative limit reversed the command; NaN silently meant no limit)
    from projservo_drake.control.direct import ControlError, direct_three

    scene, kin, A_home, _ = setup
    q0 = scene.world.q_home
    p, ops = _partition(setup, q0, kin.forward(q0 + 0.3) @ A_home)
    for call in (
        lambda: direct_two(p, [1.0, 1.0], ops, max_joint_speed=bad),
        lambda: direct_three(p, [1.0, 1.0, 1.0], max_joint_speed=bad),
        lambda: limit_joint_speed(np.ones(6), bad),
    ):
        with pytest.raises(ControlError, match="max_joint_speed must be a number >= 0"):
            call()
    assert np.all(limit_joint_speed(np.ones(6), 0.0) == 0.0)  # 0: stop, a legal limit
