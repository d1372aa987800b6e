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

Performance: the partition runs in the control loop, so its cost is the number of numpy calls
(each ~1-4 µs on these sizes, far above its arithmetic): the 4-vector closed forms are Python
floats, the Jacobian rows of all five primitives are one product, the three 6 x 6 Gram matrices
one more, their kernels come from LAPACK's dsyev called directly, and the exponentials are
coefficient rows times one [I, Ĥ, Ĥ²] basis.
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
    Hp = np.asarray(Hp, float)
    return _planar_angle(Hp, Hp @ Hp, A, A_target)


def _planar_angle(Hp, Hp2, A, A_target) -> float:
    K = A.shape[1]
    Z = np.empty((3, 4, K))
    np.matmul(Hp, A, out=Z[0])  # v
    np.matmul(Hp2, A, out=Z[1])  # -u
    np.matmul(Hp2, A_target, out=Z[2])  # -r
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


# --- the same closed forms on lists of Python floats (the partition's inner loop) -------------


def _gcross_l(x, y, z) -> list:
    """gcross of three 4-lists, as a list."""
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


def _dot(x, y) -> float:
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3]


def _scaled(x, k: float) -> list:
    return [x[0] * k, x[1] * k, x[2] * k, x[3] * k]


def _unit_l(x) -> list:
    return _scaled(x, 1.0 / math.sqrt(_dot(x, x)))


def _vec_mat(x, H) -> list:
    """x^T H for a 4-list x and a flat (16,) row-major list H."""
    x0, x1, x2, x3 = x
    return [x0 * H[j] + x1 * H[4 + j] + x2 * H[8 + j] + x3 * H[12 + j] for j in range(4)]


def _mat_vec(H, x) -> list:
    """H x for a flat (16,) row-major list H and a 4-list x."""
    x0, x1, x2, x3 = x
    return [H[i] * x0 + H[i + 1] * x1 + H[i + 2] * x2 + H[i + 3] * x3 for i in (0, 4, 8, 12)]


def _axis_planes_l(x, y) -> tuple[list, list]:
    """Two orthonormal planes through the line of the unit points x, y (kernel of [x; y])."""
    c = _dot(x, y)
    yo = _unit_l([y[i] - c * x[i] for i in range(4)])
    # The basis vector farthest from span(x, y) (its squared distance is >= 1/2).
    k = min(range(4), key=lambda i: x[i] * x[i] + yo[i] * yo[i])
    e = [0.0, 0.0, 0.0, 0.0]
    e[k] = 1.0
    p1 = _unit_l(_gcross_l(x, yo, e))
    return p1, _unit_l(_gcross_l(x, yo, p1))


def _pixel_gap2(Pl, x, y) -> float:
    """Largest squared pixel distance, over the cameras' rows Pl (6 4-lists), of points x, y."""
    worst = 0.0
    for c in (0, 3):
        zx, zy = _dot(Pl[c + 2], x), _dot(Pl[c + 2], y)
        du = _dot(Pl[c], x) / zx - _dot(Pl[c], y) / zy
        dv = _dot(Pl[c + 1], x) / zx - _dot(Pl[c + 1], y) / zy
        worst = max(worst, du * du + dv * dv)
    return worst


_KINDS = (TRANSLATION, REVOLUTION, PLANAR_REVOLUTION)
# Rows of the stacked primitive products (n, 2, 4, 5) (plane rows Ĥ^T z, point rows Ĥ z, for the
# columns z = a, p1, p2, A_c, X2) that each primitive uses, and the primitives of each mechanism.
_ROW_OF = np.array([0, 0, 0, 1, 1])
_COL_OF = np.arange(5)
_FIRST, _SECOND = (1, 3, 0), (2, 4, 3)  # translation [14]: p1, p2; hinge [15]: A_c, X2; planar [16]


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
    ai_arr = plane_at_infinity(ops_q) if a_inf is None else np.asarray(a_inf, float)
    ai = ai_arr.tolist()
    face = np.asarray(face)
    K = face.shape[0]
    # B[0] = F, B[1] = Fs: the face markers, current and target, unit columns.
    B = np.stack((A, A_target))[:, :, face]
    B /= np.sqrt((B * B).sum(axis=1))[:, None, :]
    F, Fs = B[0], B[1]

    # Face planes: least-squares planes, oriented like gcross of the first three markers.
    Gf = B @ B.transpose(0, 2, 1)
    tri = B[:, :, :3].transpose(0, 2, 1).tolist()
    planes = []
    for i in range(2):
        p = _dsyev(Gf[i])[1][:, 0].tolist()
        planes.append(p if _dot(_gcross_l(*tri[i]), p) >= 0.0 else [-x for x in p])
    a, a_s = planes

    if centre is None:
        # Centroid in the chart of a_∞, keeping the markers' sign of ρ.
        W = ai_arr @ B  # (2, K)
        C = (B @ (1.0 / W)[:, :, None]).tolist()
        w0 = W[:, 0].tolist()
        A_c = _scaled([v[0] for v in C[0]], math.copysign(1.0, w0[0]))
        A_cs = _scaled([v[0] for v in C[1]], math.copysign(1.0, w0[1]))
        A_c = _scaled(A_c, 1.0 / math.sqrt(_dot(A_c, A_c)))
        A_cs = _scaled(A_cs, 1.0 / math.sqrt(_dot(A_cs, A_cs)))
    else:
        A_c = _unit_l(A[:, centre].tolist())
        A_cs = _unit_l(A_target[:, centre].tolist())

    # a_t = H_t(-τ)^-T a* [18]: the plane of the pencil (a*, a_∞) through A_c, i.e. the target
    # plane translated back onto the centre. Equal to [18] for operators of one frame, and it
    # lets the three kernels be solved together.
    k_t = _dot(a_s, A_c) / _dot(ai, A_c)
    a_t = _unit_l([a_s[i] - k_t * ai[i] for i in range(4)])
    cos_planes = _dot(a, a_t)
    exact_parallel = 1.0 - abs(cos_planes) < _PARALLEL_PLANES
    if not exact_parallel:
        # Second point of the hinge axis a ∩ a_t: A_c plus the axis' point at infinity
        # a ∩ a_t ∩ a_∞, at unit distance in the chart of a_∞ (a finite, well separated point;
        # the meet a ∩ a_t ∩ A_c^⊥ drifts towards infinity as the planes align).
        D = _unit_l(_gcross_l(a, a_t, ai))
        w_c = _dot(ai, A_c)
        X2 = _unit_l([A_c[i] / w_c + D[i] for i in range(4)])
        if w_c < 0.0:
            X2 = [-x for x in X2]
    else:
        # Same plane (a zero hinge, or backside-up: half a turn about the line from A_c to the
        # farthest face marker).
        Ac = np.array(A_c)
        X2 = F[:, int(np.argmax(((F - Ac[:, None]) ** 2).sum(axis=0)))].tolist()
    cc = _dot(A_c, A_cs)
    # The centre already on target (in pixels): decided first, so that no ill-defined axis
    # reaches [18].
    Pl = P1.tolist() + P2.tolist()
    trans_zero = _pixel_gap2(Pl, A_c, A_cs) <= pixel_tol * pixel_tol
    p1, p2 = (A_c, A_c) if trans_zero else _axis_planes_l(A_c, A_cs)

    # Stacked Jacobians [14]-[16] on the column-equilibrated operators Ĥ_j|Q / ||Ĥ_j|Q||_F: plane
    # rows Ĥ^T z and point rows Ĥ z of the primitives z in one product, then the 6 x 6 Gram
    # matrix of each mechanism as the sum of its two primitives' Grams.
    d = 1.0 / np.sqrt(np.einsum("jkl,jkl->j", ops_q, ops_q))
    opsd = ops_q * d[:, None, None]
    Y = (
        np.concatenate((opsd.transpose(0, 2, 1), opsd), axis=1) @ np.array([a, p1, p2, A_c, X2]).T
    )  # (n, 8, 5)
    Q = Y.reshape(n, 2, 4, 5)[:, _ROW_OF, :, _COL_OF]  # (5, n, 4): Jacobian rows per primitive
    Gc = Q @ Q.transpose(0, 2, 1)
    eig = [_dsyev(Gc[i] + Gc[j]) for i, j in zip(_FIRST, _SECOND)]
    V0 = np.array([e[1][:, 0] for e in eig])  # (3, n): kernel vectors of J D
    Hf = (V0 @ opsd.reshape(n, 16)).tolist()  # Σ_j (D v)_j Ĥ_j|Q per mechanism
    vl = (V0 * d).tolist()

    # Status and scale of each mechanism (see mechanisms.mechanism_from_gram).
    rows, status, svl = [], [], []
    for i in range(3):
        sv = [math.sqrt(x) if x > 0.0 else 0.0 for x in reversed(eig[i][0].tolist())]
        H = Hf[i]
        fixing = math.sqrt(sum(x * x for x in H))
        st = mech.classify(sv, fixing, rtol, singular_rtol)
        k = 0.0
        if st == OK:
            if i == 0:
                k = 1.0 / math.sqrt(sum(x * x for x in vl[i]))
            else:
                s2 = -0.5 * sum(H[4 * r + c] * H[4 * c + r] for r in range(4) for c in range(4))
                if s2 > 0.0:
                    k = 1.0 / math.sqrt(s2)
                else:  # the kernel is no rotation (cannot happen for a consistent model)
                    st = NOT_REACHABLE
            if max(vl[i], key=abs) < 0.0:
                k = -k
        status.append(st)
        svl.append(sv)
        rows.append(k)

    # [17]: τ on the transversal plane A_c - (A_c . A_c*) A_c* through A_c*; orient Ĥ_t to τ >= 0.
    tau = 0.0
    run = (
        _worst_status(status, trans_zero, exact_parallel and cos_planes > 0.0) == OK
        and not trans_zero
    )
    if run:
        a_cs = [A_c[i] - cc * A_cs[i] for i in range(4)]
        tau = -_dot(a_cs, A_c) / (rows[0] * _dot(a_cs, _mat_vec(Hf[0], A_c)))
        if tau < 0.0:
            rows[0], tau = -rows[0], -tau
    R = np.array(
        [[k * x for x in vl[i]] + [k * x for x in Hf[i]] + svl[i] for i, k in enumerate(rows)]
    )  # (3, n + 16 + n): q_hat, H_hat, singular values of each mechanism
    mechs = [
        Mechanism(
            _KINDS[i],
            R[i, :n],
            R[i, n : n + 16].reshape(4, 4),
            status[i],
            R[i, n + 16 :],
            R[i, :n][:, None] if status[i] == OK else eig[i][1][:, :1] * d[:, None],
        )
        for i in range(3)
    ]
    translation, hinge, planar = mechs
    if trans_zero:
        translation = mech.degenerate_mechanism(TRANSLATION, n)
    hinge_zero = exact_parallel and cos_planes > 0.0
    if hinge_zero:
        hinge = mech.degenerate_mechanism(REVOLUTION, n)
    vecs = np.array([A_c, A_cs, a, a_s, a_t])
    worst = _worst(translation, hinge, planar)
    if worst != OK:
        return Partition(
            0.0, 0.0, 0.0, translation, hinge, planar, worst, (False, False, False), *vecs
        )

    # The operators' powers and [I, Ĥ, Ĥ²] as a basis for the exponentials [8] needed below.
    Hs = R[:, n : n + 16].reshape(3, 4, 4)
    Hs2 = Hs @ Hs
    basis = np.concatenate((_I4.reshape(1, 16), R[:, n : n + 16], Hs2.reshape(3, 16)))
    theta_r = 0.0
    if not hinge_zero:
        # [19]-[21]; A_d: the face markers projected (in R^4) onto the least-squares plane a, the
        # one with the widest circle conditions [20] best.
        Hr = [rows[1] * x for x in Hf[1]]
        if exact_parallel:
            theta_r = math.pi
        else:
            tH = _vec_mat(a_t, Hr)
            tH2 = _vec_mat(tH, Hr)
            aH = _vec_mat(a, Hr)
            P = (np.array([tH, tH2, a_t, a]) @ F).tolist()
            # (x - a (a . x)) for x = the face markers: A_d.
            c1, c2, c3 = _dot(tH, a), _dot(tH2, a), cos_planes
            ps = [P[0][j] - c1 * P[3][j] for j in range(K)]
            pc = [P[1][j] - c2 * P[3][j] for j in range(K)]
            k = max(range(K), key=lambda i: ps[i] * ps[i] + pc[i] * pc[i])
            theta_r = _hinge_root(
                P[2][k] - c3 * P[3][k] + pc[k],
                ps[k],
                -pc[k],
                cos_planes,
                _dot(aH, a_t),
                _dot(_vec_mat(aH, Hr), a_t),
            )
    # Targets translated and hinged back [18], [22]: H_r(-θr) (I - τ Ĥt) Fs.
    sr, cr1 = math.sin(theta_r), 1.0 - math.cos(theta_r)
    M = (
        np.array([[1.0, -tau, 0.0, 0.0, 0.0, 0.0, 0.0], [1.0, 0.0, -sr, 0.0, 0.0, cr1, 0.0]])
        @ basis
    ).reshape(2, 4, 4)
    Fr = M[1] @ (M[0] @ Fs)
    theta_p = _planar_angle(Hs[2], Hs2[2], F, Fr)

    # Degenerate parts, judged by the pixel motion they cause in either camera.
    sp, cp1 = math.sin(theta_p), 1.0 - math.cos(theta_p)
    Rots = (
        np.array([[1.0, 0.0, sr, 0.0, 0.0, cr1, 0.0], [1.0, 0.0, 0.0, sp, 0.0, 0.0, cp1]]) @ basis
    ).reshape(2, 4, 4)
    XY = np.concatenate((F[None], Rots @ F))  # (3, 4, K): markers, hinged, planar-revolved
    x = (np.concatenate((P1, P2)) @ XY).reshape(3, 2, 3, K)
    uv = x[:, :, :2] / x[:, :, 2:]
    e = uv[1:] - uv[0]
    px = (e * e).sum(axis=2).max(axis=(1, 2)).tolist()
    tol2 = pixel_tol * pixel_tol
    hinge_deg = hinge_zero or px[0] <= tol2
    planar_deg = px[1] <= tol2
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
        (trans_zero, hinge_deg, planar_deg),
        *vecs,
    )


def _worst_status(status, trans_zero: bool, hinge_zero: bool) -> str:
    """_worst of the three statuses with zero components counted as ok."""
    st = set(status[i] for i, zero in enumerate((trans_zero, hinge_zero, False)) if not zero)
    if NOT_REACHABLE in st:
        return NOT_REACHABLE
    if SINGULAR in st:
        return SINGULAR
    return OK
