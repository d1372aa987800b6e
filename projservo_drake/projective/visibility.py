"""Visibility of the face along the partition's motions (paper section 4.2).

Projective displacements keep the sign of oriented coordinates, so whether an optical centre
``O`` (4,) is in front of the face plane ``a`` (4,) is decided by ``sign(a @ O)``: the face is
visible from a camera where that sign equals its sign in a configuration known to be visible
(the start). Along the translation ``H_t(τ)`` and the hinge ``H_r(θ)`` of a partition the sign
flips at a threshold ``τ0``, resp. a pair ``θ0^-, θ0^+``, obtained as [17] and [19] with the optical
centre in place of the target; the planar revolution ``H_p`` keeps the face plane and never
changes visibility. With two cameras the most conservative thresholds count.

The plane after a motion ``H`` is ``H^-T a``, and ``(H^-T a) @ O = a @ (H^-1 O)``: moving the face
by ``H`` is moving the camera by ``H^-1``.

The fused rotation of directTWO [30]-[32], ``exp(θ Ĥs)`` about the centre ``A_c``, is not one of
the partition's motions: its axis is in general neither in the face plane (hinge) nor normal to it
(planar), so the face plane does not sweep the pencil of the hinge and can turn its back to a
camera although the start and the goal are both visible. Its side is the same closed form as the
hinge's, ``a @ exp(-θ Ĥs) O = p0 + ps sin θ + pc cos θ`` (with Ĥs for Ĥr), but ``p0`` is not 0
(for the hinge, whose axis lies in the face plane, it is, and a sinusoid positive at both ends of
an arc shorter than π is positive all along: the hinge between two visible planes keeps the face
visible; the fused rotation's side can dip below 0 between two positive ends).
:func:`fused_rotation_threshold` gives the first angle where it comes down to a margin, and
:func:`fused_rotation_thresholds` takes it from the camera's present position and from its position
relative to the face after the full translation, ``H_t(-τ) O``. Along any simultaneous progress
``(μt, θ)`` of the translation and the fused rotation, ``H_t(-μt τ) O = (1 - μt) O + μt H_t(-τ) O``
(Ĥt nilpotent), so the side is the convex combination ``(1 - μt) side(θ, O) + μt side(θ, H_t(-τ)
O)``: when both stay above the margin for θ in [0, θs], every such path keeps the face visible,
whatever the profiles or gains.

:func:`visibility_thresholds` and :func:`fused_rotation_thresholds` run in the control loop: one
compiled kernel each (projective/_kernels.py) unless ``PROJSERVO_JIT=0``; their ``*_reference``
twins are the Python-float versions they are tested against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._floats import dot as _dot
from projservo_drake.projective._floats import mat_vec as _mat_vec
from projservo_drake.projective._floats import vec_mat as _vec_mat
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.stereo import ProjectiveError

if _jit.ENABLED:
    from projservo_drake.projective import _kernels


def centres_array(optical_centres) -> np.ndarray:
    """The optical centres (a sequence of (4,)) as a (k, 4) C-contiguous float array."""
    if type(optical_centres) is np.ndarray:
        return _c64(optical_centres)
    return np.array(optical_centres, dtype=float)


def _slot_setters(cls, names) -> tuple:
    return tuple(getattr(cls, f).__set__ for f in names)


def _make(cls, setters, values):
    """``cls(*values)`` for a frozen slots dataclass without ``__init__`` checks to run, built
    without its ``__init__`` (whose ``object.__setattr__`` calls are half the cost)."""
    obj = object.__new__(cls)
    for setter, v in zip(setters, values):
        setter(obj, v)
    return obj


def visibility_sign(a: np.ndarray, O: np.ndarray) -> float:
    """sign(a @ O) in {-1, 0, 1}: the side of plane ``a`` (4,) that ``O`` (4,) is on."""
    return float(np.sign(a @ O))


def face_visible(a: np.ndarray, O: np.ndarray, reference_sign: float) -> bool:
    """True if ``O`` is on the same side of ``a`` as in the reference (visible) configuration."""
    return bool(float(a @ O) * reference_sign > 0.0)


def translation_threshold(a: np.ndarray, Ht: np.ndarray, O: np.ndarray) -> float:
    """τ0 where the face ``H_t(τ)^-T a`` passes through ``O`` ([17] with O; signed, may be inf).

    ``(H_t(τ)^-T a) @ O = a @ O - τ a @ Ĥt O`` for a nilpotent Ĥt (4, 4).
    """
    O = np.asarray(O, float).tolist()
    return _translation_threshold(
        np.asarray(a, float).tolist(), _mat_vec(np.asarray(Ht, float).ravel().tolist(), O), O
    )


def hinge_thresholds(a: np.ndarray, Hr: np.ndarray, O: np.ndarray) -> tuple[float, float]:
    """(θ0^-, θ0^+): the nearest angles below and above 0 where ``H_r(θ)^-T a`` passes through O.

    [19] with O: ``a @ H_r(-θ) O = p0 + ps sin θ + pc cos θ`` with ``p0 = a @ (O + Ĥ² O)``,
    ``ps = -a @ Ĥ O``, ``pc = -a @ Ĥ² O`` (Hr (4, 4) unit). θ0^- in (-2π, 0], θ0^+ in [0, 2π);
    (-inf, inf) when the sign never flips (O farther from the axis' circle than reachable).
    """
    return _hinge_thresholds(
        np.asarray(a, float).tolist(),
        np.asarray(Hr, float).ravel().tolist(),
        np.asarray(O, float).tolist(),
    )


# The same on lists of Python floats: 4-vectors and row-major flattened 4 x 4 operators (numpy's
# per-call overhead would dominate on these sizes).


def _sign(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else x)  # np.sign: 0 and nan kept


def _translation_threshold(a, HtO, O) -> float:
    den = _dot(a, HtO)
    num = _dot(a, O)
    if den == 0.0:
        return math.inf
    t = num / den
    return t if math.isfinite(t) else math.inf


def _hinge_thresholds(a, Hr, O) -> tuple[float, float]:
    HO = _mat_vec(Hr, O)
    H2O = _mat_vec(Hr, HO)
    aH2O = _dot(a, H2O)
    p0 = _dot(a, O) + aH2O
    ps = -_dot(a, HO)
    pc = -aH2O
    R = math.hypot(ps, pc)
    if R == 0.0 or abs(p0) >= R:
        return -math.inf, math.inf
    phi = math.atan2(ps, pc)
    dd = math.acos(-p0 / R)
    two_pi = 2.0 * math.pi
    r1, r2 = (phi + dd) % two_pi, (phi - dd) % two_pi
    return max(r1, r2) - two_pi, min(r1, r2)


def _rotation_threshold(aO, aHO, aH2O, sign: float, level: float) -> float:
    # side(θ) - level = q0 + qs sin θ + qc cos θ = q0 + R cos(θ - φ), from a @ O, a @ Ĥ O,
    # a @ Ĥ² O; side(0) = sign * a @ O.
    q0 = sign * (aO + aH2O) - level
    qs = -sign * aHO
    qc = -sign * aH2O
    if not q0 + qc > 0.0:  # at or below the level already (or not finite)
        return 0.0
    R = math.hypot(qs, qc)
    if R == 0.0 or q0 > R:
        return math.inf
    phi = math.atan2(qs, qc)
    dd = math.acos(max(-1.0, min(1.0, -q0 / R)))
    two_pi = 2.0 * math.pi
    # side(0) > level, so the first root after 0 is where the side comes down to the level.
    return min((phi + dd) % two_pi, (phi - dd) % two_pi)


def fused_rotation_threshold(
    a: np.ndarray, Hs: np.ndarray, O: np.ndarray, reference_sign: float, level: float = 0.0
) -> float:
    """θs0: the first angle θ >= 0 where the face rotated by ``exp(θ Ĥs)`` comes down to ``level``.

    The side of O (4,) from the rotated face ``exp(θ Ĥs)^-T a`` is
    ``side(θ) = reference_sign * a @ exp(-θ Ĥs) O = reference_sign (p0 + ps sin θ + pc cos θ)``,
    ``p0 = a @ (O + Ĥs² O)``, ``ps = -a @ Ĥs O``, ``pc = -a @ Ĥs² O`` (Ĥs (4, 4) a unit revolute
    operator, [8]): the closed form of [19] with O (section 4.2, as :func:`hinge_thresholds`), for
    the fused rotation [30]-[32]. reference_sign: the sign of ``a @ O_k`` where the face is seen
    (the present frame), so that ``side > 0`` is visible; level: the margin, in the units of
    ``a @ O``. Returns θs0 in [0, 2π), 0 if ``side(0) <= level``, inf if the side never comes down
    to the level.
    """
    a = np.asarray(a, float).tolist()
    H = np.asarray(Hs, float).ravel().tolist()
    O = np.asarray(O, float).tolist()
    aH = _vec_mat(a, H)
    aH2 = _vec_mat(aH, H)
    return _rotation_threshold(
        _dot(a, O), _dot(aH, O), _dot(aH2, O), float(reference_sign), float(level)
    )


@dataclass(frozen=True, slots=True)
class FusedRotationThresholds:
    """Visibility of the fused rotation ``exp(θ Ĥs)`` [30]-[32] (most conservative over cameras).

    theta_s0: first θ >= 0 where the face, rotated about A_c at its present position, comes down to
        the margin for some camera (inf if never, 0 if already below it).
    theta_s0_translated: the same with the face at the end of the translation, ``H_t(-τ) O_k``.
    levels: (k,) the margin per camera, ``margin * |a @ O_k|``.
    """

    theta_s0: float
    theta_s0_translated: float
    levels: tuple

    def clears(self, theta_s: float) -> bool:
        """True if the rotation by θs stays above the margin from both positions."""
        return bool(theta_s < self.theta_s0 and theta_s < self.theta_s0_translated)


def _checked_margin(margin) -> float:
    """margin as a finite float >= 0, else ProjectiveError (a negative level would let the face
    pass through a camera; 1 or more keeps no rotation: the level is the present side)."""
    try:
        m = float(margin)
    except (TypeError, ValueError):
        raise ProjectiveError(f"margin: expected a finite number >= 0, got {margin!r}") from None
    if not (0.0 <= m < math.inf):
        raise ProjectiveError(f"margin: must be a finite number >= 0 (in [0, 1)), got {margin!r}")
    return m


def fused_rotation_thresholds(
    partition, Hs: np.ndarray, optical_centres, *, margin: float = 0.0
) -> FusedRotationThresholds:
    """θs0 of the fused rotation Ĥs (4, 4) of a Partition, from ``O_k`` and ``H_t(-τ) O_k``.

    margin: in [0, 1), the fraction of the present side ``|a @ O_k|`` that the side must keep
    along the rotation (0: only the sign counts). Both thresholds clear θs: every simultaneous
    progress of the translation and the fused rotation keeps the side above the margin (module
    docstring). optical_centres: sequence of (4,). Raises ProjectiveError for a negative or
    non-finite margin.
    """
    margin = _checked_margin(margin)
    if _jit.ENABLED:
        O = centres_array(optical_centres)
        if O.ndim == 2 and O.shape[0] > 0 and O.shape[1] == 4:
            try:  # the Partition's own arrays: float64, C order
                here, there, levels = _kernels.fused_rotation_thresholds(
                    partition.face_plane,
                    _c64(Hs),
                    partition.translation.H_hat,
                    float(partition.tau),
                    O,
                    float(margin),
                )
            except _kernels.TypingError:  # not arrays: the reference takes them
                pass
            else:
                values = (here, there, tuple(levels.tolist()))
                return _make(FusedRotationThresholds, _FUSED_SLOTS, values)
    return fused_rotation_thresholds_reference(partition, Hs, optical_centres, margin=margin)


def fused_rotation_thresholds_reference(
    partition, Hs: np.ndarray, optical_centres, *, margin: float = 0.0
) -> FusedRotationThresholds:
    """:func:`fused_rotation_thresholds` on Python floats (the reference of the kernel)."""
    margin = _checked_margin(margin)
    a = partition.face_plane.tolist()
    H = np.asarray(Hs, float).ravel().tolist()
    Ht = partition.translation.H_hat.ravel().tolist()
    tau = partition.tau
    # The rows a, a Ĥs, a Ĥs², and the same times H_t(-τ) = I - τ Ĥt (the camera moved back by
    # the translation): then every a @ Ĥs^k X is one dot product.
    aH = _vec_mat(a, H)
    rows = [a, aH, _vec_mat(aH, H)]
    for r in rows[:3]:
        y = _vec_mat(r, Ht)
        rows.append([r[0] - tau * y[0], r[1] - tau * y[1], r[2] - tau * y[2], r[3] - tau * y[3]])
    here, there, levels = [], [], []
    for O in optical_centres:
        O = np.asarray(O, float).tolist()
        aO, aHO, aH2O, tO, tHO, tH2O = (_dot(r, O) for r in rows)
        s = _sign(aO)
        level = margin * abs(aO)
        here.append(_rotation_threshold(aO, aHO, aH2O, s, level))
        there.append(_rotation_threshold(tO, tHO, tH2O, s, level))
        levels.append(level)
    return FusedRotationThresholds(min(here), min(there), tuple(levels))


@dataclass(frozen=True, slots=True)
class VisibilityThresholds:
    """Thresholds of a partition for cameras at ``O_k`` (most conservative over the cameras).

    tau0: smallest τ in (0, ∞) where the face, with its current orientation, turns its back to a
        camera (inf if none): the translation must not pass it before the hinge re-orients.
    tau0_hinged: the same with the face already hinged by θr (the other end of the coupling).
    theta0_minus, theta0_plus: nearest hinge angles below / above 0 where the sign flips at the
        current position (-inf / inf if none).
    theta0_minus_translated, theta0_plus_translated: the same after the full translation τ.
    reference_signs: (k,) sign(a @ O_k) at the start.
    """

    tau0: float
    tau0_hinged: float
    theta0_minus: float
    theta0_plus: float
    theta0_minus_translated: float
    theta0_plus_translated: float
    reference_signs: tuple


_VISIBILITY_SLOTS = _slot_setters(
    VisibilityThresholds,
    (
        "tau0", "tau0_hinged", "theta0_minus", "theta0_plus", "theta0_minus_translated",
        "theta0_plus_translated", "reference_signs",
    ),
)  # fmt: skip
_FUSED_SLOTS = _slot_setters(FusedRotationThresholds, ("theta_s0", "theta_s0_translated", "levels"))


def make_visibility_thresholds(*values) -> VisibilityThresholds:
    """``VisibilityThresholds(*values)``, built without the frozen dataclass's ``__init__``."""
    return _make(VisibilityThresholds, _VISIBILITY_SLOTS, values)


def make_fused_thresholds(*values) -> FusedRotationThresholds:
    """``FusedRotationThresholds(*values)``, built without the frozen dataclass's ``__init__``."""
    return _make(FusedRotationThresholds, _FUSED_SLOTS, values)


def _first_positive(values) -> float:
    pos = [v for v in values if v > 0.0]
    return min(pos) if pos else math.inf


def visibility_thresholds(partition, optical_centres) -> VisibilityThresholds:
    """Thresholds τ0, θ0^± of a Partition for the optical centres ``[(4,), ...]`` (section 4.2).

    partition: projservo_drake.projective.partition.Partition (status ok).
    optical_centres: sequence of (4,) optical centres (stereo.optical_centre of each camera).
    """
    if _jit.ENABLED:
        O = centres_array(optical_centres)
        if O.ndim == 2 and O.shape[0] > 0 and O.shape[1] == 4:
            try:  # the Partition's own arrays: float64, C order
                v, signs = _kernels.visibility_thresholds(
                    partition.face_plane,
                    partition.translation.H_hat,
                    partition.hinge.H_hat,
                    float(partition.theta_r),
                    float(partition.tau),
                    bool(partition.degenerate[1]),
                    O,
                )
            except _kernels.TypingError:  # not arrays: the reference takes them
                pass
            else:
                values = (*v.tolist(), tuple(signs.tolist()))
                return _make(VisibilityThresholds, _VISIBILITY_SLOTS, values)
    return visibility_thresholds_reference(partition, optical_centres)


def visibility_thresholds_reference(partition, optical_centres) -> VisibilityThresholds:
    """:func:`visibility_thresholds` on Python floats (the reference of the kernel)."""
    a = partition.face_plane.tolist()
    Ht = partition.translation.H_hat.ravel().tolist()
    Hr = partition.hinge.H_hat.ravel().tolist()
    theta_r, tau = partition.theta_r, partition.tau
    hinge_deg = partition.degenerate[1]
    # Face after the full hinge: H_r(θr)^-T a = H_r(-θr)^T a.
    aH = _vec_mat(a, Hr)
    aH2 = _vec_mat(aH, Hr)
    s, c1 = math.sin(theta_r), 1.0 - math.cos(theta_r)
    a_h = [a[i] - s * aH[i] + c1 * aH2[i] for i in range(4)]
    signs, t0, t0h, th, tht = [], [], [], [], []
    for O in optical_centres:
        O = np.asarray(O, float).tolist()
        HtO = _mat_vec(Ht, O)
        signs.append(_sign(_dot(a, O)))
        t0.append(_translation_threshold(a, HtO, O))
        t0h.append(_translation_threshold(a_h, HtO, O))
        if hinge_deg:
            th.append((-math.inf, math.inf))
            tht.append((-math.inf, math.inf))
        else:
            th.append(_hinge_thresholds(a, Hr, O))
            # After the translation: move the camera back by H_t(-τ) instead.
            tht.append(_hinge_thresholds(a, Hr, [O[i] - tau * HtO[i] for i in range(4)]))
    return VisibilityThresholds(
        tau0=_first_positive(t0),
        tau0_hinged=_first_positive(t0h),
        theta0_minus=max(m for m, _ in th),
        theta0_plus=min(p for _, p in th),
        theta0_minus_translated=max(m for m, _ in tht),
        theta0_plus_translated=min(p for _, p in tht),
        reference_signs=tuple(signs),
    )
