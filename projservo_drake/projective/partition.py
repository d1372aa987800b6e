"""Partition of a reaching task into a translation, a hinge and a planar revolution [17]-[22].

The task: the tool's markers are at ``A`` and must reach ``A_target`` (both (4, N), projective
frame, oriented, any positive scale per column); ``face`` indexes the markers of the planar face.
It is rewritten as ``A_target ~ H_t(τ) H_r(θr) H_p(θp) A`` (the desired motion [23] at σ = 1):

1. translation of the centre ``A_c`` to ``A_c*`` along their axis [14], distance-to-target τ [17],
   removed backwards from the target [18];
2. hinge: revolution about the intersection of the face plane ``a`` and the translated target
   plane ``a_t`` [15], angle θr from [19]-[21] with the root that does not lay the face
   backside-up, removed backwards [22];
3. planar revolution of ``a`` about ``A_c`` [16], angle θp bringing the markers onto their
   (translated, hinged) targets.
Both rotations fix ``A_c``, and ``Ĥ_p`` keeps ``a``: each part leaves the previous ones intact.

Conventions followed here (notes section 5, with the choices they leave open):
- Face plane: least-squares plane of the face markers (smallest right singular vector), oriented
  like the generalized cross product of the first three face markers (``face[:3]`` must not be
  collinear). That orientation is invariant under projective displacements with det 1, so ``a``
  and ``a*`` are consistently oriented.
- Centre: a marker index, or (``centre=None``) the centroid of the face markers in the affine chart
  of the plane at infinity ``a_∞``, which is the common left kernel of the joint operators
  (``a_∞^T Ĥ_j = 0`` for every conjugate of se(3)). In that chart the centroid is a body point,
  so ``A_c*`` is exactly the image of ``A_c``.
- τ uses ``||q_hat_t|| = 1`` (mechanisms module) and is >= 0 by orientation of ``Ĥ_t``.
- ``a_t`` is taken as the plane of the pencil (a*, a_∞) through A_c (the target plane translated
  onto the centre), which equals [18]'s ``H_t(-τ)^-T a*`` for operators of one frame and lets the
  three kernels be solved together; the target markers are removed by [18] with ``Ĥ_t``. The
  hinge axis is the line from A_c to the point at infinity ``a ∩ a_t ∩ a_∞``.
- θr: [19]-[21] on a point ``A_d`` of the least-squares face plane (the face marker projected on
  it, the one with the widest circle), both roots ``φ ± arccos(-p0 / R)``, keeping the one for
  which ``H_r(θ)^-T a`` is a positive multiple of ``a_t``; wrapped to (-π, π].
- θp: the same circle equation written in the rotation's own plane: the rotating parts
  ``-Ĥ_p² A`` of the current and target markers satisfy ``-Ĥ_p² A_er ~ cos θ (-Ĥ_p² A_e) +
  sin θ (Ĥ_p A_e)`` with a positive factor; a least-squares fit pooled over the face markers gives
  (cos, sin) and θp = atan2, which is the root that brings ``A_e`` onto ``A_er``, not its mirror.
- Degenerate parts are judged in pixels of both cameras (``P1, P2``): the centre already on its
  target (``|A_c - A_c*| <= pixel_tol``), the face already in the target plane (the hinge would
  move no face marker by more than ``pixel_tol``), the markers already on their targets after the
  hinge. Such a part is zero: angle 0, mechanism with status ``degenerate``. ``pixel_tol`` defaults
  to ``DEFAULT_PIXEL_TOL = 0.1`` px, below typical marker noise, so that what is zeroed is
  invisible anyway. A face already in the target plane but backside-up gets θr = π about the line
  from the centre to the face marker farthest from it.

Performance: the partition runs in the control loop (target <= ~100 µs): plain numpy on
4-vectors and 4 x 4 operators, closed forms in Python floats where numpy's per-call overhead
would dominate, the kernels from 6 x 6 Gram matrices by LAPACK's dsyev called directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dsyev as _dsyev

from projservo_drake.projective import mechanisms as mech
from projservo_drake.projective.mechanisms import (
    NOT_REACHABLE,
    OK,
    PLANAR_REVOLUTION,
    REVOLUTION,
    SINGULAR,
    TRANSLATION,
    Mechanism,
)

DEFAULT_PIXEL_TOL = 0.1
# 1 - |a . a_t| (unit 4-vectors) below which the face and target planes coincide numerically
# (an angle of ~1e-6 in R^4, far below any pixel; above it their meet is accurate to ~1e-10).
_PARALLEL_PLANES = 1e-12
_I4 = np.eye(4)


@dataclass(frozen=True, slots=True)
class Partition:
    """Result of :func:`partition`; all 4-vectors in the projective frame, unit 4-norm.

    tau: distance-to-target [17] (>= 0, units of ``||q_hat_t|| = 1``).
    theta_r, theta_p: hinge and planar angles, radians, in (-π, π].
    translation, hinge, planar: the mechanisms (``q_hat`` (n,), ``H_hat`` (4, 4)).
    status: ``ok`` | ``not_reachable`` | ``singular`` (worst mechanism; a ``degenerate``, i.e.
        zero, component is ok). When not ok, τ and the angles are 0 and must not be used.
    degenerate: (translation, hinge, planar) zero components.
    centre, centre_target: ``A_c``, ``A_c*`` (4,).
    face_plane, target_plane, translated_plane: ``a``, ``a*``, ``a_t`` (4,), oriented alike.
    """

    tau: float
    theta_r: float
    theta_p: float
    translation: Mechanism
    hinge: Mechanism
    planar: Mechanism
    status: str
    degenerate: tuple
    centre: np.ndarray
    centre_target: np.ndarray
    face_plane: np.ndarray
    target_plane: np.ndarray
    translated_plane: np.ndarray

    @property
    def ok(self) -> bool:
        return self.status == OK

    @property
    def errors(self) -> np.ndarray:
        """(3,) the Cartesian error (τ, θr, θp) of directTHREE [26]."""
        return np.array([self.tau, self.theta_r, self.theta_p])


# --- small closed forms on 4-vectors (Python floats: numpy call overhead dominates here) -------


def gcross(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(4,) generalized cross product ``w_k = det[x y z e_k]``: the plane through three points.

    ``w @ M = det[x y z M]``, so ``w`` is orthogonal to x, y, z, and it transforms as ``H^-T``
    under ``det H = 1`` (orientation kept). Also: the point common to three planes.
    """
    x0, x1, x2, x3 = x.tolist()
    y0, y1, y2, y3 = y.tolist()
    z0, z1, z2, z3 = z.tolist()
    m01 = y0 * z1 - y1 * z0
    m02 = y0 * z2 - y2 * z0
    m03 = y0 * z3 - y3 * z0
    m12 = y1 * z2 - y2 * z1
    m13 = y1 * z3 - y3 * z1
    m23 = y2 * z3 - y3 * z2
    return np.array(
        [
            -(x1 * m23 - x2 * m13 + x3 * m12),
            x0 * m23 - x2 * m03 + x3 * m02,
            -(x0 * m13 - x1 * m03 + x3 * m01),
            x0 * m12 - x1 * m02 + x2 * m01,
        ]
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def _axis_planes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(2, 4) orthonormal planes through the line of the unit points x, y (kernel of [x; y])."""
    yo = y - float(x @ y) * x
    yo = yo / math.sqrt(float(yo @ yo))
    # The basis vector farthest from span(x, y) (its squared distance is >= 1/2).
    k = int(np.argmin(x * x + yo * yo))
    p1 = _unit(gcross(x, yo, _I4[k]))
    p2 = _unit(gcross(x, yo, p1))
    return np.array([p1, p2])


def _rot(H: np.ndarray, H2: np.ndarray, theta: float) -> np.ndarray:
    return _I4 + math.sin(theta) * H + (1.0 - math.cos(theta)) * H2


def _gram(JT: np.ndarray, d: np.ndarray) -> np.ndarray:
    Je = JT * d[:, None]
    return Je @ Je.T


def _wrap(theta: float) -> float:
    """Angle in (-π, π]."""
    return math.pi - (math.pi - theta) % (2.0 * math.pi)


def plane_at_infinity(ops_q: np.ndarray) -> np.ndarray:
    """(4,) unit plane ``a_∞`` with ``a_∞^T Ĥ_j|Q ~ 0`` for all joints (least squares).

    Every operator conjugate to se(3) by ``H_PE`` annihilates ``a_∞ = H_PE^T e_4`` from the left
    (its Euclidean form has a zero last row). It is a property of the frame, constant over a run.
    Sign arbitrary. ops_q: (n, 4, 4), n >= 2 non-parallel joints.
    """
    W = ops_q.transpose(1, 0, 2).reshape(4, -1)
    return _dsyev(W @ W.T)[1][:, 0].copy()


def face_plane(M: np.ndarray) -> np.ndarray:
    """(4,) oriented least-squares plane of points ``M`` (4, K), K >= 3.

    Smallest eigenvector of ``M M^T`` (columns scaled to unit norm first), oriented positive on
    the generalized cross product of ``M[:, 0], M[:, 1], M[:, 2]``.
    """
    M = M / np.sqrt(np.einsum("ik,ik->k", M, M))
    a = _dsyev(M @ M.T)[1][:, 0]
    return -a if float(gcross(M[:, 0], M[:, 1], M[:, 2]) @ a) < 0.0 else a.copy()


def hinge_angle(a: np.ndarray, a_t: np.ndarray, Hr: np.ndarray, A_d: np.ndarray) -> float:
    """Hinge angle θr [19]-[21]: the rotation ``exp(θ Ĥr)`` of plane ``a`` onto ``a_t``.

    a, a_t: (4,) planes meeting in the axis of the unit operator Hr (4, 4); A_d: (4,) a point of
    ``a`` off the axis. Solves ``a_t^T H_r(θ) A_d = 0``, i.e. ``p0 + ps sin θ + pc cos θ = 0``,
    and keeps the root for which ``H_r(θ)^-T a`` is a positive multiple of ``a_t`` (the face is
    not laid backside-up). Radians in (-π, π].
    """
    Hr2 = Hr @ Hr
    tH = a_t @ Hr
    tH2 = a_t @ Hr2
    pc = -float(tH2 @ A_d)
    return _hinge_root(
        float(a_t @ A_d) - pc,
        float(tH @ A_d),
        pc,
        float(a @ a_t),
        float((a @ Hr) @ a_t),
        float((a @ Hr2) @ a_t),
    )


def _hinge_root(p0, ps, pc, g0, g1, g2) -> float:
    R = math.hypot(ps, pc)
    phi = math.atan2(ps, pc)
    d = math.acos(min(1.0, max(-1.0, -p0 / R)))
    best, best_dot = 0.0, -math.inf
    for theta in (phi + d, phi - d):
        # a_t . H_r(θ)^-T a = a^T H_r(-θ) a_t, with g_k = a^T Ĥ^k a_t.
        dot = g0 - math.sin(theta) * g1 + (1.0 - math.cos(theta)) * g2
        if dot > best_dot:
            best, best_dot = theta, dot
    return _wrap(best)


def planar_angle(Hp: np.ndarray, A: np.ndarray, A_target: np.ndarray) -> float:
    """θp with ``exp(θp Ĥp) A ~ A_target`` (positive factor), pooled over columns (4, K).

    Hp: (4, 4) unit operator of a planar revolution; A: face points; A_target: their targets
    already translated and hinged back (``A_ir``). Radians in (-π, π].

    Per marker e, the rotating parts satisfy ``r = k_e (cos θ u + sin θ v)`` with ``u = -Ĥ² A``,
    ``v = Ĥ A``, ``r = -Ĥ² A_target`` and ``k_e > 0``; (cos, sin) comes from the 2 x 2 normal
    equations up to the positive factor k_e / det_e (the markers' scales differ, so the normal
    equations cannot be pooled). The unit directions are averaged with the squared radius as
    weight, so that markers near the axis count little.
    """
    K = A.shape[1]
    Z = np.empty((3, 4, K))
    np.matmul(Hp, A, out=Z[0])  # v
    np.matmul(Hp, Z[0], out=Z[1])  # -u
    np.matmul(Hp @ Hp, A_target, out=Z[2])  # -r
    g = np.einsum("aik,bik->abk", Z, Z).reshape(9, K).tolist()
    sc = ss = 0.0
    for k in range(K):
        g11, g12, g22 = g[4][k], -g[3][k], g[0][k]
        b1, b2 = g[5][k], -g[2][k]
        c = g22 * b1 - g12 * b2
        s = g11 * b2 - g12 * b1
        h = math.hypot(c, s)
        if h > 0.0:
            sc += g11 * c / h
            ss += g11 * s / h
    return math.atan2(ss, sc)


def _worst(*ms: Mechanism) -> str:
    st = {m.status for m in ms}
    if NOT_REACHABLE in st:
        return NOT_REACHABLE
    if SINGULAR in st:
        return SINGULAR
    return OK


def _oriented_plane(F: np.ndarray) -> np.ndarray:
    a = _dsyev(F @ F.T)[1][:, 0]
    c = F[:, :3].T.tolist()
    g = _gcross_l(c[0], c[1], c[2])
    al = a.tolist()
    return a if g[0] * al[0] + g[1] * al[1] + g[2] * al[2] + g[3] * al[3] >= 0.0 else -a


_T16 = np.arange(16).reshape(4, 4).T.ravel()  # flat index of the transpose
_KINDS = (TRANSLATION, REVOLUTION, PLANAR_REVOLUTION)


def _mechanisms(ops_q, opsf, d, lam, V, rtol, singular_rtol) -> list[Mechanism]:
    """The three mechanisms from batched Gram eigen-decompositions (see mechanism_from_gram)."""
    v = V[:, :, 0] * d
    H = v @ opsf
    fixing = np.sqrt(np.einsum("ij,ij->i", H, H)).tolist()
    s2 = (-0.5 * np.einsum("ij,ij->i", H, H[:, _T16])).tolist()
    sv = np.sqrt(np.maximum(lam[:, ::-1], 0.0))
    svl = sv.tolist()
    vl = v.tolist()
    k = [0.0, 0.0, 0.0]
    status = [OK, OK, OK]
    for i in range(3):
        st = mech.classify(svl[i], fixing[i], rtol, singular_rtol)
        if st == OK:
            if i == 0:
                ki = 1.0 / math.sqrt(sum(x * x for x in vl[i]))
            elif s2[i] > 0.0:
                ki = 1.0 / math.sqrt(s2[i])
            else:
                st, ki = NOT_REACHABLE, 0.0
            k[i] = ki if max(vl[i], key=abs) >= 0.0 else -ki
        status[i] = st
    kk = np.array(k)[:, None]
    q = v * kk
    Hk = (H * kk).reshape(3, 4, 4)
    return [
        Mechanism(
            _KINDS[i],
            q[i],
            Hk[i],
            status[i],
            sv[i],
            q[i][:, None] if status[i] == OK else V[i][:, :1] * d[:, None],
        )
        for i in range(3)
    ]


def _gcross_l(x, y, z):
    x0, x1, x2, x3 = x
    y0, y1, y2, y3 = y
    z0, z1, z2, z3 = z
    m01 = y0 * z1 - y1 * z0
    m02 = y0 * z2 - y2 * z0
    m03 = y0 * z3 - y3 * z0
    m12 = y1 * z2 - y2 * z1
    m13 = y1 * z3 - y3 * z1
    m23 = y2 * z3 - y3 * z2
    return [
        -(x1 * m23 - x2 * m13 + x3 * m12),
        x0 * m23 - x2 * m03 + x3 * m02,
        -(x0 * m13 - x1 * m03 + x3 * m01),
        x0 * m12 - x1 * m02 + x2 * m01,
    ]


def partition(
    A: np.ndarray,
    A_target: np.ndarray,
    *,
    face,
    ops_q: np.ndarray,
    P1: np.ndarray,
    P2: np.ndarray,
    centre: int | None = None,
    pixel_tol: float = DEFAULT_PIXEL_TOL,
    rtol: float = mech.DEFAULT_RTOL,
    singular_rtol: float = mech.DEFAULT_SINGULAR_RTOL,
    a_inf: np.ndarray | None = None,
) -> Partition:
    """Partition the task ``A -> A_target`` into (τ, θr, θp) and three mechanisms [17]-[22].

    A, A_target: (4, N) current and target markers, oriented (one sign of ρ for all).
    face: (K,) indices of the face markers, K >= 3, ``face[:3]`` not collinear.
    ops_q: (n, 4, 4) joint operators at the current configuration Q [25].
    P1, P2: (3, 4) cameras of the same projective frame (for the pixel thresholds only).
    centre: marker index, or None for the face centroid in the chart of ``a_∞``.
    pixel_tol: degenerate-part threshold, pixels. rtol, singular_rtol: see mechanisms.
    a_inf: (4,) plane_at_infinity(ops_q) if already known; it is a property of the frame,
        constant over a run, so callers in a loop should pass it.
    """
    n = ops_q.shape[0]
    ai = plane_at_infinity(ops_q) if a_inf is None else np.asarray(a_inf, float)
    F = A[:, face]
    Fs = A_target[:, face]
    F = F / np.sqrt(np.einsum("ik,ik->k", F, F))
    Fs = Fs / np.sqrt(np.einsum("ik,ik->k", Fs, Fs))
    K = F.shape[1]
    a = _oriented_plane(F)
    a_s = _oriented_plane(Fs)

    if centre is None:
        w = ai @ F
        ws = ai @ Fs
        # Centroid in the chart of a_∞, keeping the markers' sign of ρ.
        A_c = F @ (1.0 / w)
        A_cs = Fs @ (1.0 / ws)
        A_c *= math.copysign(1.0 / math.sqrt(float(A_c @ A_c)), float(w[0]))
        A_cs *= math.copysign(1.0 / math.sqrt(float(A_cs @ A_cs)), float(ws[0]))
    else:
        A_c = A[:, centre] / math.sqrt(float(A[:, centre] @ A[:, centre]))
        A_cs = A_target[:, centre] / math.sqrt(float(A_target[:, centre] @ A_target[:, centre]))

    # a_t = H_t(-τ)^-T a* [18]: the plane of the pencil (a*, a_∞) through A_c, i.e. the target
    # plane translated back onto the centre. Equal to [18] for operators of one frame, and it
    # lets the three kernels be solved together.
    a_t = a_s - (float(a_s @ A_c) / float(ai @ A_c)) * ai
    a_t = a_t / math.sqrt(float(a_t @ a_t))
    cos_planes = float(a @ a_t)
    exact_parallel = 1.0 - abs(cos_planes) < _PARALLEL_PLANES
    if not exact_parallel:
        # Second point of the hinge axis a ∩ a_t: A_c plus the axis' point at infinity
        # a ∩ a_t ∩ a_∞, at unit distance in the chart of a_∞ (a finite, well separated point;
        # the meet a ∩ a_t ∩ A_c^⊥ drifts towards infinity as the planes align).
        D = gcross(a, a_t, ai)
        w_c = float(ai @ A_c)
        X2 = A_c / w_c + D / math.sqrt(float(D @ D))
        X2 = X2 / math.sqrt(float(X2 @ X2)) * math.copysign(1.0, w_c)
    else:
        # Same plane (a zero hinge, or backside-up: half a turn about the line from A_c to the
        # farthest face marker).
        X2 = F[:, int(np.argmax(((F - A_c[:, None]) ** 2).sum(axis=0)))]
    cc = float(A_c @ A_cs)
    # The centre already on target (in pixels): decided first, so that no ill-defined axis
    # reaches [18].
    x = (np.concatenate((P1, P2)) @ np.array([A_c, A_cs]).T).reshape(2, 3, 2)
    uv = x[:, :2] / x[:, 2:]
    e = uv[:, :, 0] - uv[:, :, 1]
    trans_zero = float((e * e).sum(axis=1).max()) <= pixel_tol * pixel_tol
    if trans_zero:
        p12 = np.array([A_c, A_c])
    else:
        B = np.array([A_c, A_cs])
        p12 = _dsyev(B.T @ B)[1][:, :2].T  # kernel of [A_c; A_c*]: planes through the axis

    # Stacked Jacobians (transposed, n x 8): translation [14], hinge [15], planar [16].
    PL = np.array([a, p12[0], p12[1]]) @ ops_q  # (n, 3, 4): Ĥ_j^T of the planes
    PA = ops_q @ np.array([A_c, X2]).T  # (n, 4, 2): Ĥ_j of the points
    JT = np.empty((3, n, 8))
    JT[0] = PL[:, 1:].reshape(n, 8)
    JT[1, :, :4] = PA[:, :, 0]
    JT[1, :, 4:] = PA[:, :, 1]
    JT[2, :, :4] = PL[:, 0]
    JT[2, :, 4:] = PA[:, :, 0]
    d = 1.0 / np.sqrt(np.einsum("jkl,jkl->j", ops_q, ops_q))
    JT *= d[:, None]
    G = JT @ JT.transpose(0, 2, 1)
    eig = [_dsyev(G[i]) for i in range(3)]
    lam = np.array([e[0] for e in eig])
    V = np.array([e[1] for e in eig])
    translation, hinge, planar = _mechanisms(
        ops_q, ops_q.reshape(n, 16), d, lam, V, rtol, singular_rtol
    )
    if trans_zero:
        translation = mech.degenerate_mechanism(TRANSLATION, n)
    hinge_zero = exact_parallel and cos_planes > 0.0
    if hinge_zero:
        hinge = mech.degenerate_mechanism(REVOLUTION, n)
    worst = _worst(translation, hinge, planar)
    if worst != OK:
        return Partition(
            0.0,
            0.0,
            0.0,
            translation,
            hinge,
            planar,
            worst,
            (False, False, False),
            A_c,
            A_cs,
            a,
            a_s,
            a_t,
        )

    # [17]: τ on the transversal plane A_c - (A_c . A_c*) A_c* through A_c*; orient Ĥ_t to τ >= 0.
    if trans_zero:
        tau = 0.0
        Ft = Fs
    else:
        a_cs = A_c - cc * A_cs
        Ht = translation.H_hat
        tau = -float(a_cs @ A_c) / float(a_cs @ (translation.q_hat @ PA[:, :, 0]))
        if tau < 0.0:
            translation = Mechanism(
                TRANSLATION,
                -translation.q_hat,
                -Ht,
                OK,
                translation.singular_values,
                -translation.basis,
            )
            tau = -tau
        Ft = Fs - tau * (translation.H_hat @ Fs)  # [18]

    # [19]-[21]; A_d: the face markers projected (in R^4) onto the least-squares plane a, the one
    # with the widest circle conditions [20] best.
    if hinge_zero:
        theta_r, Fr, Hrm = 0.0, Ft, _I4
    else:
        Hr = hinge.H_hat
        Hr2 = Hr @ Hr
        if exact_parallel:
            theta_r = math.pi
        else:
            Ad = F - np.outer(a, a @ F)
            tH = a_t @ Hr
            tH2 = a_t @ Hr2
            ps = (tH @ Ad).tolist()
            pc = (tH2 @ Ad).tolist()
            k = max(range(K), key=lambda i: ps[i] * ps[i] + pc[i] * pc[i])
            theta_r = _hinge_root(
                float(a_t @ Ad[:, k]) + pc[k],
                ps[k],
                -pc[k],
                cos_planes,
                float((a @ Hr) @ a_t),
                float((a @ Hr2) @ a_t),
            )
        Hrm = _rot(Hr, Hr2, theta_r)
        Fr = _rot(Hr, Hr2, -theta_r) @ Ft  # [22]

    Hp = planar.H_hat
    Hp2 = Hp @ Hp
    theta_p = planar_angle(Hp, F, Fr)

    # Degenerate parts, judged by the pixel motion they cause in either camera.
    m = 1 + 2 * K
    XY = np.empty((4, 2 * m))
    XY[:, 0] = A_c
    XY[:, 1 : K + 1] = F
    XY[:, K + 1 : m] = F
    XY[:, m] = A_c if trans_zero else A_cs
    XY[:, m + 1 : m + K + 1] = Hrm @ F
    XY[:, m + K + 1 :] = _rot(Hp, Hp2, theta_p) @ F
    x = (np.concatenate((P1, P2)) @ XY).reshape(2, 3, 2 * m)
    uv = x[:, :2] / x[:, 2:]
    e = uv[:, :, :m] - uv[:, :, m:]
    px = ((e * e).sum(axis=1).max(axis=0)).tolist()
    tol2 = pixel_tol * pixel_tol
    trans_deg = trans_zero
    hinge_deg = hinge_zero or max(px[1 : K + 1]) <= tol2
    planar_deg = max(px[K + 1 :]) <= tol2
    if hinge_deg and not hinge_zero:
        theta_r = 0.0
        hinge = mech.degenerate_mechanism(REVOLUTION, n)
    if planar_deg:
        theta_p = 0.0
    return Partition(
        tau,
        theta_r,
        theta_p,
        translation,
        hinge,
        planar,
        OK,
        (trans_deg, hinge_deg, planar_deg),
        A_c,
        A_cs,
        a,
        a_s,
        a_t,
    )
