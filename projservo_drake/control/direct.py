"""Direct control from a partition: directTHREE [26]-[27] and directTWO [30]-[32].

Sign convention. The errors ``e`` are the motion still to do: the task is finished by
``exp(τ Ĥt) exp(θr Ĥr) exp(θp Ĥp)`` from the current configuration. A joint velocity
``q_hat_k * r`` advances component k at rate ``r``, so the error falls as ``ė_k = -r_k``.
The paper's ``-ė = Λ e`` [26] therefore gives ``q̇ = Σ_k q_hat_k λ_k e_k``: each error decays
as ``exp(-λ_k t)`` to first order (checked numerically in tests/control/test_direct.py).

Feed-forward + feed-back. With a reference ``e_ref(t) = (1 - μ(t)) e0`` along profiles μ of the
trajectory module, the rate is ``r = μ'(t) e0 + Λ (e - e_ref)``: the feed-forward steers along
the trajectory, the feed-back drives the residual to zero. For the plain exponential profile
``μ = 1 - exp(-t / t*)`` and a tracked reference (``e = e_ref``) it is ``r = e / t*``: the
gain-weighted law with ``λ = 1 / t*``.

directTHREE sums the three mechanisms, which is right to first order only [29];
directTWO fuses the two rotations (both about the centre) in closed form [31]-[32] with
lie.fuse_rotations, ``θs`` in [0, 2π) (the branch above π when the product needs it), and
represents ``Ĥs`` in the joint operators by least squares, ``Ĥs ≈ Σ_j q_hat_sj Ĥ_j|Q``.

Joint-speed limit: the whole ``q̇`` is scaled by one factor (its direction in joint space is
kept), so that ``max_j |q̇_j| <= max_joint_speed``. No NaN ever leaves: a partition that is not ok
or a non-finite result raises ControlError.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgels as _dgels

from projservo_drake.projective import lie

# |R_jj| / max |R_jj| of the operators' QR below which they are treated as rank deficient.
_QR_RANK_RTOL = 1e-8


class ControlError(ValueError):
    """The direct control cannot be computed; the message names the cause."""


@dataclass(frozen=True)
class Reference:
    """Reference errors for feed-forward + feed-back: e_ref (k,), its rate de_ref = d e_ref / dt."""

    e_ref: np.ndarray
    de_ref: np.ndarray


def reference_along(e0, mu, dmu) -> Reference:
    """Reference of initial error ``e0`` (k,) at progress ``mu`` (k,) with rate ``dmu`` (k,).

    ``e_ref = (1 - μ) e0``, ``de_ref = -μ' e0`` (profiles: projservo_drake.projective.trajectory).
    """
    e0 = np.asarray(e0, float)
    return Reference((1.0 - np.asarray(mu, float)) * e0, -np.asarray(dmu, float) * e0)


def limit_joint_speed(qdot: np.ndarray, max_joint_speed: float | None) -> np.ndarray:
    """Scale ``qdot`` (n,) uniformly so that ``max |qdot_j| <= max_joint_speed`` (rad/s)."""
    if max_joint_speed is None:
        return qdot
    peak = float(np.max(np.abs(qdot))) if qdot.size else 0.0
    if peak > max_joint_speed:
        return qdot * (max_joint_speed / peak)
    return qdot


def _rates(e: np.ndarray, gains, reference: Reference | None) -> np.ndarray:
    lam = np.asarray(gains, float)
    if lam.shape != e.shape:
        raise ControlError(f"{e.shape[0]} gains expected, got shape {lam.shape}")
    if reference is None:
        return lam * e
    return -np.asarray(reference.de_ref, float) + lam * (e - np.asarray(reference.e_ref, float))


def _finish(qdot: np.ndarray, max_joint_speed) -> np.ndarray:
    if not np.all(np.isfinite(qdot)):
        raise ControlError("non-finite joint velocity")
    return limit_joint_speed(qdot, max_joint_speed)


def _check(partition) -> None:
    if partition.status != "ok":
        raise ControlError(f"partition status {partition.status!r}: no valid mechanisms")
    e = partition.errors
    if not np.all(np.isfinite(e)):
        raise ControlError("non-finite partition errors")


def direct_three(
    partition,
    gains,
    *,
    max_joint_speed: float | None = None,
    reference: Reference | None = None,
) -> np.ndarray:
    """directTHREE [26]: ``q̇ = [q_hat_t q_hat_r q_hat_p] r`` with ``r = Λ e``, e = (τ, θr, θp).

    partition: a Partition (status ok). gains: (3,) (λt, λr, λp), 1/s.
    reference: optional feed-forward + feed-back (module doc). Returns q̇ (n,), rad/s.
    """
    _check(partition)
    r = _rates(partition.errors, gains, reference)
    Q = np.array([partition.translation.q_hat, partition.hinge.q_hat, partition.planar.q_hat])
    return _finish(r @ Q, max_joint_speed)


def fused_rotation(partition, ops_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The hinge and planar rotations fused [30]-[32]: (q_hat_s (n,), Ĥs (4, 4), θs in [0, 2π)).

    ``exp(θr Ĥr) exp(θp Ĥp) = exp(θs Ĥs)``; q_hat_s solves ``Ĥs = Σ_j q_hat_sj Ĥ_j|Q`` in least
    squares (ops_q: (n, 4, 4)). A zero rotation gives q_hat_s = 0, θs = 0.
    """
    n = ops_q.shape[0]
    tr, tp = partition.theta_r, partition.theta_p
    if tr == 0.0 and tp == 0.0:
        return np.zeros(n), np.zeros((4, 4)), 0.0
    if tr == 0.0:
        s, th = _positive(tp)
        return s * partition.planar.q_hat, s * partition.planar.H_hat, th
    if tp == 0.0:
        q, H = partition.hinge.q_hat, partition.hinge.H_hat
        s, th = _positive(tr)
        return s * q, s * H, th
    Hs, ts = lie.fuse_rotations(partition.hinge.H_hat, tr, partition.planar.H_hat, tp)
    if ts == 0.0:
        return np.zeros(n), np.zeros((4, 4)), 0.0
    return _operator_coordinates(ops_q, Hs), Hs, float(ts)


def _operator_coordinates(ops_q: np.ndarray, H: np.ndarray) -> np.ndarray:
    """q (n,) minimizing ``||Σ_j q_j Ĥ_j|Q - H||_F``: least squares on the (16, n) operators.

    LAPACK's QR solver (dgels) called directly: numpy's lstsq costs ~8x more on these sizes.
    The operators at a regular configuration have full column rank (``|R_jj|`` of the QR far
    from 0); near a rank deficiency, or if the solve fails, numpy's minimum-norm lstsq
    solution is used instead.
    """
    n = ops_q.shape[0]
    W = ops_q.reshape(n, 16).T
    qr, x, info = _dgels(W, H.reshape(16))
    r = np.abs(qr.diagonal()).tolist()
    if info != 0 or min(r) <= _QR_RANK_RTOL * max(r) or not np.isfinite(x).all():
        return np.linalg.lstsq(W, H.ravel(), rcond=None)[0]
    return x[:n]


def _positive(theta: float):
    # θ Ĥ = (-θ)(-Ĥ): report angles in [0, 2π) like fuse_rotations.
    return (1.0, theta) if theta >= 0.0 else (-1.0, -theta)


def direct_two(
    partition,
    gains,
    ops_q: np.ndarray,
    *,
    max_joint_speed: float | None = None,
    reference: Reference | None = None,
    fused: tuple | None = None,
) -> np.ndarray:
    """directTWO [30]: ``q̇ = [q_hat_t q_hat_s] r`` with ``r = Λ e``, e = (τ, θs).

    partition: a Partition (status ok); gains: (2,) (λt, λs), 1/s; ops_q: (n, 4, 4) joint
    operators at Q (for q_hat_s). reference: optional, on e = (τ, θs). fused: optional
    ``(q_hat_s, θs)`` already computed by :func:`fused_rotation` for this partition.
    Returns q̇ (n,), rad/s.
    """
    _check(partition)
    if fused is None:
        qs, _, ts = fused_rotation(partition, ops_q)
    else:
        qs, ts = np.asarray(fused[0], float), float(fused[1])
    e = np.array([partition.tau, ts])
    r = _rates(e, gains, reference)
    qdot = r[0] * partition.translation.q_hat + r[1] * qs
    return _finish(qdot, max_joint_speed)


__all__ = [
    "ControlError",
    "Reference",
    "direct_three",
    "direct_two",
    "fused_rotation",
    "limit_joint_speed",
    "reference_along",
]
