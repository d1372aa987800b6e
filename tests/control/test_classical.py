"""Classical laws: pure pieces against independent computations."""

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from projservo_drake.control.classical import (
    blockwise_pinv_law,
    euclidean_triangulate,
    pose_error,
    rigid_registration,
    stacked_pinv_law,
)


@settings(max_examples=40, deadline=None, database=None)
@given(st.integers(0, 2**31 - 1))
def test_rigid_registration_recovers_a_random_pose(seed):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    t = rng.normal(size=3)
    a = rng.normal(size=(3, 7))
    b = R @ a + t[:, None]
    R_est, t_est = rigid_registration(a, b)
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(t_est, t, atol=1e-9)


def test_pose_error_rotation_part_is_scipy_rotvec():
    rng = np.random.default_rng(3)
    R = Rotation.random(random_state=1).as_matrix()
    Rg = Rotation.random(random_state=2).as_matrix()
    p, pg = rng.normal(size=3), rng.normal(size=3)
    e = pose_error(R, p, Rg, pg)
    np.testing.assert_allclose(e[:3], Rotation.from_matrix(R @ Rg.T).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(e[3:], p - pg)


def test_pinv_laws_drive_a_linear_image_model_to_the_goal():
    rng = np.random.default_rng(0)
    J1, J2 = rng.normal(size=(8, 6)), rng.normal(size=(8, 6))
    q_goal = rng.normal(size=6)
    q = np.zeros(6)
    for law in ("stacked", "blockwise"):
        q = np.zeros(6)
        for _ in range(400):
            e1, e2 = J1 @ (q - q_goal), J2 @ (q - q_goal)
            if law == "stacked":
                qdot = stacked_pinv_law(np.vstack([J1, J2]), np.concatenate([e1, e2]), 1.0)
            else:
                qdot = blockwise_pinv_law([(J1, e1), (J2, e2)], 1.0)
            q = q + 0.02 * qdot
        np.testing.assert_allclose(q, q_goal, atol=1e-3)


def test_euclidean_triangulation_inverts_projectpoints():
    K = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    R2, _ = cv2.Rodrigues(np.array([0.0, -0.2, 0.0]))
    t2 = np.array([-0.3, 0.0, 0.03])
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([R2, t2[:, None]])
    X = np.random.default_rng(1).uniform([-0.2, -0.2, 1.0], [0.2, 0.2, 1.5], (8, 3)).T
    m1, _ = cv2.projectPoints(X.T, np.zeros(3), np.zeros(3), K, None)
    m2, _ = cv2.projectPoints(X.T, cv2.Rodrigues(R2)[0], t2, K, None)
    X_est = euclidean_triangulate(P1, P2, m1[:, 0].T, m2[:, 0].T)
    np.testing.assert_allclose(X_est, X, atol=1e-9)


def test_blockwise_without_a_row_is_an_error_not_a_nan():
    import pytest

    J = np.ones((2, 6))
    empty = (np.zeros((0, 6)), np.zeros(0))
    with pytest.raises(ValueError, match="no block has a row"):
        blockwise_pinv_law([empty, empty], 0.5)
    with pytest.raises(ValueError, match="no block has a row"):
        blockwise_pinv_law([], 0.5)
    # One camera's rows only: that camera's monocular law (the empty block is left out).
    one = blockwise_pinv_law([(J, np.array([1.0, 2.0])), empty], 0.5)
    np.testing.assert_allclose(one, -0.5 * np.linalg.pinv(J) @ np.array([1.0, 2.0]), atol=1e-12)
