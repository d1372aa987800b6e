"""Bundle adjustment of the projective arm model (private to ``identification``).

The model explains every stereo pixel of the identification motions at once
(notes section 3, "a joint bundle adjustment over all trial motions"):

    m_k(v, i) ~ P_k G^-1 exp(δ_v T̂_{j(v)}) X_i          k = 1, 2 cameras

with
- ``X_i`` (3,) the markers at the home configuration in a Euclidean frame
  that is known up to a similarity ("the G frame");
- ``T̂_j`` (4, 4) the Euclidean twist of joint j at home (unit direction
  ``w_j`` and a point ``c_j`` on the axis), so that every joint moves the
  same rigid tool in one and the same space;
- ``G = G_w W`` (4, 4) the upgrade from the conditioned projective frame to
  the G frame: ``W`` a fixed whitening affinity of the data (conditioning
  only), ``G_w`` gauge-fixed to ``[[A, 0], [p^T, 1]]`` with ``A`` upper
  triangular and ``A[0, 0]`` held at its initial value. A similarity ``S``
  acting on the G frame is thereby removed: ``S G_w`` keeps the form only for
  ``S = I``. ``(p, 1)`` is the plane at infinity of the whitened frame, ``A``
  encodes the absolute conic (8 dof in all);
- ``P1`` held fixed (it defines the projective frame) and ``P2`` refined in the
  7-dimensional complement of the directions that a change of projective frame
  fixing ``P1`` would produce (those are absorbed by ``G``).

The joint operators in the projective frame are then ``Ĥ_j = G^-1 T̂_j G``.
Everything here is local parameterization around an initial estimate: it is
only valid for the small corrections a bundle adjustment makes.
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares


def skew(w: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices of ``w`` (..., 3)."""
    w = np.asarray(w, float)
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -w[..., 2], w[..., 1]
    S[..., 1, 0], S[..., 1, 2] = w[..., 2], -w[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -w[..., 1], w[..., 0]
    return S


def twist_matrix(w: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(4, 4) Euclidean revolute twist about the axis through ``c`` along unit ``w``."""
    T = np.zeros((4, 4))
    W = skew(w)
    T[:3, :3] = W
    T[:3, 3] = -W @ c
    return T


def revolute_motions(w: np.ndarray, c: np.ndarray, theta: np.ndarray):
    """Rotations R (V, 3, 3) and translations t (V, 3) of ``exp(θ_v T̂)``.

    w, c: (V, 3) unit axis directions and axis points; theta: (V,) radians.
    Rodrigues: R = I + sin θ W + (1 - cos θ) W², t = (I - R) c.
    """
    W = skew(w)
    s = np.sin(theta)[:, None, None]
    k = (1.0 - np.cos(theta))[:, None, None]
    R = np.eye(3) + s * W + k * (W @ W)
    t = c - np.einsum("vab,vb->va", R, c)
    return R, t


def orthonormal_complement(w: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane perpendicular to ``w`` (3,)."""
    u, _, _ = np.linalg.svd(np.asarray(w, float).reshape(3, 1))
    return u[:, 1:]


def camera_gauge_complement(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """(12, 7) orthonormal basis of the ``P2`` perturbations that are not gauge.

    A change of projective frame ``X`` (4, 4 infinitesimal) that keeps ``P1`` up
    to scale (``P1 X = μ P1``) moves ``P2`` along ``P2 X``; together with the
    scale of ``P2`` these 5 directions change nothing observable (``G``
    absorbs them), so they are removed from the parameterization.
    """
    # Unknowns (vec X (16, row-major), μ): P1 X - μ P1 = 0 (12 equations).
    A = np.zeros((12, 17))
    for r in range(4):
        for c in range(4):
            E = np.zeros((4, 4))
            E[r, c] = 1.0
            A[:, 4 * r + c] = (P1 @ E).ravel()
    A[:, 16] = -P1.ravel()
    _, s, vt = np.linalg.svd(A)
    null = vt[np.sum(s > 1e-10 * s[0]) :]
    dirs = [(P2 @ x[:16].reshape(4, 4)).ravel() for x in null]
    dirs.append(P2.ravel())
    u, s, _ = np.linalg.svd(np.array(dirs).T)
    rank = int(np.sum(s > 1e-10 * s[0]))
    return u[:, rank:]


@dataclass
class BundleData:
    """Observations of the bundle adjustment.

    joint: (V,) int joint moved in view v (-1 for the home view);
    angle: (V,) trial angle δ_v (rad, 0 for home);
    m1, m2: (V, 2, N) pixels; valid1, valid2: (V, N) bool.
    """

    joint: np.ndarray
    angle: np.ndarray
    m1: np.ndarray
    m2: np.ndarray
    valid1: np.ndarray
    valid2: np.ndarray


class ArmBundle:
    """Parameter vector <-> model, residuals and Jacobian of the bundle adjustment.

    Parameters (in this order): ``A`` upper triangle without ``A[0,0]`` (5),
    ``p`` (3), per joint 2 direction + 2 axis-point coordinates in the plane
    perpendicular to the initial axis (4 n), markers in the G frame (3 N), ``P2``
    coordinates in the non-gauge basis (7, only if ``refine_cameras``).

    data: :class:`BundleData`; G0: (4, 4) initial ``G_w`` in gauge-fixed form;
    frame: (4, 4) ``W``; w0, c0: (n, 3) initial axis directions and points;
    X0: (3, N) initial markers; P1, P2: (3, 4) cameras (P1 fixed, P2 initial).
    """

    _TRIU = np.triu_indices(3)

    def __init__(self, *, data, G0, frame, w0, c0, X0, P1, P2, refine_cameras=True):
        self.data = data
        self.frame = np.asarray(frame, float)
        self.n_joints = len(w0)
        self.n_markers = X0.shape[1]
        self.A00 = G0[0, 0]
        self.P1 = np.asarray(P1, float)
        self.P2_0 = np.asarray(P2, float)
        self.refine_cameras = refine_cameras
        self.w0 = np.array([w / np.linalg.norm(w) for w in w0])
        self.B = np.array([orthonormal_complement(w) for w in self.w0])  # (n, 3, 2)
        self.c0 = np.array([c - (c @ w) * w for c, w in zip(c0, self.w0)])
        self.camera_basis = camera_gauge_complement(self.P1, self.P2_0) if refine_cameras else None
        self.x0 = np.concatenate(
            [
                G0[:3, :3][self._TRIU][1:],
                G0[3, :3],
                np.zeros(4 * self.n_joints),
                X0.T.ravel(),
                np.zeros(7 if refine_cameras else 0),
            ]
        )
        self._views = np.flatnonzero(data.joint >= 0)
        self.mask = np.concatenate(
            [np.repeat(data.valid1[:, None, :], 2, 1), np.repeat(data.valid2[:, None, :], 2, 1)],
            axis=1,
        ).ravel()

    # -- parameter vector -> model --------------------------------------------------
    def unpack(self, x):
        """(G (4,4), w (n,3), c (n,3), X (3,N), P2 (3,4)) from the parameter vector.

        ``G = G_w W`` with ``G_w`` the gauge-fixed upgrade and ``W`` the fixed
        ``frame`` (a conditioning affinity) in which it is parameterized.
        """
        n, N = self.n_joints, self.n_markers
        G = np.eye(4)
        tri = np.concatenate([[self.A00], x[:5]])
        A = np.zeros((3, 3))
        A[self._TRIU] = tri
        G[:3, :3] = A
        G[3, :3] = x[5:8]
        k = 8
        jp = x[k : k + 4 * n].reshape(n, 4)
        k += 4 * n
        w = self.w0 + np.einsum("nab,nb->na", self.B, jp[:, :2])
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        c = self.c0 + np.einsum("nab,nb->na", self.B, jp[:, 2:])
        X = x[k : k + 3 * N].reshape(N, 3).T
        k += 3 * N
        P2 = self.P2_0
        if self.refine_cameras:
            P2 = P2 + (self.camera_basis @ x[k : k + 7]).reshape(3, 4)
        return G @ self.frame, w, c, X, P2

    def predict(self, x):
        """Predicted pixels m1, m2 (V, 2, N) of every view."""
        G, w, c, X, P2 = self.unpack(x)
        d = self.data
        V = len(d.joint)
        Xv = np.repeat(X[None], V, axis=0)
        if len(self._views):
            j = d.joint[self._views]
            R, t = revolute_motions(w[j], c[j], d.angle[self._views])
            Xv[self._views] = np.einsum("vab,bn->van", R, X) + t[:, :, None]
        Ginv = np.linalg.inv(G)
        out = []
        for P in (self.P1, P2):
            Q = P @ Ginv
            x3 = np.einsum("ab,vbn->van", Q[:, :3], Xv) + Q[:, 3][None, :, None]
            out.append(x3[:, :2] / x3[:, 2:3])
        return out[0], out[1]

    def residuals(self, x):
        """Pixel residuals (V * 4 * N,), zero where a marker is not observed."""
        p1, p2 = self.predict(x)
        d = self.data
        r = np.concatenate([p1 - d.m1, p2 - d.m2], axis=1).ravel()
        return np.where(self.mask, r, 0.0)

    def _column_groups(self):
        """Groups of parameters with disjoint residual supports (one FD evaluation each).

        ``G`` and camera parameters touch many residuals and get their own
        evaluation; the k-th parameter of every joint, resp. of every marker,
        can be perturbed together because joints own disjoint views and
        markers disjoint pixels.
        """
        n, N = self.n_joints, self.n_markers
        k = 8 + 4 * n
        groups = [[i] for i in range(8)]
        groups += [[8 + 4 * j + a for j in range(n)] for a in range(4)]
        groups += [[k + 3 * i + a for i in range(N)] for a in range(3)]
        groups += [[k + 3 * N + a] for a in range(len(self.x0) - k - 3 * N)]
        return groups

    def jacobian(self, x):
        """Dense (n_residuals, n_params) forward-difference Jacobian, grouped columns."""
        r0 = self.residuals(x)
        J = np.zeros((r0.size, x.size))
        support = self._support
        for g in self._groups:
            h = 1e-7 * np.maximum(np.abs(x[g]), 1e-2)
            xp = x.copy()
            xp[g] += h
            dr = self.residuals(xp) - r0
            for col, hc in zip(g, h):
                rows = support[col]
                J[rows, col] = dr[rows] / hc
        return J

    def _build_support(self):
        """Row indices each parameter can influence (complement of the structural zeros)."""
        d = self.data
        V, n, N = len(d.joint), self.n_joints, self.n_markers
        idx = np.arange(V * 4 * N).reshape(V, 4, N)
        support = [idx.ravel()] * 8
        for j in range(n):
            support += [idx[d.joint == j].ravel()] * 4
        for i in range(N):
            support += [idx[:, :, i].ravel()] * 3
        support += [idx[:, 2:].ravel()] * (len(self.x0) - len(support))
        return support

    def solve(self, *, max_nfev=100, x0=None):
        """Trust-region least squares from ``x0`` (default: the initial estimate)."""
        if not hasattr(self, "_groups"):
            self._groups = self._column_groups()
            self._support = self._build_support()
        return least_squares(
            self.residuals,
            self.x0 if x0 is None else x0,
            jac=self.jacobian,
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
        )
