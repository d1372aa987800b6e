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

Visibility guard of directTWO (paper section 4.2 applied to the fused rotation): the fused
rotation's axis is neither the hinge's nor the planar revolution's, so it can turn the face's back
to a camera although start and goal are visible, which the partition's motions never do.
:func:`guard_fused_rotation` decides, at each frame, from the thresholds of the fused rotation
(visibility.fused_rotation_thresholds, with a margin) and of the partition (visibility_thresholds):

- ``FUSED``: the fused rotation by θs clears the margin from the camera's present position and from
  its position after the full translation: directTWO as in the paper.
- otherwise the partition's motions, directTHREE on (τ, θr, θp) with the rotation gain for both
  angles; the face plane then only translates and hinges (the planar revolution keeps it):
  ``SPLIT`` when the hinge is visible from both positions and the translation with the present
  orientation passes no τ0 (every simultaneous progress is then visible); else ``ROTATION_FIRST``
  (translation held) when the hinge is visible here; else ``TRANSLATION_FIRST`` (hinge held) when
  the translation is; else ``UNCERTIFIED`` (the split, no path certified).
The decision has no memory: the law returns to ``FUSED`` as soon as the remaining fused rotation
clears the margin again.

Joint-speed limit: the whole ``q̇`` is scaled by one factor (its direction in joint space is
kept), so that ``max_j |q̇_j| <= max_joint_speed``. No NaN ever leaves: a partition that is not ok
or a non-finite result raises ControlError.

:func:`fused_rotation`, :func:`direct_two` and :func:`direct_three` run compiled kernels
(projective/_kernels.py, control/_kernels.py) unless ``PROJSERVO_JIT=0``; their ``*_reference``
twins are the numpy versions they are tested against. The guard's thresholds are those of
projective.visibility (compiled likewise).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgels as _dgels

from projservo_drake.projective import _jit, lie
from projservo_drake.projective import mechanisms as mech
from projservo_drake.projective import partition as _partition
from projservo_drake.projective import visibility as _visibility
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.partition import DEFAULT_PIXEL_TOL
from projservo_drake.projective.visibility import (
    FusedRotationThresholds,
    fused_rotation_thresholds,
    fused_rotation_thresholds_reference,
    visibility_thresholds,
    visibility_thresholds_reference,
)

if _jit.ENABLED:
    from projservo_drake.control import _kernels
    from projservo_drake.projective import _kernels as _pkernels

# |R_jj| / max |R_jj| of the operators' QR below which they are treated as rank deficient.
_QR_RANK_RTOL = 1e-8
# Fraction of the present side |a @ O_k| that the fused rotation must keep (guard_fused_rotation).
# The side is the visibility cosine times the camera's distance, so this is about a fraction of
# the present cosine: a face seen at the sweeps' smallest start cosine, 0.2, must stay above ~0.04.
FUSED_VISIBILITY_MARGIN = 0.2


class FusedBranch(enum.IntEnum):
    """Which motion directTWO's visibility guard chose (module docstring); logged as its value."""

    FUSED = 0
    SPLIT = 1
    ROTATION_FIRST = 2
    TRANSLATION_FIRST = 3
    UNCERTIFIED = 4


@dataclass(frozen=True)
class FusedGuard:
    """The guard's decision for one frame: the branch and the fused rotation's thresholds."""

    branch: FusedBranch
    fused: FusedRotationThresholds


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


def _check_speed(max_joint_speed) -> None:
    """None (no limit) or a number >= 0: a negative limit would reverse the command, NaN would
    silently mean no limit."""
    if max_joint_speed is not None and not (
        isinstance(max_joint_speed, (int, float, np.floating, np.integer))
        and max_joint_speed >= 0.0
    ):
        raise ControlError(
            f"max_joint_speed must be a number >= 0 (rad/s) or None, got {max_joint_speed!r}"
        )


def limit_joint_speed(qdot: np.ndarray, max_joint_speed: float | None) -> np.ndarray:
    """Scale ``qdot`` (n,) uniformly so that ``max |qdot_j| <= max_joint_speed`` (rad/s)."""
    _check_speed(max_joint_speed)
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
    if not (
        math.isfinite(partition.tau)
        and math.isfinite(partition.theta_r)
        and math.isfinite(partition.theta_p)
    ):
        raise ControlError("non-finite partition errors")


_NO_REFERENCE = np.zeros(0)


def _velocity(k, e, lam, reference, q0, q1, q2, branch, max_joint_speed):
    """The compiled q̇ of a direct law (control/_kernels.py), or None when the reference or the
    rows do not fit (the caller then runs the numpy reference, which raises)."""
    if reference is None:
        e_ref = de_ref = _NO_REFERENCE
    else:
        e_ref, de_ref = _c64(reference.e_ref), _c64(reference.de_ref)
        if e_ref.shape != (k,) or de_ref.shape != (k,):
            return None
    limit = max_joint_speed is not None
    try:  # the Partition's own rows: float64 (n,)
        if not q0.shape == q1.shape == q2.shape:
            return None
        qdot, finite = _kernels.direct_velocity(
            k, *e, *lam, e_ref, de_ref, q0, q1, q2, branch, limit,
            float(max_joint_speed) if limit else 0.0,
        )  # fmt: skip
    except (_pkernels.TypingError, AttributeError):  # not arrays: the reference takes them
        return None
    if not finite:
        raise ControlError("non-finite joint velocity")
    return qdot


def _gains(gains, k: int):
    """The k gains as Python floats, or None if they are not k numbers."""
    if type(gains) is tuple and len(gains) == k:
        for x in gains:
            if type(x) is not float:
                break
        else:
            return gains  # the controller blocks' own gains (the usual case, nothing to convert)
    try:
        g = gains.tolist() if isinstance(gains, np.ndarray) else [float(x) for x in gains]
    except (TypeError, ValueError):
        return None
    return g if len(g) == k and all(type(x) is float for x in g) else None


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
    _check_speed(max_joint_speed)
    if _jit.ENABLED:
        _check(partition)
        lam = _gains(gains, 3)
        if lam is not None:
            p = partition
            e = (p.tau, p.theta_r, p.theta_p)
            q = (p.translation.q_hat, p.hinge.q_hat, p.planar.q_hat)
            qdot = _velocity(3, e, lam, reference, *q, -1, max_joint_speed)
            if qdot is not None:
                return qdot
    return direct_three_reference(
        partition, gains, max_joint_speed=max_joint_speed, reference=reference
    )


def direct_three_reference(
    partition,
    gains,
    *,
    max_joint_speed: float | None = None,
    reference: Reference | None = None,
) -> np.ndarray:
    """:func:`direct_three` in numpy (the reference of the compiled kernel)."""
    _check(partition)
    r = _rates(partition.errors, gains, reference)
    Q = np.array([partition.translation.q_hat, partition.hinge.q_hat, partition.planar.q_hat])
    return _finish(r @ Q, max_joint_speed)


def fused_rotation(partition, ops_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The hinge and planar rotations fused [30]-[32]: (q_hat_s (n,), Ĥs (4, 4), θs in [0, 2π)).

    ``exp(θr Ĥr) exp(θp Ĥp) = exp(θs Ĥs)``; q_hat_s solves ``Ĥs = Σ_j q_hat_sj Ĥ_j|Q`` in least
    squares (ops_q: (n, 4, 4)). A zero rotation gives q_hat_s = 0, θs = 0.
    """
    if _jit.ENABLED:
        ops = _c64(ops_q)
        h, p = partition.hinge, partition.planar
        try:  # the Partition's own arrays: float64, C order
            q, Hs, ts, code = _pkernels.fused_rotation(
                float(partition.theta_r),
                float(partition.theta_p),
                h.q_hat,
                h.H_hat,
                p.q_hat,
                p.H_hat,
                ops,
                _QR_RANK_RTOL,
            )
        except _pkernels.TypingError:  # not arrays: the reference takes them
            code = 2
        if code == 1:  # rank deficient: the minimum-norm solution, as the reference
            n = ops.shape[0]
            q = np.linalg.lstsq(ops.reshape(n, 16).T, Hs.ravel(), rcond=None)[0]
        if code != 2:
            return q, Hs, ts
    return fused_rotation_reference(partition, ops_q)


def fused_rotation_reference(partition, ops_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`fused_rotation` in numpy (the reference of the compiled kernel)."""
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


def guard_fused_rotation(
    partition,
    Hs: np.ndarray,
    theta_s: float,
    optical_centres,
    *,
    thresholds=None,
    margin: float = FUSED_VISIBILITY_MARGIN,
) -> FusedGuard:
    """directTWO's visibility guard (module docstring): which motion keeps the face visible.

    partition: a Partition (status ok); Hs (4, 4), theta_s: its fused rotation
    (:func:`fused_rotation`, or the operator ``Σ_j q_hat_sj Ĥ_j|Q`` the joints perform);
    optical_centres: sequence of (4,) camera centres; thresholds: the
    partition's VisibilityThresholds if already computed (visibility_thresholds otherwise);
    margin: fraction of the present side ``|a @ O_k|`` the fused rotation must keep.
    """
    fused = fused_rotation_thresholds(partition, Hs, optical_centres, margin=margin)
    if fused.clears(theta_s):
        return FusedGuard(FusedBranch.FUSED, fused)
    v = visibility_thresholds(partition, optical_centres) if thresholds is None else thresholds
    return _guard_branch(partition, v, fused)


def guard_fused_rotation_reference(
    partition,
    Hs: np.ndarray,
    theta_s: float,
    optical_centres,
    *,
    thresholds=None,
    margin: float = FUSED_VISIBILITY_MARGIN,
) -> FusedGuard:
    """:func:`guard_fused_rotation` on the Python-float thresholds (the kernels' reference)."""
    fused = fused_rotation_thresholds_reference(partition, Hs, optical_centres, margin=margin)
    if fused.clears(theta_s):
        return FusedGuard(FusedBranch.FUSED, fused)
    if thresholds is None:
        thresholds = visibility_thresholds_reference(partition, optical_centres)
    return _guard_branch(partition, thresholds, fused)


def _guard_branch(partition, v, fused) -> FusedGuard:
    """The partitioned motion that keeps the face visible (module docstring), fused not clear."""
    tr, tau = partition.theta_r, partition.tau
    hinge_here = v.theta0_minus < tr < v.theta0_plus
    # tau0 is the first flip for any camera: below it, H_t(-τ) O_k is on the visible side.
    translation = tau < v.tau0 or tau == 0.0
    hinge_there = translation and v.theta0_minus_translated < tr < v.theta0_plus_translated
    if hinge_here and hinge_there:
        branch = FusedBranch.SPLIT
    elif hinge_here:
        branch = FusedBranch.ROTATION_FIRST
    elif translation:
        branch = FusedBranch.TRANSLATION_FIRST
    else:
        branch = FusedBranch.UNCERTIFIED
    return FusedGuard(branch, fused)


#: generator_inputs' codes: the inputs are fine, a used marker or a joint is not finite, fewer
#: than 3 face markers (or the centre marker) remain.
INPUTS_OK, INPUTS_NAN, INPUTS_MISSING = 0, 1, 2


def generator_inputs(
    kinematics, A, valid, valid_target, q, *, P1, P2, M_home, on_face, gate2, centre=-1
) -> tuple:
    """What the TrajectoryGenerator checks and computes before the partition, in one call.

    A: (4, N) current markers; valid, valid_target: (N,) bool, the markers of the current and
    the target images (the markers used are valid in both); q: (n,) measured joints;
    kinematics: the ProjectiveKinematics. Code INPUTS_NAN when a used marker or a joint is not
    finite; else ``(H̄(q), Ĥ_j|Q) = kinematics.forward_and_operators(q)`` and, unless gate2 is
    None, the markers whose pixels in P1, P2 (3, 4) miss their prediction ``H̄ M_home`` by more
    than the gate (squared, gate2 px²) are dropped (kinematics.prediction_gate); face: the
    used markers with ``on_face`` (N,) set; code INPUTS_MISSING when fewer than 3 of them
    remain or the centre marker (>= 0) is not used.

    Returns ``(code, A, H̄, ops_q, use, face)``, A as a C-contiguous float array (the
    partition's layout), H̄ and ops_q None for INPUTS_NAN. One compiled call unless
    ``PROJSERVO_JIT=0`` (:func:`generator_inputs_reference`).
    """
    if _jit.ENABLED:
        gate = gate2 is not None
        post = (P1, P2, M_home, _mask(on_face), gate, float(gate2) if gate else 0.0, int(centre))
        out = _inputs_kernel(A, valid, valid_target, q, kinematics.kernel_arrays(), post)
        if out is not None:
            return out
    return generator_inputs_reference(
        kinematics, A, valid, valid_target, q, P1=P1, P2=P2, M_home=M_home, on_face=on_face,
        gate2=gate2, centre=centre,
    )  # fmt: skip


def _mask(x) -> np.ndarray:
    """x as a writable C-contiguous bool array (no copy when it is one: _jit.mask)."""
    return _jit.mask(x)


def _inputs_kernel(A, valid, valid_target, q, pre, post):
    """generator_inputs by its kernel (``pre``: the kinematics' arrays, ``post``: the cameras,
    M_home, on_face and the gate and centre as the kernel takes them), or None when the
    reference must run. The arrays that vary are converted (no copy for the loop's): another
    dtype or layout would be compiled anew by numba."""
    A = _c64(A)
    try:  # the model's arrays are float64
        code, H_bar, ops, use, face = _pkernels.generator_inputs(
            A, _mask(valid), _mask(valid_target), _c64(q), *pre, *post
        )
    except _pkernels.TypingError:  # not arrays of those types: the reference takes them
        return None
    if code == 3:  # shapes that do not fit: the reference raises or reports
        return None
    if code == INPUTS_NAN:
        return code, A, None, None, use, face
    return code, A, H_bar, ops, use, face


class GeneratorInputs:
    """:func:`generator_inputs` with the arguments that are constant over a run bound once.

    ``GeneratorInputs(kinematics, P1=, P2=, M_home=, on_face=, gate2=, centre=)(A, valid,
    valid_target, q)`` is ``generator_inputs(kinematics, A, valid, valid_target, q, **bound)``
    (the TrajectoryGenerator's call, once a frame).
    """

    def __init__(self, kinematics, *, P1, P2, M_home, on_face, gate2, centre=-1):
        self._kinematics = kinematics
        self._kw = dict(P1=P1, P2=P2, M_home=M_home, on_face=on_face, gate2=gate2, centre=centre)
        gate = gate2 is not None
        self._pre = kinematics.kernel_arrays()
        self._post = (_c64(P1), _c64(P2), _c64(M_home), _mask(on_face), gate,
                      float(gate2) if gate else 0.0, int(centre))  # fmt: skip

    def __call__(self, A, valid, valid_target, q) -> tuple:
        """``(code, A, H̄, ops_q, use, face)`` as :func:`generator_inputs`."""
        if _jit.ENABLED:
            out = _inputs_kernel(A, valid, valid_target, q, self._pre, self._post)
            if out is not None:
                return out
        return generator_inputs(self._kinematics, A, valid, valid_target, q, **self._kw)


def generator_inputs_reference(
    kinematics, A, valid, valid_target, q, *, P1, P2, M_home, on_face, gate2, centre=-1
) -> tuple:
    """:func:`generator_inputs` by the reference functions, one after the other."""
    from projservo_drake.projective.kinematics import prediction_gate_reference

    A = np.ascontiguousarray(A, dtype=float)
    use = np.asarray(valid, bool) & np.asarray(valid_target, bool)
    q = np.asarray(q, float)
    if not (np.isfinite(A[:, use]).all() and np.isfinite(q).all()):
        return INPUTS_NAN, A, None, None, use, np.empty(0, dtype=np.int64)
    H_bar, ops_q = kinematics.forward_and_operators_reference(q)
    if gate2 is not None:
        use = prediction_gate_reference(P1, P2, A, H_bar, M_home, use, gate2)
    face = np.flatnonzero(use & np.asarray(on_face, bool))
    code = INPUTS_OK
    if face.shape[0] < 3 or (centre >= 0 and not use[centre]):
        code = INPUTS_MISSING
    return code, A, H_bar, ops_q, use, face


def fused_partition(
    A: np.ndarray,
    A_target: np.ndarray,
    *,
    face,
    ops_q: np.ndarray,
    P1: np.ndarray,
    P2: np.ndarray,
    optical_centres,
    centre: int | None = None,
    pixel_tol: float = DEFAULT_PIXEL_TOL,
    rtol: float = mech.DEFAULT_RTOL,
    singular_rtol: float = mech.DEFAULT_SINGULAR_RTOL,
    a_inf: np.ndarray | None = None,
    target=None,
    positive_angles: bool = False,
    guard_margin: float | None = None,
) -> tuple:
    """What directTWO's generator computes at a frame, in one compiled call.

    ``partition(A, A_target, ...)`` (same arguments, projective.partition), and when it is ok
    ``fused_rotation(partition, ops_q)``, ``visibility_thresholds(partition, optical_centres)``
    and, given ``guard_margin``, :func:`guard_fused_rotation` of the rotation the joints perform,
    ``Σ_j q_hat_sj Ĥ_j|Q``, with those thresholds and that margin. Returns
    ``(partition, q_hat_s, Ĥs, θs, thresholds, guard)``: ``(partition, None, None, 0.0, None,
    None)`` when the partition is not ok, guard None without guard_margin. The same values as
    those functions called one after the other (:func:`fused_partition_reference`), for a
    fraction of the Python calls.
    """
    if _jit.ENABLED and (centre is None or centre >= 0):
        args = _partition.kernel_args(
            A, A_target, face, ops_q, P1, P2, centre, pixel_tol, rtol, singular_rtol, a_inf, target,
            positive_angles,
        )  # fmt: skip
        O = _visibility.centres_array(optical_centres)
        if O.ndim == 2 and O.shape[0] > 0 and O.shape[1] == 4:
            out = _fused_kernel(args, O, optical_centres, guard_margin)
            if out is not None:
                return out
    return fused_partition_reference(
        A,
        A_target,
        face=face,
        ops_q=ops_q,
        P1=P1,
        P2=P2,
        optical_centres=optical_centres,
        centre=centre,
        pixel_tol=pixel_tol,
        rtol=rtol,
        singular_rtol=singular_rtol,
        a_inf=a_inf,
        target=target,
        positive_angles=positive_angles,
        guard_margin=guard_margin,
    )


def _fused_kernel(args, O, optical_centres, guard_margin):
    """fused_partition by its kernel (``args``: partition.kernel_args' tuple, O the optical
    centres as a (k, 4) array), or None when the reference must run."""
    guard = guard_margin is not None
    margin = float(guard_margin) if guard else 0.0
    try:
        out = _pkernels.partition_fused(*args, True, O, _QR_RANK_RTOL, guard, margin)
    except _pkernels.TypingError:  # not float arrays: the reference takes them
        return None
    if out[9] != 0.0:  # bad input or an eigenproblem that did not converge
        return None
    return _fused_from_kernel(out, args[2], O, optical_centres, guard_margin)


class FusedPartition:
    """:func:`fused_partition` with the arguments that are constant over a run bound once.

    ``FusedPartition(P1=, P2=, optical_centres=, a_inf=, centre=, guard_margin=, ...)(A, A_target,
    face, ops_q, target)`` is ``fused_partition(A, A_target, face=face, ops_q=ops_q, target=target,
    **bound)``; positive_angles is True. The control loop's call (the TrajectoryGenerator's, once
    a frame): A a C-contiguous float array and face an int64 index array as
    :func:`generator_inputs` returns them, target the target's face_side.
    """

    def __init__(self, *, P1, P2, optical_centres, a_inf, centre: int | None = None,
                 guard_margin: float | None = None, pixel_tol: float = DEFAULT_PIXEL_TOL,
                 rtol: float = mech.DEFAULT_RTOL,
                 singular_rtol: float = mech.DEFAULT_SINGULAR_RTOL):  # fmt: skip
        self._kw = dict(
            P1=P1, P2=P2, optical_centres=optical_centres, centre=centre, pixel_tol=pixel_tol,
            rtol=rtol, singular_rtol=singular_rtol, a_inf=a_inf, positive_angles=True,
            guard_margin=guard_margin,
        )  # fmt: skip
        self._guard_margin = guard_margin
        self._centres = optical_centres
        O = _visibility.centres_array(optical_centres)
        fast = O.ndim == 2 and O.shape[0] > 0 and O.shape[1] == 4
        self._O = O
        self._args = None
        if fast and (centre is None or centre >= 0):
            # kernel_args' constants (A, face, ops_q and the target are the call's)
            self._args = (
                _c64(P1), _c64(P2), -1 if centre is None else int(centre), float(pixel_tol),
                float(rtol), float(singular_rtol), _c64(a_inf),
            )  # fmt: skip

    def __call__(self, A, A_target, face, ops_q, target) -> tuple:
        """``(partition, q_hat_s, Ĥs, θs, thresholds, guard)`` as :func:`fused_partition`."""
        if _jit.ENABLED and self._args is not None:
            P1, P2, centre, pixel_tol, rtol, srtol, ai = self._args
            # (no copies for the loop's arrays; another dtype or layout would be compiled anew)
            args = (
                _c64(A), _partition._face_index(face), _c64(ops_q), P1, P2, centre, pixel_tol,
                rtol, srtol, ai, target.F, target.vec, True,
            )  # fmt: skip
            out = _fused_kernel(args, self._O, self._centres, self._guard_margin)
            if out is not None:
                return out
        return fused_partition(A, A_target, face=face, ops_q=ops_q, target=target, **self._kw)


_FUSED_LAYOUTS = {}
_BRANCHES = tuple(FusedBranch)


def _fused_from_kernel(out, ops, O, optical_centres, guard_margin) -> tuple:
    n, k = ops.shape[0], O.shape[0]
    L = _FUSED_LAYOUTS.get((n, k))
    if L is None:
        L = _FUSED_LAYOUTS[(n, k)] = _pkernels.fused_layout(n, k)
    part = _partition.partition_from_kernel(out, n)
    tail = out[L[0] :].tolist()
    code = tail[0]
    if code == -1.0:
        return part, None, None, 0.0, None, None
    q_s, Hs, ts = out[L[2] : L[3]], out[L[3] : L[4]].reshape(4, 4), tail[1]
    if code == 1.0:  # rank deficient: the minimum-norm solution, as fused_rotation
        q_s = np.linalg.lstsq(ops.reshape(n, 16).T, Hs.ravel(), rcond=None)[0]
    a = L[4] - L[0]
    thresholds = _visibility.make_visibility_thresholds(
        *tail[a : a + 6], tuple(tail[a + 6 : a + 6 + k])
    )
    guard = None
    if guard_margin is not None:
        if code == 0.0:
            g = L[6] - L[0]
            fused = _visibility.make_fused_thresholds(
                tail[g + 1], tail[g + 2], tuple(tail[g + 3 : g + 3 + k])
            )
            # FusedGuard(branch, fused), built without the frozen dataclass's __init__.
            guard = object.__new__(FusedGuard)
            guard.__dict__.update(branch=_BRANCHES[int(tail[g])], fused=fused)
        else:
            Hj = (q_s @ ops.reshape(n, 16)).reshape(4, 4)
            guard = guard_fused_rotation(
                part, Hj, ts, optical_centres, thresholds=thresholds, margin=guard_margin
            )
    return part, q_s, Hs, ts, thresholds, guard


def fused_partition_reference(
    A: np.ndarray,
    A_target: np.ndarray,
    *,
    face,
    ops_q: np.ndarray,
    P1: np.ndarray,
    P2: np.ndarray,
    optical_centres,
    centre: int | None = None,
    pixel_tol: float = DEFAULT_PIXEL_TOL,
    rtol: float = mech.DEFAULT_RTOL,
    singular_rtol: float = mech.DEFAULT_SINGULAR_RTOL,
    a_inf: np.ndarray | None = None,
    target=None,
    positive_angles: bool = False,
    guard_margin: float | None = None,
) -> tuple:
    """:func:`fused_partition` by the reference functions, one after the other."""
    part = _partition.partition_reference(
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
    if part.status != "ok":
        return part, None, None, 0.0, None, None
    q_s, Hs, ts = fused_rotation_reference(part, ops_q)
    thresholds = visibility_thresholds_reference(part, optical_centres)
    guard = None
    if guard_margin is not None:
        n = ops_q.shape[0]
        Hj = (q_s @ np.asarray(ops_q, float).reshape(n, 16)).reshape(4, 4)
        guard = guard_fused_rotation_reference(
            part, Hj, ts, optical_centres, thresholds=thresholds, margin=guard_margin
        )
    return part, q_s, Hs, ts, thresholds, guard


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
    branch: FusedBranch = FusedBranch.FUSED,
) -> np.ndarray:
    """directTWO [30]: ``q̇ = [q_hat_t q_hat_s] r`` with ``r = Λ e``, e = (τ, θs).

    partition: a Partition (status ok); gains: (2,) (λt, λs), 1/s; ops_q: (n, 4, 4) joint
    operators at Q (for q_hat_s). reference: optional, on e = (τ, θs). fused: optional
    ``(q_hat_s, θs)`` already computed by :func:`fused_rotation` for this partition.
    branch: the visibility guard's choice (:func:`guard_fused_rotation`); any other than FUSED
    is directTHREE [26] on e = (τ, θr, θp) with gains (λt, λs, λs), the held component's rate 0
    (τ for ROTATION_FIRST, θr for TRANSLATION_FIRST), and then ``reference`` is on (τ, θr, θp).
    Returns q̇ (n,), rad/s.
    """
    _check_speed(max_joint_speed)
    if _jit.ENABLED:
        _check(partition)
        b = branch if type(branch) is FusedBranch else FusedBranch(branch)
        p = partition
        lam = _gains(gains, 2)
        if lam is not None and b != FusedBranch.FUSED:
            e = (p.tau, p.theta_r, p.theta_p)
            q = (p.translation.q_hat, p.hinge.q_hat, p.planar.q_hat)
            qdot = _velocity(3, e, (*lam, lam[1]), reference, *q, int(b), max_joint_speed)
            if qdot is not None:
                return qdot
        elif lam is not None:
            if fused is None:
                q_s, _, ts = fused_rotation(p, ops_q)
            else:
                q_s, ts = fused[0], float(fused[1])
            e = (p.tau, ts, 0.0)
            q_t = p.translation.q_hat
            qdot = _velocity(2, e, (*lam, 0.0), reference, q_t, q_s, q_s, 0, max_joint_speed)
            if qdot is not None:
                return qdot
    return direct_two_reference(
        partition,
        gains,
        ops_q,
        max_joint_speed=max_joint_speed,
        reference=reference,
        fused=fused,
        branch=branch,
    )


def direct_two_reference(
    partition,
    gains,
    ops_q: np.ndarray,
    *,
    max_joint_speed: float | None = None,
    reference: Reference | None = None,
    fused: tuple | None = None,
    branch: FusedBranch = FusedBranch.FUSED,
) -> np.ndarray:
    """:func:`direct_two` in numpy (the reference of the compiled kernel)."""
    _check(partition)
    branch = FusedBranch(branch)
    if branch != FusedBranch.FUSED:
        g = np.asarray(gains, float)
        if g.shape != (2,):
            raise ControlError(f"2 gains expected, got shape {g.shape}")
        lt, ls = float(g[0]), float(g[1])
        r = _rates(partition.errors, np.array([lt, ls, ls]), reference)
        if branch == FusedBranch.ROTATION_FIRST:
            r[0] = 0.0
        elif branch == FusedBranch.TRANSLATION_FIRST:
            r[1] = 0.0
        Q = np.array([partition.translation.q_hat, partition.hinge.q_hat, partition.planar.q_hat])
        return _finish(r @ Q, max_joint_speed)
    if fused is None:
        qs, _, ts = fused_rotation_reference(partition, ops_q)
    else:
        qs, ts = np.asarray(fused[0], float), float(fused[1])
    e = np.array([partition.tau, ts])
    r = _rates(e, gains, reference)
    qdot = r[0] * partition.translation.q_hat + r[1] * qs
    return _finish(qdot, max_joint_speed)


__all__ = [
    "FUSED_VISIBILITY_MARGIN",
    "ControlError",
    "FusedBranch",
    "FusedGuard",
    "Reference",
    "direct_three",
    "direct_three_reference",
    "direct_two",
    "direct_two_reference",
    "fused_partition",
    "fused_partition_reference",
    "fused_rotation",
    "fused_rotation_reference",
    "guard_fused_rotation",
    "guard_fused_rotation_reference",
    "limit_joint_speed",
    "reference_along",
]
