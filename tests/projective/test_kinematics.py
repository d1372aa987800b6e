"""Projective POE kinematics and Jacobians against ground truth and finite differences."""

import numpy as np
import pytest
from scipy.linalg import expm

from projservo_drake.projective.kinematics import (
    ProjectiveKinematics,
    image_jacobian,
    image_jacobians,
    plane_jacobian,
    plane_jacobians,
    point_jacobian,
    point_jacobians,
)
from projservo_drake.projective.stereo import build_stereo
from tests.projective.synthetic import (
    N_FACE_MARKERS,
    configurations_around_home,
    h_pe_from_cameras,
    identification_pixels,
    make_world,
    true_projective_operators,
)

FD_STEP = 1e-6


@pytest.fixture(scope="module")
def rig():
    """World, noise-free stereo, its true H_PE and the true projective kinematics."""
    world = make_world()
    rng = np.random.default_rng(0)
    m1, m2 = identification_pixels(world, configurations_around_home(world, 20, 0.25, rng))
    stereo = build_stereo(m1, m2)
    H_PE = h_pe_from_cameras(stereo, world)
    kin = ProjectiveKinematics(true_projective_operators(world, H_PE), world.q_home)
    M_home = stereo.triangulate(*world.pixels(world.q_home))
    return world, stereo, H_PE, kin, M_home


def random_q(world, seed, spread=0.6):
    return configurations_around_home(world, 1, spread, np.random.default_rng(seed))[0]


def gcross(M1, M2, M3) -> np.ndarray:
    """Plane a (4,) through three points: a_k = det[M1 M2 M3 e_k]."""
    return np.array([np.linalg.det(np.column_stack([M1, M2, M3, e])) for e in np.eye(4)])


@pytest.mark.parametrize("seed", range(5))
def test_forward_predicts_true_marker_pixels(rig, seed):
    world, stereo, _, kin, M_home = rig
    q = random_q(world, seed)
    p1, p2 = stereo.project(kin.forward(q) @ M_home)
    t1, t2 = world.pixels(q)
    np.testing.assert_allclose(p1, t1, atol=1e-6)
    np.testing.assert_allclose(p2, t2, atol=1e-6)


def test_forward_matches_expm_product_and_euclidean_motion(rig):
    world, _, H_PE, kin, _ = rig
    q = random_q(world, 7)
    dq = q - world.q_home
    expected = np.eye(4)
    for j in range(6):
        expected = expected @ expm(dq[j] * kin.H_hat[j])
    H = kin.forward(q)
    np.testing.assert_allclose(H, expected, atol=1e-9)
    # Conjugated back it is the tool's rigid motion from Q0 to q.
    T = world.tool_pose(q) @ np.linalg.inv(world.tool_pose(world.q_home))
    np.testing.assert_allclose(H_PE @ H @ np.linalg.inv(H_PE), T, atol=1e-9)
    np.testing.assert_allclose(kin.forward(world.q_home), np.eye(4), atol=1e-14)


def test_operators_at_match_finite_differences_and_ground_truth(rig):
    world, _, H_PE, kin, _ = rig
    q = random_q(world, 11)
    H, ops = kin.forward_and_operators(q)
    np.testing.assert_allclose(H, kin.forward(q), atol=1e-14)
    np.testing.assert_allclose(ops, kin.operators_at(q), atol=1e-14)
    H_inv = np.linalg.inv(H)
    for j in range(6):
        e = FD_STEP * np.eye(6)[j]
        dH = (kin.forward(q + e) - kin.forward(q - e)) / (2 * FD_STEP)
        np.testing.assert_allclose(dH @ H_inv, ops[j], atol=1e-7)
    # [25] against the Euclidean chain at q, conjugated into the frame.
    np.testing.assert_allclose(ops, true_projective_operators(world, H_PE, q), atol=1e-9)


def test_point_jacobians_match_finite_differences(rig):
    world, _, _, kin, M_home = rig
    q = random_q(world, 3)
    ops = kin.operators_at(q)
    M = kin.forward(q) @ M_home
    J = point_jacobians(ops, M)
    assert J.shape == (8, 4, 6)
    fd = np.empty_like(J)
    for j in range(6):
        e = FD_STEP * np.eye(6)[j]
        dM = (kin.forward(q + e) - kin.forward(q - e)) @ M_home / (2 * FD_STEP)
        fd[:, :, j] = dM.T
    np.testing.assert_allclose(J, fd, atol=1e-8 * np.abs(M).max())
    np.testing.assert_allclose(J[5], point_jacobian(ops, M[:, 5]), atol=1e-15)


def test_plane_jacobian_keeps_face_points_on_plane(rig):
    world, _, _, kin, M_home = rig
    q = random_q(world, 5)
    H, ops = kin.forward_and_operators(q)
    M = H @ M_home
    face = M[:, :N_FACE_MARKERS]
    a = gcross(face[:, 0], face[:, 1], face[:, 2])
    a /= np.linalg.norm(a)
    # The face markers are coplanar in the projective frame too.
    np.testing.assert_allclose(a @ face, 0.0, atol=1e-9)
    J_a = plane_jacobian(ops, a)
    J_M = point_jacobians(ops, face)
    # d(a^T M)/dq = (J_a^T M + J_M^T a) vanishes for points on the plane.
    rate = J_a.T @ face + np.einsum("i,kij->jk", a, J_M)
    np.testing.assert_allclose(rate, 0.0, atol=1e-9)
    # Not vacuous: the two terms cancel, they do not vanish separately.
    assert np.abs(J_a.T @ face).max() > 1e-2
    # J_a against finite differences of the transported plane H̄(q)^-T a_home.
    a_home = H.T @ a  # a = H̄^-T a_home
    for j in range(6):
        e = FD_STEP * np.eye(6)[j]
        fd = (
            np.linalg.inv(kin.forward(q + e)).T @ a_home
            - np.linalg.inv(kin.forward(q - e)).T @ a_home
        ) / (2 * FD_STEP)
        np.testing.assert_allclose(J_a[:, j], fd, atol=1e-7)
    # The generalized cross product of the moved points is the moved plane (det H̄ = 1).
    a_home_gc = gcross(*(M_home[:, k] for k in range(3)))
    np.testing.assert_allclose(np.linalg.inv(H).T @ a_home_gc, gcross(*face[:, :3].T), atol=1e-12)
    batched = plane_jacobians(ops, np.column_stack([a, a_home]))
    np.testing.assert_allclose(batched[0], J_a, atol=1e-15)
    np.testing.assert_allclose(batched[1], plane_jacobian(ops, a_home), atol=1e-15)


@pytest.mark.parametrize("camera", [0, 1])
def test_image_jacobians_match_finite_differences(rig, camera):
    world, stereo, _, kin, M_home = rig
    P = (stereo.P1, stereo.P2)[camera]
    q = random_q(world, 9)
    ops = kin.operators_at(q)
    M = kin.forward(q) @ M_home
    J = image_jacobians(P, M, point_jacobians(ops, M))
    assert J.shape == (8, 2, 6)
    fd = np.empty_like(J)
    for j in range(6):
        e = FD_STEP * np.eye(6)[j]
        # Ground-truth pixels of the true Euclidean world: independent of the model.
        d = world.pixels(q + e)[camera] - world.pixels(q - e)[camera]
        fd[:, :, j] = d.T / (2 * FD_STEP)
    np.testing.assert_allclose(J, fd, atol=1e-3)  # pixels per radian, values ~100
    assert np.abs(J).max() > 10
    np.testing.assert_allclose(J[2], image_jacobian(P, M[:, 2], point_jacobian(ops, M[:, 2])))


def test_prismatic_joint_and_serialization():
    rng = np.random.default_rng(1)
    H = np.linalg.qr(rng.normal(size=(4, 4)))[0] + 2 * np.eye(4)
    T = np.zeros((4, 4))
    T[0, 3] = 1.0
    R = np.zeros((4, 4))
    R[0, 1], R[1, 0] = -1.0, 1.0
    ops = np.array([np.linalg.inv(H) @ X @ H for X in (R, T)])
    kin = ProjectiveKinematics(ops, [0.1, 0.2], prismatic=[False, True])
    q = np.array([0.9, -0.4])
    expected = expm(0.8 * ops[0]) @ expm(-0.6 * ops[1])
    np.testing.assert_allclose(kin.forward(q), expected, atol=1e-12)
    back = ProjectiveKinematics.from_dict(kin.to_dict())
    np.testing.assert_allclose(back.forward(q), expected, atol=1e-12)
    assert back.prismatic.tolist() == [False, True]
    with pytest.raises(ValueError):
        ProjectiveKinematics(ops, [0.0, 0.0, 0.0])


def test_joint_values_of_a_wrong_shape_name_q_on_both_paths():
    from projservo_drake.projective.kinematics import ProjectiveKinematics
    from projservo_drake.projective.stereo import ProjectiveError

    H = np.zeros((6, 4, 4))
    H[:, 0, 1], H[:, 1, 0] = -1.0, 1.0
    kin = ProjectiveKinematics(H_hat=H, q_home=np.zeros(6))
    for q in (np.zeros(5), np.zeros((1, 6)), [[0.0] * 6]):
        for f in (kin.forward_and_operators, kin.forward_and_operators_reference):
            with pytest.raises(ProjectiveError, match=r"q: \(6,\) joint values expected"):
                f(q)
