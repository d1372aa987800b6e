"""Projective self-calibration of the arm's kinematics from trial joint motions.

Paper [7]-[10] and notes section 3: from the home configuration ``q_home`` each
joint is moved alone by known trial angles (encoder values, both signs); the
stereo pixels of the tool markers before and after give the joint operators
``Ĥ_j`` (4, 4) of the projective forward kinematics in the conditioned
projective frame of the uncalibrated stereo rig. Nothing Euclidean is used:
pixels and encoder angles only.

Pipeline (:func:`identify_arm`):

1. Input checks (each raises :class:`ProjectiveError` naming the cause): NaN
   pixels marked valid, fewer than 6 markers seen by both cameras at home, a
   degenerate fundamental matrix, coplanar markers, a joint whose trial
   motions do not move the tool.
2. ``F`` from all correspondences of all views, canonical cameras and frame
   conditioning (``stereo.build_stereo``); a pixel noise estimate from the
   Sampson residuals.
3. Oriented triangulation of every view in that frame.
4. A start for the bundle adjustment, from the data alone. Primary start: the
   conditioned frame, whitened, taken as if it were Euclidean (``G = I``);
   every trial motion is fitted there as a rigid motion (Kabsch), giving each
   joint's axis direction (angle-weighted mean rotation vector) and axis point
   (least squares of ``t = (I - R) c``). ``build_stereo`` puts the plane at
   infinity next to camera 1's principal plane and whitens the data, so over a
   small workspace seen from afar the remaining projective distortion is
   moderate and the bundle adjustment converges from here (measured: ~10 px
   initial RMS, a dozen iterations, noise 0-1 px). Fallback start (used only
   if the first does not fit to within the noise): the classical linear route,
   a per-trial 4D DLT ``H_t`` (``det = 1``, ``trace > 0``),
   ``Ĥ_t = rotation_log(H_t, δ_t)`` [9], the ``sin² δ``-weighted least-squares
   mean per joint, projected onto the spectrum ``{i, -i, 0, 0}``, and the
   upgrade of :func:`upgrade_from_operators` (plane at infinity = common left
   kernel of the ``Ĥ_j``; absolute conic from ``B_j Ω + Ω B_j^T = 0``). That
   route is exact without noise but, on the project's 15 cm tool, its
   operators are 30-200 % wrong at 0.3 px, which is why it is not the first.
5. Bundle adjustment (``_ba.ArmBundle``) of the upgrade ``G``, the Euclidean
   twists (unit direction and axis point per joint), the markers in the G
   frame and, in a second stage, the second camera, over the reprojection
   error of every pixel of every view in both images. The result,
   ``Ĥ_j = G^-1 T̂_j G``, is exactly a unit rotation operator [7].

``G`` is a by-product (an estimate of the projective-to-Euclidean upgrade up to
a similarity); it is kept only as a diagnostic, the projective model does not
need it.
"""

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from projservo_drake.projective import _ba
from projservo_drake.projective.kinematics import ProjectiveKinematics
from projservo_drake.projective.lie import project_rotation, rotation_log
from projservo_drake.projective.stereo import ProjectiveError, ProjectiveStereo, build_stereo

#: Trial angles (degrees) per joint of a 6R arm with a spherical wrist, both
#: signs. The wrist joints swing the small tool about nearby axes, so they need
#: larger angles for the same pixel lever; with these, the synthetic world
#: reaches ~1 % operator error at 0.3 px (benchmarks/identification.py).
RECOMMENDED_TRIAL_ANGLES_DEG = (
    (-30.0, -15.0, 15.0, 30.0),
    (-30.0, -15.0, 15.0, 30.0),
    (-30.0, -15.0, 15.0, 30.0),
    (-40.0, -20.0, 20.0, 40.0),
    (-40.0, -20.0, 20.0, 40.0),
    (-60.0, -30.0, 30.0, 60.0),
)
#: Minimum number of markers seen by both cameras at home (a 4D homography
#: needs 5 in general position; one more leaves redundancy against noise).
MIN_MARKERS = 6
#: Coplanarity / single-homography test: the pooled plane-homography residual
#: (Sampson, squared) over its expectation under pure noise. Measured on the
#: synthetic rig: 0.5-1.3 for the 6 face markers alone, >= 3 for the project's
#: tool at 1 px noise, ~1.4 at 2 px (from about 1.5 px on, the 2 off-face
#: markers no longer stand out of the noise in a single view and the tool is
#: refused as coplanar), thousands at low noise.
PLANARITY_RATIO = 1.5
#: A joint "does not move the tool" when the largest RMS pixel displacement of
#: its trials from home is below this many noise levels (no motion gives ~1.4).
MOTION_NOISE_FACTOR = 4.0
#: The bundle adjustment "fits" when its RMS residual is below this many noise
#: levels (a correct model leaves about 1); otherwise the next start is tried.
FIT_NOISE_FACTOR = 1.5
#: Floor of the pixel noise estimate, so that the tests above stay meaningful
#: for noise-free data.
NOISE_FLOOR_PX = 1e-3


@dataclass(frozen=True)
class HomeObservation:
    """Stereo pixels of the tool markers at the home configuration.

    m1, m2: (2, N) pixels of camera 1 and 2; valid1, valid2: (N,) bool.
    (Any object with these attributes, e.g. ``observations.StereoObservation``,
    is accepted too.)
    """

    m1: np.ndarray
    m2: np.ndarray
    valid1: np.ndarray
    valid2: np.ndarray


@dataclass(frozen=True)
class TrialObservation:
    """Stereo pixels after moving joint ``joint`` alone by ``angle`` from home.

    joint: index in 0..n-1; angle: trial angle δ (rad, encoder value, nonzero,
    ``|δ| < π``); m1, m2: (2, N) pixels; valid1, valid2: (N,) bool.
    """

    joint: int
    angle: float
    m1: np.ndarray
    m2: np.ndarray
    valid1: np.ndarray
    valid2: np.ndarray


@dataclass
class ProjectiveArmModel:
    """Identified projective arm model, all in one conditioned projective frame.

    stereo: cameras P1 (fixed by the frame), P2 (refined) and their F.
    kinematics: joint operators ``H_hat`` (n, 4, 4) [10] and ``q_home`` (n,).
    M_home: (4, N) oriented markers at home, ``M(q) = H̄(q) M_home``; NaN columns
        for markers that were not seen by both cameras at home (not modelled).
    trial_residuals_px: (T,) RMS reprojection error (px, both cameras) of each
        trial view after the bundle adjustment, in the order of the input trials.
    upgrade: (4, 4) diagnostic estimate ``G`` of the projective-to-Euclidean
        homography up to a similarity (``G Ĥ_j G^-1`` are Euclidean twists).
    summary: JSON-compatible dict of scalars (RMS, noise estimate, timings...).
    """

    stereo: ProjectiveStereo
    kinematics: ProjectiveKinematics
    M_home: np.ndarray
    trial_residuals_px: np.ndarray
    upgrade: np.ndarray
    summary: dict = field(default_factory=dict)

    @property
    def H_hat(self) -> np.ndarray:
        """(n, 4, 4) joint operators at home."""
        return self.kinematics.H_hat

    def predict_points(self, q) -> np.ndarray:
        """(4, N) markers at configuration ``q`` (n,): ``H̄(q) M_home``."""
        return self.kinematics.forward(np.asarray(q, float)) @ self.M_home

    def predict_pixels(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Predicted marker pixels (m1, m2), each (2, N), at configuration ``q``."""
        return self.stereo.project(self.predict_points(q))

    def save(self, path) -> None:
        """Write an ``.npz`` file at exactly ``path`` (float64 arrays, summary as JSON).

        Atomic: the arrays go to a temporary file in the same folder, flushed to disk,
        then renamed over ``path``, so a reader (another run using the model cache) sees
        the old file or the new one, never half of one. The round trip through
        :meth:`load` is exact.
        """
        import os
        import tempfile

        path = Path(path)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                self._savez(f)
                f.flush()
                os.fsync(f.fileno())
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            raise

    def _savez(self, f) -> None:
        np.savez(
            f,
            P1=self.stereo.P1,
            P2=self.stereo.P2,
            F=self.stereo.F,
            H_hat=self.kinematics.H_hat,
            q_home=self.kinematics.q_home,
            M_home=self.M_home,
            trial_residuals_px=self.trial_residuals_px,
            upgrade=self.upgrade,
            summary=np.array(json.dumps(self.summary)),
        )

    @classmethod
    def load(cls, path) -> "ProjectiveArmModel":
        """Inverse of :meth:`save`, checking the file first.

        Raises ValueError saying what is wrong (a folder, an empty file, not an ``.npz``
        archive, a truncated or damaged one, a missing array, an array of the wrong
        shape or type, NaN or inf where the model needs numbers, Python objects instead
        of arrays), OSError when the file cannot be read at all.
        """
        import zipfile

        path = Path(path)
        if path.is_dir():
            raise ValueError("is a folder, not a model file")
        with open(path, "rb") as f:
            head = f.read(4)
        if not head:
            raise ValueError("is empty (0 bytes), not a model file")
        if head != b"PK\x03\x04":
            raise ValueError("not an .npz model file (it is not a zip archive)")
        # name: (shape with None for any length, must be finite)
        spec = {
            "P1": ((3, 4), True),
            "P2": ((3, 4), True),
            "F": ((3, 3), True),
            "H_hat": ((None, 4, 4), True),
            "q_home": ((None,), True),
            "M_home": ((4, None), False),
            "trial_residuals_px": ((None,), False),
            "upgrade": ((4, 4), True),
        }
        try:
            z = np.load(path, allow_pickle=False)
        except (zipfile.BadZipFile, EOFError, ValueError, OSError) as e:
            raise ValueError(f"not a readable .npz archive, truncated or damaged ({e})") from None
        with z:
            missing = [k for k in (*spec, "summary") if k not in z.files]
            if missing:
                raise ValueError(f"not a projective arm model: no array {', '.join(missing)}")

            def read(k):
                try:
                    return z[k]
                except ValueError as e:
                    if "allow_pickle" in str(e):
                        raise ValueError(f"{k}: holds Python objects, not numbers") from None
                    raise ValueError(f"{k}: unreadable ({e}); the file is damaged") from None
                except Exception as e:  # zipfile, zlib, EOF: a damaged member
                    raise ValueError(
                        f"{k}: unreadable ({type(e).__name__}: {e}); the file is damaged"
                    ) from None

            a = {}
            for k, (shape, finite) in spec.items():
                x = read(k)
                if x.dtype.kind not in "fiu":
                    raise ValueError(f"{k}: holds {x.dtype} values, not numbers")
                if x.ndim != len(shape) or any(
                    want is not None and want != got for want, got in zip(shape, x.shape)
                ):
                    want = "(" + ", ".join("n" if d is None else str(d) for d in shape) + ")"
                    raise ValueError(f"{k}: shape {x.shape}, expected {want}")
                x = x.astype(float)
                if finite and not np.all(np.isfinite(x)):
                    raise ValueError(f"{k}: contains NaN or inf")
                a[k] = x
            n = a["H_hat"].shape[0]
            if n < 1 or a["q_home"].shape != (n,):
                raise ValueError(
                    f"q_home: shape {a['q_home'].shape} does not match H_hat's {n} joints"
                )
            for k in ("P1", "P2"):  # a camera matrix of rank 3 (0, or a copied row, is none)
                sv = np.linalg.svd(a[k], compute_uv=False)
                if not sv[2] > 1e-12 * sv[0]:
                    raise ValueError(f"{k}: not a camera matrix (rank below 3)")
            scale = np.abs(a["H_hat"]).max()
            if not scale < 1e12:  # (the identified operators are O(1) to O(1e3))
                raise ValueError(f"H_hat: entries up to {scale:.3g}, not joint operators")
            M = a["M_home"]
            seen = np.all(np.isfinite(M), axis=0)
            if not np.all(seen | np.all(np.isnan(M), axis=0)) or not seen.any():
                raise ValueError("M_home: each marker column must be all finite or all NaN")
            summary = read("summary")
            try:
                summary = json.loads(str(summary)) if summary.dtype.kind == "U" else None
            except ValueError:
                summary = None
            if not isinstance(summary, dict):
                raise ValueError("summary: not a JSON object")
        stereo = ProjectiveStereo(P1=a["P1"], P2=a["P2"], F=a["F"])
        kin = ProjectiveKinematics(H_hat=a["H_hat"], q_home=a["q_home"])
        return cls(
            stereo=stereo,
            kinematics=kin,
            M_home=a["M_home"],
            trial_residuals_px=a["trial_residuals_px"],
            upgrade=a["upgrade"],
            summary=summary,
        )


# ----------------------------------------------------------------------------------
# Small geometric helpers
# ----------------------------------------------------------------------------------
def _hom(m: np.ndarray) -> np.ndarray:
    return np.vstack([m, np.ones((1, m.shape[1]))])


def fundamental_from_cameras(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """F (3, 3), unit Frobenius norm, with ``m2^T F m1 = 0``: ``F = [e']x P2 P1^+``."""
    _, _, vt = np.linalg.svd(P1)
    e2 = P2 @ vt[-1]
    F = _ba.skew(e2) @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def _sampson_fundamental(F, m1, m2) -> np.ndarray:
    """(N,) Sampson distances (px) of correspondences to the epipolar geometry."""
    x1, x2 = _hom(m1), _hom(m2)
    Fx1, Ftx2 = F @ x1, F.T @ x2
    e = np.sum(x2 * Fx1, axis=0)
    d = Fx1[0] ** 2 + Fx1[1] ** 2 + Ftx2[0] ** 2 + Ftx2[1] ** 2
    return e / np.sqrt(d)


def _homography_sampson_sq(m1, m2) -> float:
    """Sum of squared Sampson errors (px²) of the best plane homography ``m2 ~ H m1``.

    A least-squares (normalized DLT) fit is close enough to the ML fit for a
    residual test. Returns the sum over points of ``e^T (J J^T)^-1 e``.
    """
    H, _ = cv2.findHomography(m1.T.astype(np.float64), m2.T.astype(np.float64), 0)
    if H is None:
        return 0.0
    x1 = _hom(m1)
    y = H @ x1
    u, v, s = y
    x2, y2 = m2
    # Two constraints per point: x2 * s - u = 0, y2 * s - v = 0.
    e = np.stack([x2 * s - u, y2 * s - v])  # (2, N)
    total = 0.0
    for i in range(m1.shape[1]):
        # Derivatives w.r.t. (x1, y1, x2, y2).
        J = np.array(
            [
                [x2[i] * H[2, 0] - H[0, 0], x2[i] * H[2, 1] - H[0, 1], s[i], 0.0],
                [y2[i] * H[2, 0] - H[1, 0], y2[i] * H[2, 1] - H[1, 1], 0.0, s[i]],
            ]
        )
        total += float(e[:, i] @ np.linalg.solve(J @ J.T, e[:, i]))
    return total


def dlt_homography_4d(M_a: np.ndarray, M_b: np.ndarray) -> np.ndarray:
    """4D DLT homography ``H`` (4, 4) with ``M_b ~ H M_a`` (paper [2]).

    M_a, M_b: (4, K) projective points, K >= 5, not coplanar. Hartley
    normalization of each set (finite points assumed: they are in front of the
    cameras), then the 6 bilinear constraints per pair, solved by SVD. Returned
    with ``det H = 1`` and ``trace H > 0`` (``H`` and ``-H`` have the same
    determinant; a rotation by less than π has a positive trace).
    """

    def normalizer(M):
        X = M[:3] / M[3]
        c = X.mean(axis=1)
        s = np.sqrt(3.0) / max(np.mean(np.linalg.norm(X - c[:, None], axis=0)), 1e-300)
        T = np.diag([s, s, s, 1.0])
        T[:3, 3] = -s * c
        return T

    Ta, Tb = normalizer(M_a), normalizer(M_b)
    A, B = Ta @ M_a, Tb @ M_b
    A /= np.linalg.norm(A, axis=0)
    B /= np.linalg.norm(B, axis=0)
    rows = []
    for k in range(4):
        for m in range(k + 1, 4):
            # b_k (H a)_m - b_m (H a)_k = 0
            R = np.zeros((A.shape[1], 16))
            R[:, 4 * m : 4 * m + 4] = B[k][:, None] * A.T
            R[:, 4 * k : 4 * k + 4] -= B[m][:, None] * A.T
            rows.append(R)
    _, _, vt = np.linalg.svd(np.vstack(rows))
    H = np.linalg.inv(Tb) @ vt[-1].reshape(4, 4) @ Ta
    H /= abs(np.linalg.det(H)) ** 0.25
    return H if np.trace(H) > 0 else -H


def upgrade_from_operators(H_hat: np.ndarray) -> np.ndarray:
    """Upgrade ``G`` (4, 4) = ``[[A, 0], [p^T, 1]]`` making ``G Ĥ_j G^-1`` Euclidean.

    H_hat: (n, 4, 4) rotation operators (eigenvalues ±i, 0, 0) in a projective
    frame whose origin ``e4`` is a finite point. The plane at infinity is their
    common left kernel; the absolute conic solves ``B_j Ω + Ω B_j^T = 0``
    (see the module docstring). Least squares over all joints; a noisy ``Ω``
    is projected onto the positive definite cone (eigenvalue floor 1e-6
    relative), so call it in a conditioned (e.g. whitened) frame: in the raw
    canonical frame the true ``Ω`` spans ~7 decades. Raises ProjectiveError
    when the axes are all parallel (``Ω`` undetermined).
    """
    ops = np.array([h / np.linalg.norm(h) for h in H_hat])
    u, _, _ = np.linalg.svd(np.hstack(list(ops)))
    pi_inf = u[:, -1]
    if abs(pi_inf[3]) < 1e-9 * np.linalg.norm(pi_inf):
        raise ProjectiveError("plane at infinity passes through the frame origin")
    p = pi_inf[:3] / pi_inf[3]
    G_A = np.eye(4)
    G_A[3, :3] = p
    G_A_inv = np.linalg.inv(G_A)
    rows = []
    iu = np.triu_indices(3)
    for h in ops:
        B = (G_A @ h @ G_A_inv)[:3, :3]
        # Coefficients of the 6 unknowns Ω[iu] in the symmetric B Ω + Ω B^T.
        coeffs = []
        for a, b in zip(*iu):
            E = np.zeros((3, 3))
            E[a, b] = E[b, a] = 1.0
            C = B @ E + E @ B.T
            coeffs.append(C[iu])
        rows.append(np.array(coeffs).T)
    _, s, vt = np.linalg.svd(np.vstack(rows))
    if s[-2] < 1e-6 * s[0]:
        raise ProjectiveError("joint axes are all parallel: the absolute conic is undetermined")
    Omega = np.zeros((3, 3))
    Omega[iu] = vt[-1]
    Omega = Omega + Omega.T - np.diag(np.diag(Omega))
    if np.trace(Omega) < 0:
        Omega = -Omega
    lam, V = np.linalg.eigh(Omega)
    lam = np.maximum(lam, 1e-6 * lam.max())
    Omega_inv = (V / lam) @ V.T
    A = np.linalg.cholesky(Omega_inv).T  # upper triangular, Ω^-1 = A^T A
    G = np.eye(4)
    G[:3, :3] = A / A[0, 0]
    G[3, :3] = p
    return G


def _whitening(M: np.ndarray) -> np.ndarray:
    """Affine ``W`` (4, 4) mapping finite points ``M`` (4, K) to zero mean, unit covariance."""
    X = M[:3] / M[3]
    mu = X.mean(axis=1)
    lam, V = np.linalg.eigh(np.cov(X))
    S = (V / np.sqrt(np.maximum(lam, 1e-12 * lam.max()))) @ V.T
    W = np.eye(4)
    W[:3, :3] = S
    W[:3, 3] = -S @ mu
    return W


def _linear_operators(M, both, joint, angle, n):
    """Per-joint linear operators (n, 4, 4) from per-trial 4D DLT and [9], and how many exist.

    ``Ĥ_j`` is the ``sin² δ``-weighted mean of ``rotation_log(H_t, δ_t)`` over the
    trials of joint j (the least-squares fit of ``H - H^-1 = 2 sin δ Ĥ``),
    projected onto the spectrum {i, -i, 0, 0}. Joints whose estimate has no
    complex eigenvalue pair (noise) are left as zeros and not counted.
    """
    num = np.zeros((n, 4, 4))
    den = np.zeros(n)
    for v in range(1, len(joint)):
        common = both[v] & both[0]
        if common.sum() < 5:
            continue
        try:
            H = dlt_homography_4d(M[0][:, common], M[v][:, common])
            H_t = rotation_log(H, angle[v])
        except np.linalg.LinAlgError:
            continue
        wt = np.sin(angle[v]) ** 2
        num[joint[v]] += wt * H_t
        den[joint[v]] += wt
    H_lin = np.zeros((n, 4, 4))
    count = 0
    for j in range(n):
        if den[j] > 0:
            try:
                H_lin[j] = project_rotation(num[j] / den[j])
                count += 1
            except ValueError:
                pass
    return H_lin, count


def _linear_upgrade(M, both, joint, angle, n, Wh):
    """Upgrade start (4, 4) in the whitened frame ``Wh`` from the linear operators, or None."""
    H_lin, count = _linear_operators(M, both, joint, angle, n)
    if count < n:
        return None
    Wh_inv = np.linalg.inv(Wh)
    try:
        return upgrade_from_operators(np.array([Wh @ h @ Wh_inv for h in H_lin]))
    except (ProjectiveError, np.linalg.LinAlgError):
        return None


def _gauge_fixed(G: np.ndarray) -> np.ndarray:
    """``S G`` in the form ``[[A, 0], [p^T, 1]]``, A upper triangular (S a similarity)."""
    G = G / G[3, 3]
    B = G[:3, :3] - np.outer(G[:3, 3], G[3, :3])  # translation removed: T(-t) G
    q, r = np.linalg.qr(B)
    r *= np.sign(np.diag(r))[:, None]
    out = np.eye(4)
    out[:3, :3] = r / abs(r[0, 0])
    out[3, :3] = G[3, :3]
    return out


def _euclidean_start(G, M, both, joint, angle, n):
    """Twists (w (n,3), c (n,3)) and home markers X0 (3,N) from an upgrade guess ``G``.

    The triangulated points of every view are mapped by ``G``; each trial's
    motion from home is fitted as a rigid motion (Kabsch), the joint direction is
    the angle-weighted mean of the fitted rotation vectors and the axis point the
    least-squares solution of ``t = (I - R) c``. Robust to a rough ``G``: only
    the last step (the bundle adjustment) has to be accurate.
    """
    XG = np.einsum("ab,vbn->van", G, M)
    X = XG[:, :3] / XG[:, 3:4]
    X0 = X[0]
    w = np.zeros((n, 3))
    rows = [[] for _ in range(n)]
    for v in range(1, len(joint)):
        k = both[v] & both[0]
        if k.sum() < 3:
            continue
        a, b = X0[:, k], X[v][:, k]
        ca, cb = a.mean(1, keepdims=True), b.mean(1, keepdims=True)
        U, _, Vt = np.linalg.svd((b - cb) @ (a - ca).T)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        t = (cb - R @ ca).ravel()
        rv = Rotation.from_matrix(R).as_rotvec()
        w[joint[v]] += angle[v] * rv
        rows[joint[v]].append((angle[v], t))
    c = np.zeros((n, 3))
    for j in range(n):
        nw = np.linalg.norm(w[j])
        w[j] = w[j] / nw if nw > 0 else np.array([0.0, 0.0, 1.0])
        if rows[j]:
            A = np.vstack(
                [np.eye(3) - Rotation.from_rotvec(w[j] * d).as_matrix() for d, _ in rows[j]]
            )
            c[j] = np.linalg.lstsq(A, np.concatenate([t for _, t in rows[j]]), rcond=None)[0]
    return w, c, X0


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")


# ----------------------------------------------------------------------------------
# Input checks
# ----------------------------------------------------------------------------------
def _as_views(home, trials, n_joints):
    """Stack home + trials into arrays (V, 2, N), (V, N); validate shapes and NaNs."""
    views = [home, *trials]
    names = ["home"] + [
        f"trial {k} (joint {t.joint}, angle {t.angle:+.4f})" for k, t in enumerate(trials)
    ]
    N = np.asarray(home.m1).shape[1] if np.ndim(home.m1) == 2 else -1
    m1, m2, v1, v2 = [], [], [], []
    for name, ob in zip(names, views):
        a, b = np.asarray(ob.m1, float), np.asarray(ob.m2, float)
        va, vb = np.asarray(ob.valid1, bool), np.asarray(ob.valid2, bool)
        if a.shape != (2, N) or b.shape != (2, N) or va.shape != (N,) or vb.shape != (N,):
            raise ProjectiveError(
                f"{name}: pixels must be (2, {N}) and masks ({N},), got {a.shape}, {b.shape}, "
                f"{va.shape}, {vb.shape}"
            )
        for cam, m, v in ((1, a, va), (2, b, vb)):
            bad = v & ~np.all(np.isfinite(m), axis=0)
            if np.any(bad):
                raise ProjectiveError(
                    f"{name}: NaN/inf pixels of camera {cam} marked valid (markers "
                    f"{np.flatnonzero(bad).tolist()})"
                )
        m1.append(a)
        m2.append(b)
        v1.append(va)
        v2.append(vb)
    for k, t in enumerate(trials):
        if not (0 <= int(t.joint) < n_joints):
            raise ProjectiveError(f"trial {k}: joint {t.joint} outside 0..{n_joints - 1}")
        if not (np.isfinite(t.angle) and 1e-6 < abs(t.angle) < np.pi - 1e-6):
            raise ProjectiveError(
                f"trial {k}: trial angle {t.angle!r} rad: |angle| must be in (1e-6, π - 1e-6)"
            )
    return np.array(m1), np.array(m2), np.array(v1), np.array(v2)


# ----------------------------------------------------------------------------------
# Identification
# ----------------------------------------------------------------------------------
def identify_arm(
    *,
    home,
    trials,
    q_home,
    refine_cameras: bool = True,
    max_nfev: int = 100,
    starts: tuple = ("conditioned", "linear"),
) -> ProjectiveArmModel:
    """Identify the projective kinematics from trial joint motions.

    home: :class:`HomeObservation` (or any object with ``m1, m2, valid1,
        valid2``) at ``q_home``.
    trials: sequence of :class:`TrialObservation`; every joint 0..n-1 needs at
        least one trial (several angles of both signs are better).
    q_home: (n,) home configuration (rad).
    refine_cameras: refine ``P2`` in the bundle adjustment (the 7 dof of F).
    max_nfev: function-evaluation budget of each bundle-adjustment stage.
    starts: bundle-adjustment starts to try in order until one fits to within
        ``FIT_NOISE_FACTOR`` noise levels (module docstring, step 4); the best
        fit is kept otherwise.

    Returns a :class:`ProjectiveArmModel`. Raises :class:`ProjectiveError` for
    bad input (see the module docstring).
    """
    t_start = time.perf_counter()
    q_home = np.asarray(q_home, float).ravel()
    n = len(q_home)
    trials = list(trials)
    m1, m2, v1, v2 = _as_views(home, trials, n)
    V, _, N = m1.shape
    joint = np.array([-1] + [int(t.joint) for t in trials])
    angle = np.array([0.0] + [float(t.angle) for t in trials])
    missing = sorted(set(range(n)) - set(joint[1:].tolist()))
    if missing:
        raise ProjectiveError(f"no trial motion for joint(s) {missing}")

    both = v1 & v2
    used = both[0]
    if used.sum() < MIN_MARKERS:
        raise ProjectiveError(
            f"too few markers: {int(used.sum())} seen by both cameras at home, need {MIN_MARKERS}"
        )
    # Markers not seen at home are left out of the model altogether.
    m1, m2, v1, v2, both = m1[..., used], m2[..., used], v1[:, used], v2[:, used], both[:, used]
    Nu = int(used.sum())

    # -- 1. epipolar geometry and noise level ----------------------------------------
    c1 = np.hstack([m1[v][:, both[v]] for v in range(V)])
    c2 = np.hstack([m2[v][:, both[v]] for v in range(V)])
    try:
        stereo = build_stereo(c1, c2)
    except ProjectiveError as exc:
        raise ProjectiveError(f"degenerate fundamental matrix: {exc}") from exc
    except cv2.error as exc:
        raise ProjectiveError(f"degenerate fundamental matrix: OpenCV failed ({exc})") from exc
    sampson = _sampson_fundamental(stereo.F, c1, c2)
    n_corr = c1.shape[1]
    sigma = max(np.sqrt(np.sum(sampson**2) / max(n_corr - 7, 1)), NOISE_FLOOR_PX)
    # A single plane homography explaining all correspondences leaves F undetermined
    # (planar scene, or cameras sharing a centre).
    ratio_all = _homography_sampson_sq(c1, c2) / (sigma**2 * (2 * n_corr - 8))
    if ratio_all < PLANARITY_RATIO:
        raise ProjectiveError(
            "degenerate fundamental matrix: one plane homography explains all "
            f"correspondences (residual ratio {ratio_all:.2f} < {PLANARITY_RATIO})"
        )

    # -- 2. coplanarity of the markers (per view, pooled) ----------------------------
    hs, dof = 0.0, 0
    for v in range(V):
        k = int(both[v].sum())
        if k >= MIN_MARKERS:
            hs += _homography_sampson_sq(m1[v][:, both[v]], m2[v][:, both[v]])
            dof += 2 * k - 8
    ratio_plane = hs / (sigma**2 * dof)
    if ratio_plane < PLANARITY_RATIO:
        raise ProjectiveError(
            "coplanar markers: a plane homography explains every view within noise "
            f"(residual ratio {ratio_plane:.2f} < {PLANARITY_RATIO}); the tool needs "
            "markers off the face plane"
        )

    # -- 3. every joint must move the tool -------------------------------------------
    motion = np.zeros(n)
    for v in range(1, V):
        common = both[v] & both[0]
        if common.any():
            d = np.concatenate([m1[v] - m1[0], m2[v] - m2[0]])[:, common]
            motion[joint[v]] = max(motion[joint[v]], _rms(d))
    still = np.flatnonzero(motion < MOTION_NOISE_FACTOR * sigma)
    if still.size:
        raise ProjectiveError(
            f"joint(s) {(still + 1).tolist()} (1-based) do not move the tool: largest RMS "
            "displacement "
            f"{motion[still].round(4).tolist()} px < {MOTION_NOISE_FACTOR} x noise "
            f"({sigma:.3g} px)"
        )

    # -- 4. oriented triangulation of every view ------------------------------------
    M = np.full((V, 4, Nu), np.nan)
    for v in range(V):
        if both[v].any():
            M[v][:, both[v]] = stereo.triangulate(m1[v][:, both[v]], m2[v][:, both[v]])

    # -- 5. starts for the upgrade, bundle adjustment with both cameras fixed --------
    # The upgrade is parameterized in a whitened affine frame W of all
    # triangulated points. First start: G = I there, i.e. take the conditioned
    # frame itself as if it were Euclidean. It is not (its plane at infinity is
    # only camera 1's tilted principal plane), but for a small workspace seen
    # from afar the distortion over the data is moderate, the Kabsch fits of
    # _euclidean_start stay meaningful and the bundle adjustment converges from
    # there. The upgrade computed from the linear operators (module docstring,
    # step 4) is exact without noise but useless at a few tenths of a pixel on a
    # 15 cm tool; it is the fallback start.
    Wh = _whitening(np.hstack([M[v][:, both[v]] for v in range(V)]))
    data = _ba.BundleData(joint=joint, angle=angle, m1=m1, m2=m2, valid1=v1, valid2=v2)
    fit_tol = FIT_NOISE_FACTOR * sigma
    best = None
    for name in starts:
        Gw = np.eye(4) if name == "conditioned" else _linear_upgrade(M, both, joint, angle, n, Wh)
        if Gw is None:  # the linear operators lack a complex eigenvalue pair
            continue
        w0, c0, X0 = _euclidean_start(Gw @ Wh, M, both, joint, angle, n)
        ba = _ba.ArmBundle(
            data=data,
            G0=_gauge_fixed(Gw),
            frame=Wh,
            w0=w0,
            c0=c0,
            X0=X0,
            P1=stereo.P1,
            P2=stereo.P2,
            refine_cameras=False,
        )
        r0 = _rms(ba.residuals(ba.x0)[ba.mask])
        res = ba.solve(max_nfev=max_nfev)
        if best is None or res.cost < best[2].cost:
            best = (name, ba, res, r0)
        if _rms(res.fun[ba.mask]) <= fit_tol:
            break
    if best is None:
        raise ProjectiveError(f"no usable bundle-adjustment start among {list(starts)}")
    start, ba, res, r0 = best
    nfev = res.nfev

    # -- 6. refine P2 as well ----------------------------------------------------------
    # With both cameras fixed the problem is well conditioned and converges in a
    # few iterations; refining P2 afterwards adds the F directions that a small
    # workspace determines only weakly (a long, flat valley), so its budget is
    # what limits the run time.
    if refine_cameras:
        G, w, c, X, _ = ba.unpack(res.x)
        ba = _ba.ArmBundle(
            data=data,
            G0=G @ np.linalg.inv(Wh),
            frame=Wh,
            w0=w,
            c0=c,
            X0=X,
            P1=stereo.P1,
            P2=stereo.P2,
            refine_cameras=True,
        )
        res = ba.solve(max_nfev=max_nfev)
        nfev += res.nfev
    G, w, c, X, P2 = ba.unpack(res.x)
    G_inv = np.linalg.inv(G)
    H_hat = np.array([G_inv @ _ba.twist_matrix(w[j], c[j]) @ G for j in range(n)])

    # -- 7. outputs in the projective frame -------------------------------------------
    M_used = G_inv @ np.vstack([X, np.ones((1, Nu))])
    M_used /= np.linalg.norm(M_used, axis=0)
    M_used *= np.sign(stereo.P1[2] @ M_used)  # oriented: zeta1 > 0
    M_home = np.full((4, N), np.nan)
    M_home[:, used] = M_used
    # Same scale and sign convention as build_stereo (unit norm, zeta2 > 0).
    P2 = P2 / np.linalg.norm(P2) * np.sign(np.sum(P2 * stereo.P2))
    refined = ProjectiveStereo(P1=stereo.P1, P2=P2, F=fundamental_from_cameras(stereo.P1, P2))

    r = res.fun.reshape(V, 4, Nu)
    mask = np.concatenate([np.repeat(v1[:, None], 2, 1), np.repeat(v2[:, None], 2, 1)], axis=1)
    per_view = np.array([_rms(r[v][mask[v]]) for v in range(V)])
    summary = {
        "n_markers": int(Nu),
        "n_trials": len(trials),
        "noise_estimate_px": float(sigma),
        "planarity_ratio": float(ratio_plane),
        "min_joint_motion_px": float(motion.min()),
        "start": start,
        "initial_rms_px": float(r0),
        "rms_px": _rms(res.fun[ba.mask]),
        "fit_ok": bool(_rms(res.fun[ba.mask]) <= fit_tol),
        "home_rms_px": float(per_view[0]),
        "max_trial_rms_px": float(per_view[1:].max()),
        "ba_nfev": int(nfev),
        "ba_status": int(res.status),
        "refine_cameras": bool(refine_cameras),
        "seconds": time.perf_counter() - t_start,
    }
    return ProjectiveArmModel(
        stereo=refined,
        kinematics=ProjectiveKinematics(H_hat=H_hat, q_home=q_home),
        M_home=M_home,
        trial_residuals_px=per_view[1:],
        upgrade=G,
        summary=summary,
    )
