"""Projective kinematics of a serial arm: POE forward model, operators at Q, Jacobians.

Paper [10]-[13], [25]. Everything lives in the (unknown) projective frame of the
stereo rig; joint operators ``Ĥ_j`` (4, 4) are those identified at the home
configuration ``Q0``, and the model is zero-referenced there:
``H̄(q) = exp(dq_1 Ĥ_1) ... exp(dq_n Ĥ_n)`` with ``dq = q - q_home``, and a point seen as
``M_home`` (4,) at ``Q0`` is at ``M(q) = H̄(q) M_home``.

The Jacobians run in the control loop: they are batched matrix products, with no
Python loop over points. The loop's functions (:meth:`ProjectiveKinematics.forward_and_operators`,
:func:`point_jacobians`, :func:`image_jacobians`, :func:`stereo_image_rows`,
:func:`prediction_gate`) run compiled kernels (projective/_kernels.py) unless
``PROJSERVO_JIT=0``; their ``*_reference`` twins are the numpy versions they are tested against.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.stereo import ProjectiveError

if _jit.ENABLED:
    from projservo_drake.projective import _kernels

_I4 = np.eye(4)


@dataclass(eq=False)
class ProjectiveKinematics:
    """Product-of-exponentials model of a serial arm in a projective frame [10].

    H_hat: (n, 4, 4) joint operators at the home configuration; revolute ones are
    unit (spectrum {±i, 0, 0}) so that joint values are radians.
    q_home: (n,) joint values of the home configuration Q0.
    prismatic: (n,) bool, True for prismatic joints (Ĥ² = 0); default all revolute.
    """

    H_hat: np.ndarray
    q_home: np.ndarray
    prismatic: np.ndarray | None = None
    _H_hat2: np.ndarray = field(init=False, repr=False)
    _any_prismatic: bool = field(init=False, repr=False)
    _basis: np.ndarray = field(init=False, repr=False)
    _prismatic_list: list = field(init=False, repr=False)

    def __post_init__(self):
        self.H_hat = np.array(self.H_hat, dtype=float)
        self.q_home = np.array(self.q_home, dtype=float).reshape(-1)
        n = self.q_home.shape[0]
        if self.H_hat.shape != (n, 4, 4):
            raise ValueError(f"H_hat must be ({n}, 4, 4), got {self.H_hat.shape}")
        if self.prismatic is None:
            self.prismatic = np.zeros(n, dtype=bool)
        self.prismatic = np.array(self.prismatic, dtype=bool).reshape(n)
        # Ĥ² is all the closed-form exponential [8] needs beyond Ĥ: precompute it.
        self._any_prismatic = bool(self.prismatic.any())
        self._H_hat2 = np.where(self.prismatic[:, None, None], 0.0, self.H_hat @ self.H_hat)
        # (n, 6, 16): [I, Ĥ_j, Ĥ_j², I, Ĥ_j^T, Ĥ_j²^T] flattened, so that exp(dq Ĥ_j) and
        # exp(-dq Ĥ_j)^T of every joint are one product with their coefficients.
        I = np.broadcast_to(_I4, (n, 4, 4))
        Ht, H2t = self.H_hat.transpose(0, 2, 1), self._H_hat2.transpose(0, 2, 1)
        self._basis = np.stack((I, self.H_hat, self._H_hat2, I, Ht, H2t), axis=1).reshape(n, 6, 16)
        self._prismatic_list = self.prismatic.tolist()

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q_home.shape[0]

    def _joint_exps(self, q) -> tuple[np.ndarray, np.ndarray]:
        """exp(dq_j Ĥ_j) and its exact inverse exp(-dq_j Ĥ_j), both (n, 4, 4)."""
        dq = np.asarray(q, float) - self.q_home
        alpha = np.sin(dq)
        beta = 1.0 - np.cos(dq)
        if self._any_prismatic:
            alpha = np.where(self.prismatic, dq, alpha)
            beta = np.where(self.prismatic, 0.0, beta)
        A = self.H_hat * alpha[:, None, None]
        B = self._H_hat2 * beta[:, None, None]
        B += _I4
        return B + A, B - A

    def forward(self, q) -> np.ndarray:
        """H̄(q) (4, 4): projective displacement of the tool from Q0 to q [10]."""
        E, _ = self._joint_exps(q)
        G = E[0]
        for j in range(1, self.n):
            G = G @ E[j]
        return G

    def kernel_arrays(self) -> tuple:
        """(q_home, H_hat, Ĥ_j², prismatic): the arrays the compiled kinematics take."""
        return self.q_home, self.H_hat, self._H_hat2, self.prismatic

    def forward_and_operators(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(H̄(q) (4, 4), Ĥ_j|Q (n, 4, 4)) sharing one pass over the chain [10], [25]."""
        if _jit.ENABLED:
            q = _c64(q)
            if q.shape == self.q_home.shape:
                return _kernels.forward_and_operators(
                    q, self.q_home, self.H_hat, self._H_hat2, self.prismatic
                )
        return self.forward_and_operators_reference(q)

    def forward_and_operators_reference(self, q) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward_and_operators` in numpy (the reference of the compiled kernel)."""
        n = self.n
        q = np.asarray(q, float)
        if q.shape != self.q_home.shape:  # (the kernel's path ends here too on a wrong shape)
            raise ProjectiveError(f"q: ({n},) joint values expected, got shape {q.shape}")
        dq = (q - self.q_home).tolist()
        # exp(dq_j Ĥ_j) = I + α Ĥ_j + β Ĥ_j² and exp(-dq_j Ĥ_j)^T, (n, 2, 16) by one product.
        coef = []
        for x, prismatic in zip(dq, self._prismatic_list):
            al, be = (x, 0.0) if prismatic else (math.sin(x), 1.0 - math.cos(x))
            coef.append(((1.0, al, be, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0, -al, be)))
        Eb = (np.array(coef) @ self._basis).reshape(n, 2, 4, 4)
        # S[j] = (H̄_{j-1}(Q), H̄_{j-1}(Q)^-T): both chains advance by one batched product,
        # S[j] = S[j-1] @ (E_{j-1}, E_{j-1}^-T), with the exact inverses exp(-dq Ĥ) rather than a
        # matrix inversion.
        S = np.empty((n, 2, 4, 4))
        S[0] = _I4
        for j in range(1, n):
            np.matmul(S[j - 1], Eb[j - 1], out=S[j])
        return S[n - 1, 0] @ Eb[n - 1, 0], (S[:, 0] @ self.H_hat) @ S[:, 1].transpose(0, 2, 1)

    def operators_at(self, q) -> np.ndarray:
        """Ĥ_j|Q = H̄_{j-1}(Q) Ĥ_j H̄_{j-1}(Q)^-1, (n, 4, 4) [25]."""
        return self.forward_and_operators(q)[1]

    def to_dict(self) -> dict:
        """Plain-Python form (lists) for YAML/JSON."""
        return {
            "H_hat": self.H_hat.tolist(),
            "q_home": self.q_home.tolist(),
            "prismatic": self.prismatic.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ProjectiveKinematics":
        """Inverse of :meth:`to_dict`."""
        return cls(H_hat=d["H_hat"], q_home=d["q_home"], prismatic=d.get("prismatic"))


def point_jacobian(ops_q, M) -> np.ndarray:
    """J_M = [Ĥ_1|Q M, ..., Ĥ_n|Q M] (4, n): dM/dq of a point M (4,) at Q [12]."""
    return (ops_q @ M).T


def point_jacobians(ops_q, M) -> np.ndarray:
    """Point Jacobians of M (4, N), batched: (N, 4, n), J[k] = point_jacobian(ops_q, M[:, k])."""
    if _jit.ENABLED:
        ops_q, M = _c64(ops_q), _c64(M)
        if ops_q.ndim == 3 and ops_q.shape[1:] == (4, 4) and M.ndim == 2 and M.shape[0] == 4:
            return _kernels.point_jacobians(ops_q, M)
    return point_jacobians_reference(ops_q, M)


def point_jacobians_reference(ops_q, M) -> np.ndarray:
    """:func:`point_jacobians` in numpy."""
    # (n, 4, 4) @ (4, N) -> (n, 4, N): one BLAS-backed product for all points.
    return np.ascontiguousarray((ops_q @ M).transpose(2, 1, 0))


def plane_jacobian(ops_q, a) -> np.ndarray:
    """J_a = [-Ĥ_1|Q^T a, ..., -Ĥ_n|Q^T a] (4, n): da/dq of a plane a (4,) at Q [12]."""
    # Row j of a @ ops_q is (Ĥ_j^T a)^T.
    return -(a @ ops_q).T


def plane_jacobians(ops_q, a) -> np.ndarray:
    """Plane Jacobians of planes a (4, K) as columns, batched: (K, 4, n)."""
    return -np.ascontiguousarray(np.einsum("jik,il->lkj", ops_q, a))


def image_jacobian(P, M, J_M) -> np.ndarray:
    """J_G(P M) P J_M (2, n): pixel velocity per joint velocity of point M (4,) [13].

    P: (3, 4) camera; J_M: (4, n) point Jacobian;
    J_G(m) = [[1/m3, 0, -m1/m3²], [0, 1/m3, -m2/m3²]].
    """
    m = P @ M
    PJ = P @ J_M
    return (PJ[:2] - np.outer(m[:2] / m[2], PJ[2])) / m[2]


def image_jacobians(P, M, J) -> np.ndarray:
    """Image Jacobians of points M (4, N) with point Jacobians J (N, 4, n): (N, 2, n)."""
    if _jit.ENABLED:
        P, M, J = _c64(P), _c64(M), _c64(J)
        if P.shape == (3, 4) and M.ndim == 2 and M.shape[0] == 4 and J.ndim == 3:
            if J.shape[:2] == (M.shape[1], 4):
                return _kernels.image_jacobians(P, M, J)
    return image_jacobians_reference(P, M, J)


def image_jacobians_reference(P, M, J) -> np.ndarray:
    """:func:`image_jacobians` in numpy."""
    m = P @ M  # (3, N)
    PJ = P @ J  # (N, 3, n)
    uv = (m[:2] / m[2]).T  # (N, 2)
    return (PJ[:, :2, :] - uv[:, :, None] * PJ[:, 2:3, :]) / m[2][:, None, None]


def stereo_image_rows(H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2, use1, use2):
    """Image Jacobians and errors of both cameras, stacked: (J (2 K, n), e (2 K,), 2 K1) [12]-[13].

    The rows of the classical image-based laws on the projective model: the points
    ``M = H̄ M_home`` (M_home: (4, N) at Q0; H_bar, ops_q from
    :meth:`ProjectiveKinematics.forward_and_operators`), their image Jacobians in P1 and P2
    (3, 4), and the errors current - goal of the pixels m1, m2 and g1, g2 (2, N); use1, use2:
    (N,) bool, the markers each camera uses (modelled, seen now and in the goal). Camera 1's
    2 K1 rows come first, marker by marker (u then v); ``J[:2 K1], e[:2 K1]`` are camera 1's
    rows, the rest camera 2's.
    """
    use1 = np.asarray(use1, bool)
    use2 = np.asarray(use2, bool)
    if _jit.ENABLED:
        args = [_c64(x) for x in (H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2)]
        u1, u2 = _jit.mask(use1), _jit.mask(use2)
        N = args[2].shape[1] if args[2].ndim == 2 else -1
        if _rows_shapes_ok(args, u1, u2, N):
            return _kernels.stacked_image_rows(*args, u1, u2)
    return stereo_image_rows_reference(H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2, use1, use2)


def _rows_shapes_ok(args, u1, u2, N) -> bool:
    H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2 = args
    return (
        H_bar.shape == (4, 4)
        and ops_q.ndim == 3
        and ops_q.shape[1:] == (4, 4)
        and M_home.shape[0] == 4
        and P1.shape == P2.shape == (3, 4)
        and m1.shape == m2.shape == g1.shape == g2.shape == (2, N)
        and u1.shape == u2.shape == (N,)
    )


def stereo_image_rows_reference(H_bar, ops_q, M_home, P1, P2, m1, m2, g1, g2, use1, use2):
    """:func:`stereo_image_rows` in numpy (point_jacobians, image_jacobians per camera)."""
    n = np.shape(ops_q)[0]
    J, e = [], []
    for P, use, m, g in ((P1, use1, m1, g1), (P2, use2, m2, g2)):
        M = H_bar @ np.asarray(M_home, float)[:, use]
        JM = point_jacobians_reference(ops_q, M)
        J.append(image_jacobians_reference(P, M, JM).reshape(-1, n))
        e.append((np.asarray(m)[:, use] - np.asarray(g)[:, use]).T.ravel())
    return np.vstack(J), np.concatenate(e), J[0].shape[0]


def prediction_gate(P1, P2, A, H_bar, M_home, use, gate2: float) -> np.ndarray:
    """(N,) bool: ``use`` without the markers whose pixels miss their prediction by > the gate.

    The prediction of marker c is ``H̄ M_home[:, c]``, the model at the measured joints; the miss
    is the squared pixel distance in the worse of P1, P2 (3, 4) (a NaN miss is not above the
    gate). A, M_home: (4, N); use: (N,) bool; gate2: the squared gate, px². A wrong detection
    lying on its epipolar line passes the triangulation's reprojection test, not this one.
    """
    if _jit.ENABLED:
        use_c = _jit.mask(use)
        try:  # the model's own arrays: float64 (the kernel checks the shapes)
            out, ok = _kernels.prediction_gate(P1, P2, _c64(A), H_bar, M_home, use_c, float(gate2))
        except _kernels.TypingError:  # not arrays: the reference takes them
            ok = False
        if ok:
            return out
    return prediction_gate_reference(P1, P2, A, H_bar, M_home, use, gate2)


def prediction_gate_reference(P1, P2, A, H_bar, M_home, use, gate2: float) -> np.ndarray:
    """:func:`prediction_gate` in numpy (the TrajectoryGenerator's gate)."""
    use = np.array(use, dtype=bool)
    k = np.flatnonzero(use)
    if k.shape[0]:
        P12 = np.concatenate((P1, P2))
        x = (P12 @ np.concatenate((A[:, k], H_bar @ M_home[:, k]), axis=1)).reshape(2, 3, 2, -1)
        e = x[:, :2, 0] / x[:, 2:, 0] - x[:, :2, 1] / x[:, 2:, 1]
        miss = (e * e).sum(axis=1).max(axis=0)
        use[k[miss > gate2]] = False
    return use
