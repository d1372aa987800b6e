"""The markers as one rigid body: a projective displacement fitted to both images.

Triangulating each marker alone and reading the face's centre, plane and in-plane angle off the
result turns each marker's depth noise (about depth / baseline times its pixel noise) into a tilt
of the face. The identified model knows more: the markers' projective structure ``M_home``
(4, N) and the group they move in, the projective displacements ``H = G^-1 T G`` (paper [2]-[3];
``T`` a rigid motion, ``G`` the model's projective-to-Euclidean upgrade up to a similarity, in
which every identified joint operator is a Euclidean twist, so the group is the one the joint
operators generate). :class:`MarkerStructure` fits one such displacement to every detected pixel
of both cameras at once, ``M = H M_home``, by Levenberg-Marquardt on its 6 parameters (a left
perturbation ``exp(δ^) T`` in the G frame), minimizing the reprojection error weighted by the
pixel noise: the maximum-likelihood pose of a known rigid body seen by two known cameras.

Start: the rigid motion (Kabsch, in the G frame) of ``M_home`` onto the markers triangulated
from the same images (those that pass a reprojection test), or a given displacement ``H0`` (for
instance the model's prediction at the measured joints). Outliers: after convergence, the pixel
with the largest reprojection miss above ``outlier_px`` is dropped and the fit repeated, until
none is left.

Pure numpy/OpenCV (no Drake). Shapes: pixels (2, N) per camera, masks (N,), points (4, N)
oriented (first camera's depth scale > 0), displacements (4, 4) with det 1.

:meth:`MarkerStructure.fit` and :meth:`MarkerStructure.reconstruct_points` (the control loop's
reconstruction) run one compiled kernel (projective/_kernels.py ``structure_fit``) unless
``PROJSERVO_JIT=0``; their ``*_reference`` twins are the numpy versions they are tested against.
"""

import math
from dataclasses import dataclass

import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.stereo import (
    ProjectiveError,
    reconstruct_points,
    reconstruct_points_reference,
    triangulate_linear,
)

if _jit.ENABLED:
    from projservo_drake.projective import _kernels

#: Estimators of a frame's points: this module's fit, or every marker triangulated alone.
RECONSTRUCTIONS = ("structure", "triangulation")
#: A pixel whose reprojection misses its detection by more than this (px) after the fit is an
#: outlier; the same threshold as the in-loop triangulation's test.
OUTLIER_PX = 3.0
#: Markers (seen by both cameras) needed for the triangulated start, and pixels for any fit.
MIN_START_MARKERS = 3
MIN_PIXELS = 4
#: Levenberg-Marquardt stops when a step changes no pixel by more than this (px).
STEP_TOL_PX = 1e-3


@dataclass(frozen=True)
class StructureFit:
    """One fitted displacement of the marker structure.

    H: (4, 4) projective displacement from the home structure, det 1: ``points ~ H M_home``.
    T: (4, 4) the same displacement as a rigid motion in the model's G frame.
    points: (4, N) oriented unit points ``H M_home`` (NaN for markers the model lacks).
    used1, used2: (N,) bool pixels of each camera the fit kept (valid, modelled, inliers).
    residual_px: (2, N) reprojection miss of every modelled marker in camera 1 and 2 (px; for
        unused pixels too, NaN where no pixel was detected).
    rms_px: RMS miss over the used pixels (per pixel, both coordinates).
    information: (6, 6) ``J^T W J`` of the left perturbation ``(ω, v)`` in the G frame, with
        ``W`` the inverse pixel variances; :attr:`covariance` is its inverse.
    iterations: Levenberg-Marquardt iterations of the last round; rejected: pixels dropped.
    """

    H: np.ndarray
    T: np.ndarray
    points: np.ndarray
    used1: np.ndarray
    used2: np.ndarray
    residual_px: np.ndarray
    rms_px: float
    information: np.ndarray
    iterations: int
    rejected: int

    @property
    def covariance(self) -> np.ndarray:
        """(6, 6) covariance of ``(ω, v)`` in the G frame, ``(J^T W J)^-1``."""
        return np.linalg.inv(self.information)


def se3_exp(xi) -> np.ndarray:
    """(4, 4) rigid motion ``exp(ξ^)`` of a twist ``ξ = (ω, v)`` (6,) (Rodrigues, closed form)."""
    w0, w1, w2, v0, v1, v2 = (float(x) for x in xi)
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    if t2 < 1e-16:
        a, b, c = 1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0
    else:
        th = math.sqrt(t2)
        s, co = math.sin(th), math.cos(th)
        a, b, c = s / th, (1.0 - co) / t2, (th - s) / (t2 * th)
    W = np.array(((0.0, -w2, w1), (w2, 0.0, -w0), (-w1, w0, 0.0)))
    W2 = W @ W
    T = np.eye(4)
    T[:3, :3] += a * W + b * W2
    T[:3, 3] = (np.eye(3) + b * W + c * W2) @ (v0, v1, v2)
    return T


def kabsch(X0: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(4, 4) rigid motion T minimizing ``Σ |R X0_i + t - X_i|²``; X0, X (3, K), K >= 3."""
    c0, c = X0.mean(axis=1, keepdims=True), X.mean(axis=1, keepdims=True)
    U, _, Vt = np.linalg.svd((X - c) @ (X0 - c0).T)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    T = np.eye(4)
    T[:3, :3] = U @ D @ Vt
    T[:3, 3] = (c - T[:3, :3] @ c0).ravel()
    return T


class MarkerStructure:
    """The identified marker structure and cameras, set up once for repeated fits.

    P1, P2: (3, 4) identified cameras; M_home: (4, N) markers at home (NaN columns: not
    modelled); upgrade: (4, 4) ``G`` with ``G M_home ~ (X, 1)`` in a frame where the model's
    displacements are rigid motions (``ProjectiveArmModel.upgrade``; any similarity of it
    gives the same fits).
    """

    def __init__(self, *, P1, P2, M_home, upgrade):
        self.P1 = _c64(P1)
        self.P2 = _c64(P2)
        M_home = np.asarray(M_home, float)
        self.G = _c64(upgrade)
        self.G_inv = np.linalg.inv(self.G)
        self.N = M_home.shape[1]
        self.modelled = np.all(np.isfinite(M_home), axis=0)
        self.M_home = np.where(self.modelled, M_home, 0.0)
        Y = self.G @ self.M_home
        with np.errstate(invalid="ignore", divide="ignore"):
            self.X0 = np.where(self.modelled, Y[:3] / Y[3], np.nan)  # (3, N) in the G frame
        self._X0z = np.nan_to_num(self.X0)
        # Cameras of the G frame, stacked: rows 0-2 camera 1, 3-5 camera 2.
        self._Pg = np.concatenate((self.P1, self.P2)) @ self.G_inv
        Pg = self._Pg.reshape(2, 3, 4)
        self._P12 = Pg[:, :2, :3]  # (2, 2, 3)
        self._P3 = Pg[:, 2, :3]  # (2, 3)
        self._eye = np.eye(4)

    @classmethod
    def from_model(cls, model) -> "MarkerStructure":
        """From a ProjectiveArmModel (its cameras, ``M_home`` and ``upgrade``)."""
        return cls(
            P1=model.stereo.P1, P2=model.stereo.P2, M_home=model.M_home, upgrade=model.upgrade
        )

    # -- geometry --------------------------------------------------------------------------
    def displacement(self, T: np.ndarray) -> np.ndarray:
        """The projective displacement ``G^-1 T G`` (4, 4) of a rigid motion T in the G frame."""
        return self.G_inv @ T @ self.G

    def rigid_motion(self, H: np.ndarray) -> np.ndarray:
        """The rigid motion ``G H G^-1`` (4, 4) nearest (rotation by SVD) to a displacement H."""
        T = self.G @ np.asarray(H, float) @ self.G_inv
        T = T / T[3, 3]
        U, _, Vt = np.linalg.svd(T[:3, :3])
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        out = np.eye(4)
        out[:3, :3], out[:3, 3] = R, T[:3, 3]
        return out

    def points(self, H: np.ndarray) -> np.ndarray:
        """(4, N) oriented unit points ``H M_home`` (NaN where not modelled)."""
        M = np.asarray(H, float) @ self.M_home
        M[:, ~self.modelled] = np.nan
        M = M * np.copysign(1.0 / np.linalg.norm(M, axis=0), self.P1[2] @ M)
        return M

    def project(self, T: np.ndarray):
        """Pixels (2, 2, N) of the markers moved by the rigid motion T, cameras 1 and 2."""
        X = T[:3, :3] @ self._X0z + T[:3, 3:4]
        x = (self._Pg[:, :3] @ X + self._Pg[:, 3:4]).reshape(2, 3, -1)
        return x[:, :2] / x[:, 2:]

    # -- the fit ---------------------------------------------------------------------------
    def start(self, m1, m2, use1, use2) -> np.ndarray:
        """Rigid start T (4, 4): Kabsch of the home structure onto triangulated markers.

        Markers seen by both cameras whose linear triangulation reprojects within OUTLIER_PX.
        """
        k = np.flatnonzero(use1 & use2)
        if k.shape[0] >= MIN_START_MARKERS:
            M, res = triangulate_linear(self.P1, self.P2, m1[:, k], m2[:, k])
            good = res <= OUTLIER_PX
            k, M = k[good], M[:, good]
        if k.shape[0] < MIN_START_MARKERS:
            raise ProjectiveError(
                f"structure fit: {k.shape[0]} markers triangulated, the start needs "
                f"{MIN_START_MARKERS} (or give H0)"
            )
        Y = self.G @ M
        return kabsch(self.X0[:, k], Y[:3] / Y[3])

    def fit(
        self,
        m1,
        m2,
        valid1,
        valid2,
        *,
        H0=None,
        sigma_px=1.0,
        outlier_px: float = OUTLIER_PX,
        max_iterations: int = 30,
    ) -> StructureFit:
        """The displacement of the markers that best explains both images.

        m1, m2: (2, N) pixels; valid1, valid2: (N,) bool detections (NaN pixels must not be
        marked valid). H0: optional start (4, 4) displacement (else :meth:`start`).
        sigma_px: pixel noise, a scalar or (2, N) per camera and marker, for the weights and
        the covariance. outlier_px: a pixel missing its fit by more than this is dropped
        (largest first, one per round); inf keeps every pixel. Raises ProjectiveError on
        too few pixels, NaN pixels marked valid or a degenerate configuration.
        """
        if _jit.ENABLED:
            fit = self._fit_kernel(m1, m2, valid1, valid2, H0, sigma_px, outlier_px, max_iterations)
            if fit is not None:
                return fit
        return self.fit_reference(
            m1,
            m2,
            valid1,
            valid2,
            H0=H0,
            sigma_px=sigma_px,
            outlier_px=outlier_px,
            max_iterations=max_iterations,
        )

    def reconstruct_points(
        self, m1, m2, valid1, valid2, t_capture: float, *, sigma_px: float, max_reprojection_px
    ) -> np.ndarray:
        """The points vector ``[M (4 N, marker-major), valid (N), t_capture]`` of one stereo view
        from the fitted structure (the layout of stereo.reconstruct_points).

        ``H M_home`` of :meth:`fit` to the valid, finite pixels (weights ``1 / sigma_px²``,
        outliers above ``max_reprojection_px`` dropped); a marker is valid where both cameras'
        pixels were kept. When the fit is impossible (a ProjectiveError: too few markers, a
        degenerate configuration), every marker seen by both cameras triangulated alone
        instead, :func:`~projservo_drake.projective.stereo.reconstruct_points`.
        """
        if _jit.ENABLED:
            m1, m2, valid1, valid2 = _c64(m1), _c64(m2), _jit.mask(valid1), _jit.mask(valid2)
            out = self._points_kernel(
                m1, m2, valid1, valid2, t_capture, self._points_constants(sigma_px),
                max_reprojection_px,
            )  # fmt: skip
            if out is not None:
                return out
        return self.reconstruct_points_reference(
            m1,
            m2,
            valid1,
            valid2,
            t_capture,
            sigma_px=sigma_px,
            max_reprojection_px=max_reprojection_px,
        )

    def points_reconstructor(self, *, sigma_px: float, max_reprojection_px: float):
        """``f(m1, m2, valid1, valid2, t_capture)``: :meth:`reconstruct_points` with the
        weights and the outlier gate bound once (the reconstruction block's call, once a frame).
        The pixels and masks are passed to the kernel as they are when they are writable
        C-contiguous float64 and bool arrays (the views of the observation vector), else
        converted."""
        const = self._points_constants(sigma_px)
        gate = float(max_reprojection_px)

        def reconstruct(m1, m2, valid1, valid2, t_capture):
            if _jit.ENABLED:
                out = self._points_kernel(
                    _c64(m1), _c64(m2), _jit.mask(valid1), _jit.mask(valid2), t_capture, const,
                    gate,
                )  # fmt: skip
                if out is not None:
                    return out
            return self.reconstruct_points_reference(
                m1, m2, valid1, valid2, t_capture, sigma_px=sigma_px, max_reprojection_px=gate
            )

        return reconstruct

    def _points_constants(self, sigma_px) -> tuple:
        """The structure-fit kernel's arguments before the pixels, and the weight's (1, 1)."""
        head = (self.P1, self.P2, self.G, self.G_inv, self._Pg, self._X0z, self.M_home,
                self.modelled)  # fmt: skip
        return head, np.full((1, 1), float(sigma_px))

    def _points_kernel(self, m1, m2, valid1, valid2, t_capture, const, max_reprojection_px):
        """reconstruct_points by the structure-fit kernel (the arrays converted already), or
        None when the reference must run."""
        head, sigma = const
        try:  # float64 arrays and bool masks (the kernel checks the shapes)
            out = _kernels.structure_fit(
                *head, m1, m2, valid1, valid2, sigma, self._eye, False,
                float(max_reprojection_px), 30, True, float(t_capture),
            )  # fmt: skip
        except _kernels.TypingError:  # not such arrays: the reference takes them
            return None
        if out.shape[0] > 1:
            return out
        if out.shape[0] == 1:  # no fit: every marker triangulated alone
            return reconstruct_points(
                self.P1, self.P2, m1, m2, np.logical_and(valid1, valid2), t_capture,
                max_reprojection_px,
            )  # fmt: skip
        return None

    def reconstruct_points_reference(
        self, m1, m2, valid1, valid2, t_capture: float, *, sigma_px: float, max_reprojection_px
    ) -> np.ndarray:
        """:meth:`reconstruct_points` in numpy (:meth:`fit_reference`)."""
        m1, m2 = np.asarray(m1, float), np.asarray(m2, float)
        valid1, valid2 = np.asarray(valid1, bool), np.asarray(valid2, bool)
        try:
            fit = self.fit_reference(
                m1,
                m2,
                valid1 & np.isfinite(m1).all(axis=0),
                valid2 & np.isfinite(m2).all(axis=0),
                sigma_px=sigma_px,
                outlier_px=max_reprojection_px,
            )
        except ProjectiveError:
            return reconstruct_points_reference(
                self.P1, self.P2, m1, m2, valid1 & valid2, t_capture, max_reprojection_px
            )
        N = self.N
        out = np.full(5 * N + 1, np.nan)
        out[5 * N] = t_capture
        valid = fit.used1 & fit.used2
        out[: 4 * N].reshape(N, 4)[valid] = fit.points.T[valid]
        out[4 * N : 5 * N] = valid
        return out

    def _fit_kernel(self, m1, m2, valid1, valid2, H0, sigma_px, outlier_px, max_iterations):
        """:meth:`fit` by the compiled kernel; None when the reference must run instead."""
        m1, m2 = _c64(m1), _c64(m2)
        valid1 = _jit.mask(valid1)
        valid2 = _jit.mask(valid2)
        N = self.N
        if {m1.shape, m2.shape} != {(2, N)} or {valid1.shape, valid2.shape} != {(N,)}:
            return None  # the reference raises its error
        try:
            sigma = np.asarray(sigma_px, float)
            # a writable copy (broadcast_to's view is read-only: another compiled version)
            sigma = (
                sigma.reshape(1, 1) if sigma.ndim == 0 else np.array(np.broadcast_to(sigma, (2, N)))
            )
            T0 = self._eye if H0 is None else _c64(self.rigid_motion(H0))
        except Exception:  # noqa: BLE001  (the reference raises it, in its own order)
            return None
        try:
            out = _kernels.structure_fit(
                self.P1, self.P2, self.G, self.G_inv, self._Pg, self._X0z, self.M_home,
                self.modelled, m1, m2, valid1, valid2, sigma, T0, H0 is not None,
                float(outlier_px), int(max_iterations), False, 0.0,
            )  # fmt: skip
        except _kernels.TypingError:
            return None
        if not out.shape[0]:
            return None
        code = int(out[0])
        if code != _kernels.FIT_OK:
            raise ProjectiveError(self._fit_error(code, int(out[1]), m1, m2, valid1, valid2))
        L = _kernels.fit_layout(N)
        used = out[L[4] : L[5]].reshape(2, N) > 0.5
        return StructureFit(
            H=out[L[2] : L[3]].reshape(4, 4),
            T=out[L[1] : L[2]].reshape(4, 4),
            points=out[L[3] : L[4]].reshape(4, N),
            used1=used[0],
            used2=used[1],
            residual_px=out[L[5] : L[6]].reshape(2, N),
            rms_px=float(out[4]),
            information=out[L[6] : L[7]].reshape(6, 6),
            iterations=int(out[2]),
            rejected=int(out[3]),
        )

    def _fit_error(self, code, count, m1, m2, valid1, valid2) -> str:
        """The reference's error message for a kernel's error code."""
        k = _kernels
        if code == k.FIT_NAN_PIXELS:
            use = np.stack((valid1, valid2)) & self.modelled
            bad = use & ~np.isfinite(np.stack((m1, m2))).all(axis=1)
            return (
                "structure fit: NaN/inf pixels marked valid (markers "
                f"{np.flatnonzero(bad.any(axis=0)).tolist()})"
            )
        if code == k.FIT_SIGMA:
            return "structure fit: sigma_px must be finite and > 0"
        if code == k.FIT_START:
            return (
                f"structure fit: {count} markers triangulated, the start needs "
                f"{MIN_START_MARKERS} (or give H0)"
            )
        if code == k.FIT_PIXELS:
            return f"structure fit: {count} pixels, needs {MIN_PIXELS}"
        if code == k.FIT_SINGULAR:
            return "structure fit: degenerate configuration"
        return "structure fit: degenerate configuration (pose not determined)"

    def fit_reference(
        self,
        m1,
        m2,
        valid1,
        valid2,
        *,
        H0=None,
        sigma_px=1.0,
        outlier_px: float = OUTLIER_PX,
        max_iterations: int = 30,
    ) -> StructureFit:
        """:meth:`fit` in numpy (the reference of the compiled kernel)."""
        m1, m2 = np.asarray(m1, float), np.asarray(m2, float)
        valid1, valid2 = np.asarray(valid1, bool), np.asarray(valid2, bool)
        if {m1.shape, m2.shape} != {(2, self.N)} or {valid1.shape, valid2.shape} != {(self.N,)}:
            raise ProjectiveError(
                f"structure fit: pixels must be (2, {self.N}) and masks ({self.N},), got "
                f"{m1.shape}, {m2.shape}, {valid1.shape}, {valid2.shape}"
            )
        m = np.stack((m1, m2))  # (2 cams, 2, N)
        use = np.stack((valid1, valid2)) & self.modelled
        bad = use & ~np.isfinite(m).all(axis=1)
        if bad.any():
            raise ProjectiveError(
                "structure fit: NaN/inf pixels marked valid (markers "
                f"{np.flatnonzero(bad.any(axis=0)).tolist()})"
            )
        sigma = np.broadcast_to(np.asarray(sigma_px, float), (2, self.N))
        if not (np.isfinite(sigma[use]).all() and (sigma[use] > 0).all()):
            raise ProjectiveError("structure fit: sigma_px must be finite and > 0")
        weight = 1.0 / sigma**2
        if H0 is None:
            T = self.start(m[0], m[1], use[0], use[1])
        else:
            T = self.rigid_motion(H0)
        rejected = 0
        while True:
            if np.count_nonzero(use) < MIN_PIXELS:
                raise ProjectiveError(
                    f"structure fit: {int(np.count_nonzero(use))} pixels, needs {MIN_PIXELS}"
                )
            T, u, JtWJ, iterations = self._levenberg_marquardt(T, m, use, weight, max_iterations)
            d = u - m
            miss = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)  # (2, N)
            worst = np.where(use, miss, -1.0)
            c, i = np.unravel_index(np.argmax(worst), worst.shape)
            if worst[c, i] <= outlier_px:
                break
            use = use.copy()
            use[c, i] = False
            rejected += 1
        r = miss[use]
        H = self.displacement(T)
        return StructureFit(
            H=H,
            T=T,
            points=self.points(H),
            used1=use[0],
            used2=use[1],
            residual_px=np.where(self.modelled, miss, np.nan),
            rms_px=float(np.sqrt(np.mean(r * r) / 2.0)),
            information=JtWJ,
            iterations=iterations,
            rejected=rejected,
        )

    def _linearize(self, T, m, w):
        """Pixels u, residuals e = u - m (2, 2, N), cost Σ w e², J^T W J (6, 6), J^T W e (6,).

        m: pixels with NaN replaced; w: (2, N) weights, 0 on unused pixels. J is the derivative
        of the pixels with respect to the left perturbation (ω, v) of T: ``d X = ω x X + v``,
        so a pixel row r = du/dX (3,) gives the row ``(X x r, r)``.
        """
        X = T[:3, :3] @ self._X0z + T[:3, 3:4]  # (3, N)
        Pg = self._Pg
        x = (Pg[:, :3] @ X + Pg[:, 3:4]).reshape(2, 3, -1)
        inv3 = 1.0 / x[:, 2]  # (2, N)
        u = x[:, :2] * inv3[:, None]
        e = u - m
        we = w[:, None] * e
        cost = float(np.sum(we * e))
        # du/dX rows (2 cams, N, 2 coords, 3) = (P[:2, :3] - u P[2, :3]) / x3
        r = (self._P12[:, None] - u.transpose(0, 2, 1)[..., None] * self._P3[:, None, None]) * (
            inv3[..., None, None]
        )
        X0, X1, X2 = (c[None, :, None] for c in X)
        r0, r1, r2 = r[..., 0], r[..., 1], r[..., 2]
        J = np.stack((X1 * r2 - X2 * r1, X2 * r0 - X0 * r2, X0 * r1 - X1 * r0, r0, r1, r2), -1)
        J = J.reshape(-1, 6)  # (4 N, 6)
        wr = np.repeat(w, 2, axis=1).reshape(-1)  # per row: camera, marker, coordinate
        Jw = J * wr[:, None]
        return u, e, cost, Jw.T @ J, Jw.T @ e.transpose(0, 2, 1).reshape(-1)

    def _levenberg_marquardt(self, T, m, use, weight, max_iterations):
        m = np.where(use[:, None, :], m, 0.0)
        w = np.where(use, weight, 0.0)
        u, _, cost, A, b = self._linearize(T, m, w)
        rows = use.any(axis=0)
        mu = 1e-3
        it = 0
        while it < max_iterations:
            it += 1
            D = np.diag(np.maximum(np.diag(A), 1e-12 * max(np.trace(A), 1e-300)))
            try:
                delta = -np.linalg.solve(A + mu * D, b)
            except np.linalg.LinAlgError:
                raise ProjectiveError("structure fit: degenerate configuration") from None
            T_new = se3_exp(delta) @ T
            u_new, _, cost_new, A_new, b_new = self._linearize(T_new, m, w)
            if cost_new <= cost:
                step_px = float(np.max(np.abs(u_new - u)[:, :, rows]))
                T, u, cost, A, b = T_new, u_new, cost_new, A_new, b_new
                mu = max(mu / 3.0, 1e-9)
                if step_px < STEP_TOL_PX:
                    break
            else:
                mu *= 4.0
                if mu > 1e8:
                    break
        ev = np.linalg.eigvalsh(A)
        if not ev[0] > 1e-12 * ev[-1]:
            raise ProjectiveError("structure fit: degenerate configuration (pose not determined)")
        return T, u, A, it


__all__ = [
    "MIN_PIXELS",
    "MIN_START_MARKERS",
    "OUTLIER_PX",
    "RECONSTRUCTIONS",
    "MarkerStructure",
    "StructureFit",
    "kabsch",
    "se3_exp",
]
