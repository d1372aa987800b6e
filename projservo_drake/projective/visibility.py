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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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


def _dot(x, y) -> float:
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2] + x[3] * y[3]


def _mat_vec(H, x) -> list:
    x0, x1, x2, x3 = x
    return [H[i] * x0 + H[i + 1] * x1 + H[i + 2] * x2 + H[i + 3] * x3 for i in (0, 4, 8, 12)]


def _vec_mat(x, H) -> list:
    x0, x1, x2, x3 = x
    return [x0 * H[j] + x1 * H[4 + j] + x2 * H[8 + j] + x3 * H[12 + j] for j in range(4)]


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


def _first_positive(values) -> float:
    pos = [v for v in values if v > 0.0]
    return min(pos) if pos else math.inf


def visibility_thresholds(partition, optical_centres) -> VisibilityThresholds:
    """Thresholds τ0, θ0^± of a Partition for the optical centres ``[(4,), ...]`` (section 4.2).

    partition: projservo_drake.projective.partition.Partition (status ok).
    optical_centres: sequence of (4,) optical centres (stereo.optical_centre of each camera).
    """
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
