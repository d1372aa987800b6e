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

Performance: the partition runs in the control loop. :func:`partition` runs one compiled kernel
(projective/_kernels.py: the same steps as loops, the eigenproblems by tridiagonal QL) unless
``PROJSERVO_JIT=0`` (projective/_jit.py). Its reference :func:`partition_reference` (and
:func:`face_side_reference`) keeps the cost of numpy calls low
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

from projservo_drake.projective import _jit
from projservo_drake.projective import mechanisms as mech
from projservo_drake.projective._floats import dot as _dot
from projservo_drake.projective._floats import mat_vec as _mat_vec
from projservo_drake.projective._floats import vec_mat as _vec_mat
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.mechanisms import (
    DEGENERATE,
    NOT_REACHABLE,
    OK,
    PLANAR_REVOLUTION,
    REVOLUTION,
    SINGULAR,
    TRANSLATION,
    Mechanism,
)
from projservo_drake.projective.stereo import ProjectiveError

if _jit.ENABLED:
    from projservo_drake.projective import _kernels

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
    return np.array(_gcross_l(x.tolist(), y.tolist(), z.tolist()))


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


def _scaled(x, k: float) -> list:
    return [x[0] * k, x[1] * k, x[2] * k, x[3] * k]


def _unit_l(x) -> list:
    return _scaled(x, 1.0 / math.sqrt(_dot(x, x)))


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
_GRAMS_PER_PRIMITIVE = "jki,lki->ijl"  # rows (n, 4, k) of k primitives -> their Grams (k, n, n)


class FaceSide:
    """One side of a task (current or target) as the partition uses it.

    F: (4, K) face markers, unit columns (C-contiguous); plane: oriented least-squares face plane
    (4-list); centre: ``A_c`` (unit 4-list); vec: (2, 4) array of plane and centre. Built by
    :func:`face_side`; the target's side is fixed over a run, so a control loop builds it once and
    passes it as ``partition(..., target=...)``.
    """

    __slots__ = ("F", "plane", "centre", "key", "vec")

    def __init__(self, F, plane, centre, key=None):
        self.F, self.plane, self.centre, self.key = np.ascontiguousarray(F), plane, centre, key
        self.vec = np.array((plane, centre), dtype=float)


def _face_index(face) -> np.ndarray:
    """face as a C-contiguous int64 index array (a boolean mask becomes its indices)."""
    if type(face) is np.ndarray and face.dtype == np.int64 and face.flags.c_contiguous:
        return face
    f = np.asarray(face)
    if f.dtype == bool:
        f = np.flatnonzero(f)
    return np.ascontiguousarray(f, dtype=np.int64)


def _check_face(A, face, centre) -> None:
    """ProjectiveError naming the argument when the face or the centre do not fit A (4, N):
    the kernels refuse them too (bad input), so a call with them ends here on both paths."""
    shape = np.shape(A)
    if len(shape) != 2 or shape[0] != 4:
        raise ProjectiveError(f"A: points must be (4, N), got shape {shape}")
    N = shape[1]
    f = np.asarray(face)
    k = np.flatnonzero(f) if f.dtype == bool else f
    if f.dtype == bool and f.shape != (N,):
        raise ProjectiveError(f"face: a mask of the {N} markers expected, got shape {f.shape}")
    if f.ndim != 1 or k.shape[0] < 3:
        raise ProjectiveError(f"face: at least 3 marker indices expected, got {face!r}")
    if f.dtype != bool and (f.dtype.kind not in "iu" or k.min() < -N or k.max() >= N):
        raise ProjectiveError(f"face: marker indices in [0, {N}) expected, got {face!r}")
    if centre is not None and not (-N <= centre < N):
        raise ProjectiveError(f"centre: a marker index in [0, {N}) or None expected, got {centre}")


def face_side(A: np.ndarray, face, a_inf, centre: int | None = None) -> FaceSide:
    """The face markers of ``A`` (4, N), their oriented plane and centre (see :func:`partition`).

    a_inf: (4,) plane at infinity (for the centroid's chart); centre: marker index or None.
    Not compiled: a control loop builds the target's side once (the current side is computed
    inside the compiled partition, by the same steps).
    """
    return face_side_reference(A, face, a_inf, centre)


def face_side_reference(A: np.ndarray, face, a_inf, centre: int | None = None) -> FaceSide:
    """:func:`face_side` in numpy and Python floats (the reference of the kernel's face_side)."""
    _check_face(A, face, centre)
    F = A[:, face]
    F = F / np.sqrt(np.einsum("ik,ik->k", F, F))
    p = _dsyev(F @ F.T)[1][:, 0].tolist()
    Fl = F.T.tolist()
    if _dot(_gcross_l(Fl[0], Fl[1], Fl[2]), p) < 0.0:
        p = [-x for x in p]
    if centre is None:
        # Centroid in the chart of a_∞, keeping the markers' sign of ρ.
        ai = np.asarray(a_inf, float).tolist()
        c = [0.0, 0.0, 0.0, 0.0]
        for x in Fl:
            iw = 1.0 / _dot(ai, x)
            c = [c[0] + x[0] * iw, c[1] + x[1] * iw, c[2] + x[2] * iw, c[3] + x[3] * iw]
        c = _scaled(c, math.copysign(1.0, _dot(ai, Fl[0])) / math.sqrt(_dot(c, c)))
    else:
        c = _unit_l(A[:, centre].tolist())
    return FaceSide(F, p, c)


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
    target: FaceSide | None = None,
    positive_angles: bool = False,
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
    target: ``face_side(A_target, face, a_inf, centre)`` if already known (A_target is then
        not read); constant over a run.
    positive_angles: report θr, θp >= 0, flipping their mechanisms' signs where needed (a
        mechanism's sign is a convention; ``θ Ĥ`` is what is defined).

    One compiled kernel unless ``PROJSERVO_JIT=0``; :func:`partition_reference` is the same in
    numpy and Python floats (input it cannot take, the kernel leaves to the reference).
    """
    if _jit.ENABLED and (centre is None or centre >= 0):
        args = kernel_args(
            A, A_target, face, ops_q, P1, P2, centre, pixel_tol, rtol, singular_rtol, a_inf, target,
            positive_angles,
        )  # fmt: skip
        try:
            res = _kernels.partition_fused(*args, False, _NO_CENTRES, 0.0, False, 0.0)
        except _kernels.TypingError:  # not float arrays: the reference takes them
            res = None
        if res is not None and res[9] == 0.0:
            return partition_from_kernel(res, args[2].shape[0])
    return partition_reference(
        A,
        A_target,
        face=face,
        ops_q=ops_q,
        P1=P1,
        P2=P2,
        centre=centre,
        pixel_tol=pixel_tol,
        rtol=rtol,
        singular_rtol=singular_rtol,
        a_inf=a_inf,
        target=target,
        positive_angles=positive_angles,
    )


def kernel_args(
    A, A_target, face, ops_q, P1, P2, centre, pixel_tol, rtol, singular_rtol, a_inf, target,
    positive_angles,
) -> tuple:  # fmt: skip
    """The arguments of the compiled partition (projective._kernels.partition) for those of
    :func:`partition` (centre None or >= 0); for control.direct.fused_partition too."""
    # The model's arrays (ops_q, P1, P2, a_inf) go as they are: float64 arrays in C order, or
    # the kernel call raises TypingError and the caller runs the reference; A (a view in
    # Fortran order in the loop) is copied.
    ai = plane_at_infinity(np.asarray(ops_q, float)) if a_inf is None else a_inf
    f = _face_index(face)
    if target is None:
        target = face_side(A_target, f, ai, centre)
    return (
        _c64(A), f, ops_q, P1, P2, -1 if centre is None else int(centre),
        float(pixel_tol), float(rtol), float(singular_rtol), ai, target.F, target.vec,
        bool(positive_angles),
    )  # fmt: skip


_NO_CENTRES = np.zeros((0, 4))
_STATUS_NAMES = (OK, NOT_REACHABLE, SINGULAR, DEGENERATE)  # the kernels' status codes
_PARTITION_SLOTS = tuple(
    getattr(Partition, f).__set__
    for f in (
        "tau", "theta_r", "theta_p", "translation", "hinge", "planar", "status", "degenerate",
        "centre", "centre_target", "face_plane", "target_plane", "translated_plane",
    )
)  # fmt: skip
_LAYOUTS = {}


def _layout(n: int) -> tuple:
    """partition_layout(n)'s offsets after the first (codes at 0), computed once per n."""
    L = _LAYOUTS.get(n)
    if L is None:
        L = _LAYOUTS[n] = _kernels.partition_layout(n)[1:]
    return L


def partition_from_kernel(out, n: int) -> Partition:
    """The Partition of the partition kernel's flat output (the start of
    projective._kernels.partition_fused's), built without the frozen dataclasses' ``__init__``
    (the control loop builds one Partition and three Mechanisms per frame)."""
    _, a_q, a_h, a_s, a_v, a_e, end = _layout(n)
    c = out[:a_q].tolist()
    Q = out[a_q:a_h].reshape(3, n)
    Qb = out[a_q:a_h].reshape(3, n, 1)
    H = out[a_h:a_s].reshape(3, 4, 4)
    S = out[a_s:a_v].reshape(3, n)
    vecs = out[a_e:end].reshape(5, 4)
    m_kind, m_q, m_H, m_status, m_s, m_basis = mech._MECHANISM_SLOTS
    new = object.__new__
    mechs = []
    for i in range(3):
        if i < 2 and c[4 + i]:
            mechs.append(mech.degenerate_mechanism(_KINDS[i], n))
            continue
        m = new(Mechanism)
        m_kind(m, _KINDS[i])
        m_s(m, S[i])
        if c[1 + i] == 0.0:
            m_q(m, Q[i])
            m_H(m, H[i])
            m_status(m, OK)
            m_basis(m, Qb[i])
        else:
            m_q(m, np.zeros(n))
            m_H(m, np.zeros((4, 4)))
            m_status(m, _STATUS_NAMES[int(c[1 + i])])
            m_basis(m, out[a_v:a_e].reshape(3, n, 1)[i])
        mechs.append(m)
    p = new(Partition)
    s_tau, s_tr, s_tp, s_t, s_h, s_p, s_st, s_deg, s_c, s_cs, s_a, s_as, s_at = _PARTITION_SLOTS
    s_tau(p, c[10])
    s_tr(p, c[11])
    s_tp(p, c[12])
    s_t(p, mechs[0])
    s_h(p, mechs[1])
    s_p(p, mechs[2])
    s_st(p, _STATUS_NAMES[int(c[0])])
    s_deg(p, (c[6] == 1.0, c[7] == 1.0, c[8] == 1.0))
    s_c(p, vecs[0])
    s_cs(p, vecs[1])
    s_a(p, vecs[2])
    s_as(p, vecs[3])
    s_at(p, vecs[4])
    return p


def partition_reference(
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
    target: FaceSide | None = None,
    positive_angles: bool = False,
) -> Partition:
    """:func:`partition` in numpy and Python floats (the reference of the compiled kernel)."""
    n = ops_q.shape[0]
    ai_arr = plane_at_infinity(ops_q) if a_inf is None else np.asarray(a_inf, float)
    ai = ai_arr.tolist()
    cur = face_side_reference(A, face, ai_arr, centre)
    if target is None:
        target = face_side_reference(A_target, face, ai_arr, centre)
    F, a, A_c = cur.F, cur.plane, cur.centre
    Fs, a_s, A_cs = target.F, target.plane, target.centre
    K = F.shape[1]

    # a_t = H_t(-τ)^-T a* [18]: the plane of the pencil (a*, a_∞) through A_c, i.e. the target
    # plane translated back onto the centre. Equal to [18] for operators of one frame, and it
    # lets the three kernels be solved together.
    k_t = _dot(a_s, A_c) / _dot(ai, A_c)
    a_t = _unit_l([a_s[0] - k_t * ai[0], a_s[1] - k_t * ai[1], a_s[2] - k_t * ai[2],
                   a_s[3] - k_t * ai[3]])  # fmt: skip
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
        X2 = max(F.T.tolist(), key=lambda x: sum((x[i] - A_c[i]) ** 2 for i in range(4)))
    cc = _dot(A_c, A_cs)
    # The centre already on target (in pixels): decided first, so that no ill-defined axis
    # reaches [18].
    Pl = P1.tolist() + P2.tolist()
    tol2 = pixel_tol * pixel_tol
    trans_zero = _pixel_gap2(Pl, A_c, A_cs) <= tol2
    p1, p2 = (A_c, A_c) if trans_zero else _axis_planes_l(A_c, A_cs)

    # Stacked Jacobians [14]-[16] on the column-equilibrated operators Ĥ_j|Q / ||Ĥ_j|Q||_F: plane
    # rows Ĥ^T z (z = a, p1, p2) and point rows Ĥ z (z = A_c, X2) of all primitives in two
    # products, the Grams of all primitives in two more, then each mechanism's 6 x 6 Gram as
    # the sum of its two primitives' Grams.
    d = 1.0 / np.sqrt(np.einsum("jkl,jkl->j", ops_q, ops_q))
    opsd = ops_q * d[:, None, None]
    Yl = opsd.transpose(0, 2, 1) @ np.array((a, p1, p2)).T  # (n, 4, 3)
    Yp = opsd @ np.array((A_c, X2)).T  # (n, 4, 2)
    Gl = np.einsum(_GRAMS_PER_PRIMITIVE, Yl, Yl)
    Gp = np.einsum(_GRAMS_PER_PRIMITIVE, Yp, Yp)
    eig = (_dsyev(Gl[1] + Gl[2]), _dsyev(Gp[0] + Gp[1]), _dsyev(Gl[0] + Gp[0]))
    V0 = np.array((eig[0][1][:, 0], eig[1][1][:, 0], eig[2][1][:, 0]))  # (3, n): kernels of J D
    Hf = V0 @ opsd.reshape(n, 16)  # Σ_j (D v)_j Ĥ_j|Q per mechanism
    vl = V0 * d
    H3 = Hf.reshape(3, 4, 4)
    # Per mechanism: ||H||_F² (the fixing-motion test) and -tr(H²)/2 (a rotation's scale²).
    fix_s2 = np.concatenate((np.einsum("kij,kij->k", H3, H3), np.einsum("kij,kji->k", H3, H3)))
    fix_s2 = fix_s2.tolist()
    S = np.sqrt(np.maximum(np.array((eig[0][0], eig[1][0], eig[2][0])), 0.0))[:, ::-1]
    Sl = S.tolist()
    vll = vl.tolist()

    # Status and scale of each mechanism (see mechanisms.mechanism_from_gram).
    status, rows = [], []
    for i in range(3):
        st = mech.classify(Sl[i], math.sqrt(fix_s2[i]), rtol, singular_rtol)
        k = 0.0
        if st == OK:
            if i == 0:
                v = vll[0]
                k = 1.0 / math.sqrt(_dot6(v, v))
            else:
                s2 = -0.5 * fix_s2[3 + i]
                if s2 > 0.0:
                    k = 1.0 / math.sqrt(s2)
                else:  # the kernel is no rotation (cannot happen for a consistent model)
                    st = NOT_REACHABLE
            if max(vll[i], key=abs) < 0.0:
                k = -k
        status.append(st)
        rows.append(k)

    hinge_zero = exact_parallel and cos_planes > 0.0
    vecs = np.array((A_c, A_cs, a, a_s, a_t))
    worst = _worst_status(status, trans_zero, hinge_zero)
    if worst != OK:
        mechs = _mechanisms(status, rows, vl, Hf, S, eig, d, n, trans_zero, hinge_zero)
        return Partition(0.0, 0.0, 0.0, *mechs, worst, (False, False, False), *vecs)

    # [17]: τ on the transversal plane A_c - (A_c . A_c*) A_c* through A_c*; orient Ĥ_t to τ >= 0.
    Hl = Hf.tolist()
    tau = 0.0
    if not trans_zero:
        a_cs = [A_c[i] - cc * A_cs[i] for i in range(4)]
        tau = -_dot(a_cs, A_c) / (rows[0] * _dot(a_cs, _mat_vec(Hl[0], A_c)))
        if tau < 0.0:
            rows[0], tau = -rows[0], -tau
    theta_r = 0.0
    if not hinge_zero:
        # [19]-[21]; A_d: the face markers projected (in R^4) onto the least-squares plane a, the
        # one with the widest circle conditions [20] best.
        if exact_parallel:
            theta_r = math.pi
        else:
            Hr = [rows[1] * x for x in Hl[1]]
            tH = _vec_mat(a_t, Hr)
            tH2 = _vec_mat(tH, Hr)
            aH = _vec_mat(a, Hr)
            P = (np.array((tH, tH2, a_t, a)) @ F).tolist()
            # (x - a (a . x)) for x = the face markers: A_d.
            c1, c2, c3 = _dot(tH, a), _dot(tH2, a), cos_planes
            best, kb = -1.0, 0
            for j in range(K):
                psj = P[0][j] - c1 * P[3][j]
                pcj = P[1][j] - c2 * P[3][j]
                r2 = psj * psj + pcj * pcj
                if r2 > best:
                    best, kb, ps, pc = r2, j, psj, pcj
            theta_r = _hinge_root(
                P[2][kb] - c3 * P[3][kb] + pc,
                ps,
                -pc,
                cos_planes,
                _dot(aH, a_t),
                _dot(_vec_mat(aH, Hr), a_t),
            )
    # The scaled operators, their squares, and [I, Ĥ, Ĥ²] as a basis for the exponentials [8].
    Hs = H3 * np.array(rows)[:, None, None]
    Hs2 = Hs @ Hs
    basis = np.concatenate((_I4.reshape(1, 16), Hs.reshape(3, 16), Hs2.reshape(3, 16)))
    # Targets translated and hinged back [18], [22]: H_r(-θr) (I - τ Ĥt) Fs.
    sr, cr1 = math.sin(theta_r), 1.0 - math.cos(theta_r)
    M = (
        np.array(((1.0, -tau, 0.0, 0.0, 0.0, 0.0, 0.0), (1.0, 0.0, -sr, 0.0, 0.0, cr1, 0.0)))
        @ basis
    ).reshape(2, 4, 4)
    Fr = M[1] @ (M[0] @ Fs)
    theta_p = _planar_angle(Hs[2], Hs2[2], F, Fr)

    # Degenerate parts, judged by the pixel motion they cause in either camera.
    sp, cp1 = math.sin(theta_p), 1.0 - math.cos(theta_p)
    Rots = (
        np.array(((1.0, 0.0, sr, 0.0, 0.0, cr1, 0.0), (1.0, 0.0, 0.0, sp, 0.0, 0.0, cp1))) @ basis
    ).reshape(2, 4, 4)
    XY = np.concatenate((F[None], Rots @ F))  # (3, 4, K): markers, hinged, planar-revolved
    x = (np.concatenate((P1, P2)) @ XY).reshape(3, 2, 3, K)
    uv = x[:, :, :2] / x[:, :, 2:]
    e = uv[1:] - uv[0]
    px = (e * e).sum(axis=2).max(axis=(1, 2)).tolist()
    hinge_deg = hinge_zero or px[0] <= tol2
    planar_deg = px[1] <= tol2
    if hinge_deg:
        theta_r = 0.0
    if planar_deg:
        theta_p = 0.0
    if positive_angles:
        if theta_r < 0.0:
            theta_r, rows[1] = -theta_r, -rows[1]
        if theta_p < 0.0:
            theta_p, rows[2] = -theta_p, -rows[2]
    mechs = _mechanisms(status, rows, vl, Hf, S, eig, d, n, trans_zero, hinge_deg)
    return Partition(tau, theta_r, theta_p, *mechs, OK, (trans_zero, hinge_deg, planar_deg), *vecs)


def _dot6(x, y) -> float:
    return sum(x[i] * y[i] for i in range(len(x)))


def _mechanisms(status, rows, vl, Hf, S, eig, d, n, trans_zero, hinge_zero):
    """The three Mechanism objects from the kernel vectors and their scales ``rows``."""
    k = np.array(rows)[:, None]
    Q = vl * k
    H = (Hf * k).reshape(3, 4, 4)
    out = []
    for i in range(3):
        if (i == 0 and trans_zero) or (i == 1 and hinge_zero):
            out.append(mech.degenerate_mechanism(_KINDS[i], n))
        elif status[i] == OK:
            out.append(Mechanism(_KINDS[i], Q[i], H[i], OK, S[i], Q[i][:, None]))
        else:
            z = np.zeros(n)
            out.append(
                Mechanism(
                    _KINDS[i], z, np.zeros((4, 4)), status[i], S[i], eig[i][1][:, :1] * d[:, None]
                )
            )
    return out


def _worst_status(status, trans_zero: bool, hinge_zero: bool) -> str:
    """_worst of the three statuses with zero components counted as ok."""
    st = set(status[i] for i, zero in enumerate((trans_zero, hinge_zero, False)) if not zero)
    if NOT_REACHABLE in st:
        return NOT_REACHABLE
    if SINGULAR in st:
        return SINGULAR
    return OK
