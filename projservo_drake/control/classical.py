"""Classical visual-servoing laws, as pure functions (no Drake import).

The comparison laws of the paper's section 6 and their well-known peers:

- image-based laws on stacked image Jacobians (``J`` of shape (2 K, n)):
  :func:`stacked_pinv_law` (both cameras at once, the paper's law (a)),
  :func:`blockwise_pinv_law` (mean of the two monocular laws, law (b)),
  a monocular law is :func:`stacked_pinv_law` with one camera's rows;
- :func:`euclidean_points_law`: servoing of Euclidean 3D points (law (c),
  needs a calibrated rig to triangulate them);
- :func:`pose_error` and :func:`pbvs_law`: pose-based servoing of the tool.

Every law is ``qdot = -gain * pinv(J) e``; ``e`` is current minus goal. :func:`pinv_solve` runs a
compiled kernel (one-sided Jacobi SVD, projective/_kernels.py) unless ``PROJSERVO_JIT=0``;
:func:`pinv_solve_reference` is numpy's pinv.
"""

import cv2
import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64

if _jit.ENABLED:
    from projservo_drake.projective import _kernels

RCOND = 1e-6  # relative cut-off of the pseudo-inverse's singular values


def pinv_solve(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``pinv(J) e`` with a relative singular-value cut-off RCOND."""
    if _jit.ENABLED:
        Jc, ec = _c64(J), _c64(e)
        if Jc.ndim == 2 and ec.shape == (Jc.shape[0],):
            x, finite = _kernels.pinv_solve(Jc, ec, RCOND)
            if finite:
                return x
    return pinv_solve_reference(J, e)


def pinv_solve_reference(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    """:func:`pinv_solve` by numpy's pinv (the reference of the compiled kernel)."""
    return np.linalg.pinv(J, rcond=RCOND) @ e


def stacked_pinv_law(J: np.ndarray, e: np.ndarray, gain: float) -> np.ndarray:
    """qdot (n,) = -gain pinv(J) e for stacked rows J (m, n), e (m,)."""
    return -gain * pinv_solve(J, e)


def blockwise_pinv_law(blocks, gain: float) -> np.ndarray:
    """Mean of monocular laws: -gain/k sum_c pinv(J_c) e_c over [(J_c, e_c)], the blocks with
    rows (k of them). ValueError when no block has a row (no camera sees a marker)."""
    blocks = [(J, e) for J, e in blocks if len(e)]
    if not blocks:
        raise ValueError("blockwise_pinv_law: no block has a row (no camera sees a marker)")
    return -gain * np.mean([pinv_solve(J, e) for J, e in blocks], axis=0)


def euclidean_triangulate(P1, P2, m1, m2) -> np.ndarray:
    """(3, N) Euclidean points from calibrated cameras P1, P2 (3, 4) and pixels (2, N)."""
    X = cv2.triangulatePoints(
        np.asarray(P1, float), np.asarray(P2, float), np.asarray(m1, float), np.asarray(m2, float)
    )
    return X[:3] / X[3]


def euclidean_points_law(X, X_goal, Jv, gain: float) -> np.ndarray:
    """Servoing of 3D points: X, X_goal (3, K), Jv (K, 3, n) translational Jacobians."""
    e = (X - X_goal).T.ravel()
    return -gain * pinv_solve(Jv.reshape(-1, Jv.shape[-1]), e)


def rigid_registration(model_pts, measured) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) minimizing sum |R model_i + t - measured_i|^2 (Kabsch); (3, N) each."""
    a = np.asarray(model_pts, float)
    b = np.asarray(measured, float)
    ca, cb = a.mean(axis=1, keepdims=True), b.mean(axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd((b - cb) @ (a - ca).T)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return R, (cb - R @ ca).ravel()


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """theta * u (3,) of a rotation matrix (OpenCV's Rodrigues)."""
    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def pose_error(R, p, R_goal, p_goal) -> np.ndarray:
    """(6,) [theta u of R R_goal^T, p - p_goal], both in the world frame.

    ``p`` is a point of the tool (e.g. the face centre) so the rotation turns
    about it.
    """
    return np.concatenate([rotation_vector(R @ R_goal.T), np.asarray(p) - np.asarray(p_goal)])


def pbvs_law(error6, J_spatial, gain: float) -> np.ndarray:
    """Pose-based law: the tool's spatial velocity [w; v] = -gain error6.

    J_spatial: (6, n) Jacobian of [w; v] of the tool point whose error is given.
    """
    return -gain * pinv_solve(J_spatial, np.asarray(error6, float))
