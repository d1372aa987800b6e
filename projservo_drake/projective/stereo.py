"""Uncalibrated stereo: fundamental matrix, projective cameras, oriented triangulation.

Paper [1] and notes section 1. Only pixels enter here. The projective frame is fixed
once by canonical cameras ``P1 = [I | 0]``, ``P2 = [[e']_x F | e']`` and then conditioned
by a fixed data-normalizing homography; the Euclidean frame stays unknown.

Orientation: with ``P M = zeta m`` (``m = (u, v, 1)``), every triangulated point is
scaled so that ``zeta1 > 0``, and the overall sign of ``P2`` is chosen so that
``zeta2 > 0`` for most points. Then ``zeta = rho * depth`` with one sign of ``rho`` for
all points in front of the cameras, which the visibility tests of section 4.2 need.
"""

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64

if _jit.ENABLED:
    from projservo_drake.projective import _kernels


class ProjectiveError(ValueError):
    """Bad input to the projective reconstruction; the message names the cause."""


# Relative size of the 8th singular value of the normalized 8-point design matrix
# below which the data are rank deficient (coincident or exactly coplanar points).
_RANK_RTOL = 1e-8
# sigma_9 / sigma_8 above this: no single epipolar geometry explains the data
# markedly better than another. Measured on the synthetic rig: ~0.9 for noisy
# coplanar points, <= 0.5 for 16+ non-coplanar marker points at 1 px noise.
_AMBIGUITY_RATIO = 0.8


def _check_pixels(m1, m2, *, min_points: int = 8) -> tuple[np.ndarray, np.ndarray]:
    try:
        m1 = np.asarray(m1, dtype=float)
        m2 = np.asarray(m2, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ProjectiveError(f"pixels are not numeric arrays: {exc}") from exc
    if m1.ndim != 2 or m1.shape[0] != 2 or m1.shape != m2.shape:
        raise ProjectiveError(f"pixels must be two (2, N) arrays, got {m1.shape} and {m2.shape}")
    if not (np.isfinite(m1).all() and np.isfinite(m2).all()):
        raise ProjectiveError("pixels contain NaN or inf")
    if m1.shape[1] < min_points:
        raise ProjectiveError(f"need at least {min_points} correspondences, got {m1.shape[1]}")
    return m1, m2


def _hartley_normalizer(m) -> np.ndarray:
    """(3, 3) similarity taking pixels (2, N) to centroid 0, mean distance sqrt(2)."""
    c = m.mean(axis=1)
    d = np.sqrt(((m - c[:, None]) ** 2).sum(axis=0)).mean()
    s = np.sqrt(2.0) / d if d > 0 else 1.0
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def _homogeneous(m) -> np.ndarray:
    return np.vstack([m, np.ones((1, m.shape[1]))])


def _sampson(F, x1, x2) -> np.ndarray:
    """Sampson distances (N,) of homogeneous pixels x1, x2 (3, N) to F (pixels)."""
    l2 = F @ x1
    l1 = F.T @ x2
    num = (x2 * l2).sum(axis=0)
    den = np.sqrt(l2[0] ** 2 + l2[1] ** 2 + l1[0] ** 2 + l1[1] ** 2)
    return num / den


def _check_epipolar_rank(x1n, x2n) -> None:
    """Raise ProjectiveError if normalized points cannot determine F."""
    A = np.einsum("in,jn->nij", x2n, x1n).reshape(-1, 9)
    s = np.linalg.svd(A, compute_uv=False)
    if s.shape[0] < 9 or s[7] <= _RANK_RTOL * s[0]:
        raise ProjectiveError(
            "degenerate correspondences: the epipolar constraint is rank deficient "
            "(coincident or coplanar points?)"
        )
    if s[8] > _AMBIGUITY_RATIO * s[7]:
        raise ProjectiveError(
            "degenerate correspondences: F is not determined "
            f"(sigma9/sigma8 = {s[8] / s[7]:.2f}; points nearly coplanar or too noisy)"
        )


def _refine_fundamental(Fn, x1n, x2n, T1, T2) -> np.ndarray:
    """Minimize the pixel Sampson error over rank-2 F (orthonormal representation).

    Fn is in normalized coordinates; F = U diag(1, s, 0) V^T with U, V rotations,
    7 parameters, so the rank-2 constraint holds exactly throughout.
    """
    U, S, Vt = np.linalg.svd(Fn)
    # The third singular vectors multiply 0: flipping them makes U, V proper rotations.
    if np.linalg.det(U) < 0:
        U[:, 2] *= -1
    if np.linalg.det(Vt) < 0:
        Vt[2] *= -1
    x1 = np.linalg.solve(T1, x1n)
    x2 = np.linalg.solve(T2, x2n)

    def build(p):
        Ru = U @ Rotation.from_rotvec(p[:3]).as_matrix()
        Rv = Vt.T @ Rotation.from_rotvec(p[3:6]).as_matrix()
        return Ru @ np.diag([1.0, p[6], 0.0]) @ Rv.T

    def residual(p):
        return _sampson(T2.T @ build(p) @ T1, x1, x2)

    p0 = np.r_[np.zeros(6), S[1] / S[0]]
    sol = least_squares(residual, p0, method="lm", x_scale="jac")
    return T2.T @ build(sol.x) @ T1


def _fundamental_with_inliers(m1, m2) -> tuple[np.ndarray, np.ndarray]:
    m1, m2 = _check_pixels(m1, m2)
    T1, T2 = _hartley_normalizer(m1), _hartley_normalizer(m2)
    x1n, x2n = T1 @ _homogeneous(m1), T2 @ _homogeneous(m2)
    _check_epipolar_rank(x1n, x2n)
    # LMedS needs no pixel threshold, which we could not know here.
    F0, mask = cv2.findFundamentalMat(
        np.ascontiguousarray(m1.T), np.ascontiguousarray(m2.T), cv2.FM_LMEDS, 0.99
    )
    if F0 is None or F0.shape != (3, 3):
        raise ProjectiveError("OpenCV found no fundamental matrix for these correspondences")
    inliers = mask.ravel().astype(bool)
    if inliers.sum() < 8:
        raise ProjectiveError(f"only {inliers.sum()} inliers to the fundamental matrix (< 8)")
    Fn0 = np.linalg.inv(T2).T @ F0 @ np.linalg.inv(T1)
    F = _refine_fundamental(Fn0, x1n[:, inliers], x2n[:, inliers], T1, T2)
    # LMedS rejects the Gaussian tail too; re-select inliers at 3.5 robust sigmas of
    # the refined fit and refit once if that changed the set.
    r = np.abs(_sampson(F, _homogeneous(m1), _homogeneous(m2)))
    reselected = r <= max(3.5 * 1.4826 * np.median(r), 1e-6)
    if reselected.sum() >= 8 and (reselected != inliers).any():
        inliers = reselected
        Fn = np.linalg.inv(T2).T @ F @ np.linalg.inv(T1)
        F = _refine_fundamental(Fn, x1n[:, inliers], x2n[:, inliers], T1, T2)
    return F / np.linalg.norm(F), inliers


def estimate_fundamental(m1, m2) -> np.ndarray:
    """Fundamental matrix F (3, 3), unit Frobenius norm, with x2^T F x1 = 0.

    m1, m2: (2, N) pixels of the same N >= 8 points in cameras 1 and 2.
    OpenCV LMedS for robustness, then the pixel Sampson error minimized over rank-2
    matrices on the inliers. Raises ProjectiveError for fewer than 8 points,
    non-finite pixels, mismatched shapes or degenerate (e.g. coplanar) data.
    """
    return _fundamental_with_inliers(m1, m2)[0]


def _skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def canonical_cameras(F) -> tuple[np.ndarray, np.ndarray]:
    """Canonical projective cameras of F [1]: P1 = [I | 0], P2 = [[e']_x F | e'], (3, 4) each.

    e' (unit) spans the left kernel of F (F^T e' = 0), the epipole in image 2.
    """
    F = np.asarray(F, float)
    e2 = np.linalg.svd(F)[0][:, 2]
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([_skew(e2) @ F, e2[:, None]])
    return P1, P2


def _dlt_rows(P, m) -> np.ndarray:
    """(N, 2, 4) rows u p3 - p1, v p3 - p2 of the triangulation DLT for one camera."""
    return m.T[:, :, None] * P[2][None, None, :] - P[None, :2, :]


def _triangulate_svd(P1, P2, m1, m2, iterations: int) -> np.ndarray:
    """Reference triangulation of finite pixels (2, K): batched SVD of the (K, 4, 4) systems.

    Used when the inverse-iteration solver of :func:`triangulate` cannot be (a numerically
    singular system, an overflow): slower, same result.
    """
    R1 = _dlt_rows(P1, m1)
    R2 = _dlt_rows(P2, m2)
    w1 = 1.0 / np.linalg.norm(R1, axis=(1, 2))
    w2 = 1.0 / np.linalg.norm(R2, axis=(1, 2))
    for it in range(iterations + 1):
        A = np.concatenate([R1 * w1[:, None, None], R2 * w2[:, None, None]], axis=1)
        X = np.linalg.svd(A)[2][:, 3, :]  # (K, 4), unit norm
        if it < iterations:
            w1 = 1.0 / np.maximum(np.abs(X @ P1[2]), 1e-12)
            w2 = 1.0 / np.maximum(np.abs(X @ P2[2]), 1e-12)
    X *= np.where(X @ P1[2] < 0.0, -1.0, 1.0)[:, None]
    return X.T


class _DLTConstants:
    """Rows of a camera pair that every DLT system uses: fixed per rig, so computed once."""

    __slots__ = ("C3", "C12", "C3T", "S")

    def __init__(self, P1: np.ndarray, P2: np.ndarray):
        Pc = np.concatenate((P1, P2))
        self.C3 = Pc[[2, 2, 5, 5]]  # (4, 4): the third row of each DLT row's camera
        self.C12 = Pc[[0, 1, 3, 4]]  # (4, 4): p1, p2 of camera 1, then of camera 2
        self.C3T = np.ascontiguousarray(self.C3.T)
        # Squared row norms (K, 4) @ S = the squared norm of each row's camera block.
        self.S = np.kron(np.eye(2), np.ones((2, 2)))


# Inverse iteration (below) raises G^-1 to the power 2**_SQUARINGS and is accepted when
# λ4/λ3 <= _MAX_EIGEN_RATIO on the first system: 0.55**64 ~ 2e-17 of the start's error is
# left. On the synthetic rig at 0.5 px some markers have λ4/λ3 ~ 0.45 (depth is weakly
# observed); beyond the bound (several px of noise) the SVD does it.
_SQUARINGS = 6
_MAX_EIGEN_RATIO = 0.55


def _triangulate_inverse(c: _DLTConstants, x: np.ndarray, iterations: int) -> np.ndarray | None:
    """The DLT of :func:`triangulate` on finite pixels x = [m1; m2] (4, K): X (K, 4), or None.

    The system of a point is square: A = [R1; R2] (4, 4), rows scaled by w = (w1, w1, w2, w2),
    and its smallest right singular vector is the dominant eigenvector of
    ``G^-1 = (A^T W² A)^-1 = A^-1 W^-2 A^-T``. So A is inverted once (batched LU) for all the
    reweightings, and each solve is inverse iteration with ``G^-1`` raised to the 64th power
    by squaring, applied to the previous solution (the first time: to the column of ``G^-1``
    with the largest diagonal). Each power divides the error by ``λ3/λ4``, a ratio bounded by
    ``(tr G^-1 - μ) / μ`` with μ the Rayleigh quotient of any vector. None when that bound is
    above _MAX_EIGEN_RATIO after the first solve, A is singular to working precision or
    anything overflows: the caller falls back to the SVD.
    """
    K = x.shape[1]
    A = x.T[:, :, None] * c.C3 - c.C12  # (K, 4, 4): u p3 - p1, v p3 - p2 per camera
    d = (np.einsum("kij,kij->ki", A, A) @ c.S)[:, None, :]  # (K, 1, 4): w^-2 = |R_c|²
    try:
        Ai = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return None
    AiT = Ai.transpose(0, 2, 1)
    cn = np.einsum("kij,kij->kj", Ai, Ai)[:, :, None]  # (K, 4, 1): tr G^-1 = d @ cn
    X = None
    for it in range(iterations + 1):
        d /= d @ cn  # tr G^-1 = 1: eigenvalues in (0, 1], no overflow in the powers
        Gi = (Ai * d) @ AiT  # (K, 4, 4): A^-1 W^-2 A^-T
        if X is None:
            X = Gi[np.arange(K), Gi.reshape(K, 16)[:, ::5].argmax(axis=1)][:, None, :]
        G = Gi
        for _ in range(_SQUARINGS):
            G = G @ G
        X = X @ G
        X /= np.sqrt(X @ X.transpose(0, 2, 1))
        if it == 0:
            # (1 - μ) / μ >= λ4/λ3 for the unit X, whatever its accuracy.
            mu = (X @ Gi) @ X.transpose(0, 2, 1)
            if not (1.0 - mu <= _MAX_EIGEN_RATIO * mu).all():  # also on NaN
                return None
        zeta = X @ c.C3T  # (K, 1, 4): (zeta1, zeta1, zeta2, zeta2) of the unit X
        if it < iterations:
            d = np.maximum(zeta * zeta, 1e-24)  # w^-2 with w = 1 / max(|zeta|, 1e-12)
    X = X[:, 0, :]
    X *= np.where(zeta[:, 0, :1] < 0.0, -1.0, 1.0)  # oriented: zeta1 > 0
    return X if np.isfinite(X).all() else None


def _triangulate(c: _DLTConstants, P1, P2, m1, m2, iterations: int) -> np.ndarray:
    m1 = np.asarray(m1, float)
    m2 = np.asarray(m2, float)
    if m1.ndim != 2 or m1.shape[0] != 2 or m1.shape != m2.shape:
        raise ProjectiveError(f"pixels must be two (2, N) arrays, got {m1.shape} and {m2.shape}")
    x = np.concatenate((m1, m2))
    ok = np.isfinite(x).all(axis=0)
    if ok.all():
        if ok.size == 0:
            return np.empty((4, 0))
        X = _triangulate_inverse(c, x, iterations)
        return X.T if X is not None else _triangulate_svd(P1, P2, m1, m2, iterations)
    M = np.full((4, m1.shape[1]), np.nan)
    if ok.any():
        X = _triangulate_inverse(c, x[:, ok], iterations)
        M[:, ok] = (
            X.T if X is not None else _triangulate_svd(P1, P2, m1[:, ok], m2[:, ok], iterations)
        )
    return M


def triangulate(P1, P2, m1, m2, *, iterations: int = 2) -> np.ndarray:
    """Oriented points M (4, N), unit norm, zeta1 = (P1 M)_3 > 0.

    P1, P2: (3, 4) cameras; m1, m2: (2, N) pixels. Linear DLT (smallest singular
    vector of the 4x4 system per point), with each camera's rows first normalized
    and then reweighted ``iterations`` times by 1/|zeta| so that the algebraic
    residuals become pixel residuals (iterative linear triangulation); each point is
    solved on its own, so the result does not depend on how the pixels are batched.
    Columns with non-finite pixels come back NaN.

    The singular vectors come from one batched inversion of the 4x4 systems and inverse
    iteration (equal to a batched SVD to rounding), with the SVD as fallback for numerically
    singular or very noisy systems.
    """
    P1 = np.asarray(P1, float)
    P2 = np.asarray(P2, float)
    return _triangulate(_DLTConstants(P1, P2), P1, P2, m1, m2, iterations)


def triangulate_linear(P1, P2, m1, m2) -> tuple[np.ndarray, np.ndarray]:
    """One-pass linear triangulation for the control loop: (M (4, N), residual (N,)).

    P1, P2: (3, 4) cameras; m1, m2: (2, N) finite pixels. M: oriented (zeta1 > 0), unit
    columns, the DLT (the smallest singular vector of each point's 4 x 4 system, without
    reweighting, as OpenCV's ``triangulatePoints``). residual: the larger reprojection miss of
    the two cameras, pixels. On this project's rigs, whose conditioned cameras have commensurate
    DLT rows and depth ratios zeta1 / zeta2 within a few per cent across the tool, it is as
    accurate as :func:`triangulate`'s reweighted passes (tests/projective/test_fast_paths.py
    bounds the difference) at a fraction of the cost. Compiled kernel unless ``PROJSERVO_JIT=0``
    (projective/_jit.py); :func:`triangulate_linear_reference` is the OpenCV version.
    """
    if _jit.ENABLED:
        P1, P2, m1, m2 = _c64(P1), _c64(P2), _c64(m1), _c64(m2)
        if m1.ndim == 2:
            N = m1.shape[1]
            out = _kernels.triangulate(P1, P2, m1, m2, _NO_VALID, 0.0, 0.0, False)
            if out.shape[0]:
                return out[: 4 * N].reshape(4, N), out[4 * N : 5 * N]
    return triangulate_linear_reference(P1, P2, m1, m2)


_NO_VALID = np.zeros(0, bool)

#: Outlier gates that are tests against the pixel noise use this many standard deviations: with
#: Gaussian noise of sigma px on each pixel coordinate, a reprojection miss (a 2-vector, at most
#: the pixel's own noise) exceeds k sigma with probability at most exp(-k² / 2) (the chi-square
#: bound with 2 degrees of freedom): 1.5e-8 for k = 6, the false-rejection rate of the fixed
#: 3 px gate at the 0.5 px design noise, kept at any noise.
NOISE_SIGMAS = 6.0


def noise_gate_px(floor_px: float, noise_px: float) -> float:
    """An outlier gate (px) that is never tighter than the noise: ``max(floor_px, k noise_px)``.

    floor_px: the fixed gate (model error, detection bias: what is left at zero noise);
    noise_px: the pixel noise's standard deviation per coordinate; k = :data:`NOISE_SIGMAS`.
    """
    return max(float(floor_px), NOISE_SIGMAS * max(float(noise_px), 0.0))


def _stereo_arrays(P1, P2, m1, m2, valid=None):
    """(P1, P2, m1, m2) as float arrays, or ProjectiveError naming the argument of a wrong shape
    (the references' check; the kernels refuse such shapes by returning nothing, so a bad call
    ends here on both paths)."""
    P1, P2, m1, m2 = (np.asarray(x, float) for x in (P1, P2, m1, m2))
    for name, P in (("P1", P1), ("P2", P2)):
        if P.shape != (3, 4):
            raise ProjectiveError(f"{name}: a camera must be (3, 4), got shape {P.shape}")
    for name, m in (("m1", m1), ("m2", m2)):
        if m.ndim != 2 or m.shape[0] != 2:
            raise ProjectiveError(f"{name}: pixels must be (2, N), got shape {m.shape}")
    if m1.shape != m2.shape:
        raise ProjectiveError(f"m1, m2: the same N markers expected, got {m1.shape} and {m2.shape}")
    if valid is not None and np.shape(valid) != (m1.shape[1],):
        raise ProjectiveError(f"valid: ({m1.shape[1]},) expected, got shape {np.shape(valid)}")
    return P1, P2, m1, m2


def triangulate_linear_reference(P1, P2, m1, m2) -> tuple[np.ndarray, np.ndarray]:
    """:func:`triangulate_linear` by OpenCV's ``triangulatePoints`` and numpy (the reference)."""
    return _triangulate_dlt(*_stereo_arrays(P1, P2, m1, m2))


def _triangulate_dlt(P1, P2, m1, m2) -> tuple[np.ndarray, np.ndarray]:
    """:func:`triangulate_linear_reference` of arrays already checked."""
    X = cv2.triangulatePoints(P1, P2, m1, m2)
    x = np.concatenate((P1, P2)) @ X  # (6, N)
    X *= np.copysign(1.0 / np.sqrt(np.einsum("ik,ik->k", X, X)), x[2])
    x = x.reshape(2, 3, -1)
    e = x[:, :2] / x[:, 2:] - np.stack((m1, m2))
    return X, np.sqrt((e * e).sum(axis=1).max(axis=0))


def reconstruct_points(
    P1, P2, m1, m2, valid, t_capture: float, max_reprojection_px: float
) -> np.ndarray:
    """The points vector ``[M (4 N, marker-major), valid (N), t_capture]`` of one stereo view.

    P1, P2: (3, 4) cameras; m1, m2: (2, N) pixels; valid: (N,) bool, the markers seen by both
    cameras. Each valid marker with finite pixels is triangulated (:func:`triangulate_linear`)
    and kept if its reprojection residual is <= ``max_reprojection_px`` (outlier rejection);
    the others are NaN with valid 0. The layout is observations.pack_points'. One compiled
    kernel unless ``PROJSERVO_JIT=0``; :func:`reconstruct_points_reference` in numpy.
    """
    if _jit.ENABLED:
        v = _jit.mask(valid)
        t, px = float(t_capture), float(max_reprojection_px)
        try:  # float64 arrays (the kernel checks the shapes)
            out = _kernels.triangulate(P1, P2, m1, m2, v, px, t, True)
        except _kernels.TypingError:  # not arrays: the reference takes them
            out = None
        if out is not None and out.shape[0]:
            return out
    return reconstruct_points_reference(P1, P2, m1, m2, valid, t_capture, max_reprojection_px)


def reconstruct_points_reference(
    P1, P2, m1, m2, valid, t_capture: float, max_reprojection_px: float
) -> np.ndarray:
    """:func:`reconstruct_points` in numpy and OpenCV (systems/reconstruction.reconstruct's)."""
    P1, P2, m1, m2 = _stereo_arrays(P1, P2, m1, m2, valid)
    N = m1.shape[1]
    out = np.full(5 * N + 1, np.nan)
    out[5 * N] = t_capture
    m = np.concatenate((m1, m2))  # (4, N)
    k = np.flatnonzero(np.asarray(valid, bool) & np.isfinite(m).all(axis=0))
    ok = np.zeros(N, bool)
    if k.shape[0]:
        M, residual = _triangulate_dlt(P1, P2, m[:2, k], m[2:, k])
        keep = residual <= max_reprojection_px  # also drops non-finite points
        k = k[keep]
        out[: 4 * N].reshape(N, 4)[k] = M.T[keep]
        ok[k] = True
    out[4 * N : 5 * N] = ok
    return out


def project(P, M) -> np.ndarray:
    """Pixels (2, N) of points M (4, N) (or (2,) of a point (4,)) through camera P (3, 4)."""
    x = np.asarray(P, float) @ np.asarray(M, float)
    return x[:2] / x[2]


def optical_centre(P) -> np.ndarray:
    """Optical centre O (4,), unit norm: the kernel of P (3, 4).

    Sign: O[3] > 0; if O is at infinity of the chart (|O[3]| ~ 0), its largest
    component is made positive, so the choice is deterministic for a fixed P.
    """
    O = np.linalg.svd(np.asarray(P, float))[2][3]
    pivot = O[3] if abs(O[3]) > 1e-9 else O[np.argmax(np.abs(O))]
    return O if pivot > 0 else -O


@dataclass(eq=False)
class ProjectiveStereo:
    """A calibrated-in-projective-space stereo rig.

    P1, P2: (3, 4) cameras in the conditioned projective frame (sign of P2 fixed
    so that zeta2 > 0 for most reconstructed points); F: (3, 3) fundamental matrix
    (pixels, x2^T F x1 = 0).
    """

    P1: np.ndarray
    P2: np.ndarray
    F: np.ndarray

    def __post_init__(self):
        self.P1 = np.array(self.P1, dtype=float)
        self.P2 = np.array(self.P2, dtype=float)
        self.F = np.array(self.F, dtype=float)

    def triangulate(self, m1, m2) -> np.ndarray:
        """Oriented points (4, N) from pixels m1, m2 (2, N); see :func:`triangulate`."""
        # The DLT rows of the cameras, cached for the control loop (kept with the arrays they
        # come from: assigning new cameras invalidates them).
        cache = self.__dict__.get("_dlt")
        if cache is None or cache[0] is not self.P1 or cache[1] is not self.P2:
            cache = (self.P1, self.P2, _DLTConstants(self.P1, self.P2))
            self.__dict__["_dlt"] = cache
        return _triangulate(cache[2], self.P1, self.P2, m1, m2, 2)

    def triangulate_linear(self, m1, m2) -> tuple[np.ndarray, np.ndarray]:
        """(M (4, N), reprojection residual (N,) px) of finite pixels; see
        :func:`triangulate_linear`."""
        return triangulate_linear(self.P1, self.P2, m1, m2)

    def project(self, M) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (m1, m2), each (2, N), of points M (4, N)."""
        return project(self.P1, M), project(self.P2, M)

    def optical_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(O1, O2), each (4,): optical centres in the projective frame."""
        return optical_centre(self.P1), optical_centre(self.P2)

    def to_dict(self) -> dict:
        """Plain-Python form (nested lists) for YAML/JSON."""
        return {"P1": self.P1.tolist(), "P2": self.P2.tolist(), "F": self.F.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "ProjectiveStereo":
        """Inverse of :meth:`to_dict`."""
        return cls(P1=d["P1"], P2=d["P2"], F=d["F"])


def conditioning_homography(M_canonical) -> np.ndarray:
    """Fixed data-normalizing homography T (4, 4), det > 0, for canonical-frame points.

    M_canonical: (4, N) oriented points of the canonical frame (P1 = [I | 0]), so
    M[2] = zeta1 > 0. The new plane at infinity is zeta1 + delta w = 0: camera 1's
    principal plane tilted just enough (delta small) to leave camera 1 finite, so
    every point in front of camera 1 gets a positive last coordinate and finite
    affine coordinates. These are then whitened: centroid to the origin, unit
    covariance. Raises ProjectiveError if the points span less than 3D.
    """
    M = np.asarray(M_canonical, float)
    r = M[3] / M[2]
    rmax = np.abs(r).max()
    delta = 0.25 / rmax if rmax > 0 else 1.0  # keeps zeta1 + delta w in [0.75, 1.25] zeta1
    T0 = np.array(
        [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 1.0, delta]]
    )
    X = T0 @ M
    X = X[:3] / X[3]
    mu = X.mean(axis=1)
    lam, U = np.linalg.eigh(np.cov(X))
    if lam[0] <= 1e-12 * lam[-1]:
        raise ProjectiveError("reconstructed points span less than 3D (coplanar?)")
    W = U @ np.diag(lam**-0.5) @ U.T
    T1 = np.eye(4)
    T1[:3, :3] = W
    T1[:3, 3] = -W @ mu
    return T1 @ T0


def build_stereo(m1, m2) -> ProjectiveStereo:
    """Projective stereo rig from correspondences m1, m2 (2, N), N >= 8.

    F (robust + refined), canonical cameras, conditioning of the frame on the
    inlier points (:func:`conditioning_homography`), then the sign of P2 fixed so
    that zeta2 > 0 for the majority of points. Raises ProjectiveError on bad input.
    """
    m1, m2 = _check_pixels(m1, m2)
    F, inliers = _fundamental_with_inliers(m1, m2)
    P1c, P2c = canonical_cameras(F)
    Mc = triangulate(P1c, P2c, m1[:, inliers], m2[:, inliers])
    T = conditioning_homography(Mc)
    Tinv = np.linalg.inv(T)
    P1 = P1c @ Tinv
    P2 = P2c @ Tinv
    P1 /= np.linalg.norm(P1)
    P2 /= np.linalg.norm(P2)
    # zeta1 is frame-invariant (P1 T^-1 T M = P1 M), so T M stays oriented.
    zeta2 = P2[2] @ (T @ Mc)
    if np.count_nonzero(zeta2 > 0) < 0.5 * zeta2.size:
        P2 = -P2
    return ProjectiveStereo(P1=P1, P2=P2, F=F)
