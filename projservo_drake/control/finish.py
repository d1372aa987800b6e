"""The direct laws' finishing stage: near the goal, hand over to an image-based law.

The paper's direct laws [26]-[32] steer the task's partition (τ, θr, θp, or θs) to zero, i.e. the
reconstructed face onto the reconstructed target. Their end point is therefore set by the
target's reconstruction, whose depth noise (about depth / baseline times the pixel noise) leaves
a constant tilt; the convergence test judges the images. Near the goal, where the remaining
motion is small and certified visible, the motion is handed over to the stacked pseudo-inverse
of both cameras' image Jacobians on the identified projective model (the paper's law (a),
[12]-[13]), whose steady state is set by the goal images themselves. Small motions are what that
law is good at; the large ones, where it runs into self-occlusion, stay with the paper's law.

The hand-over (:func:`finish_step`) is a blend ``q̇ = (1 - s(w)) q̇_paper + s(w) q̇_image``
(:func:`blend`) with a weight ``w`` in [0, 1] that

- engages when the task is near the goal: ``nearness <= 1`` (:func:`nearness`: the largest of
  the remaining fused rotation θs over ``rotation_deg`` and the largest image distance of a face
  marker from its target over ``image_px``) and the remaining motion is certified visible;
- releases only when the nearness exceeds ``release`` (> 1) or visibility is no longer certified
  (hysteresis: noise on θs and the pixels cannot make it chatter);
- moves towards 1 (engaged) or 0 (released) by at most ``dt / ramp_s`` per frame, and the
  command blends by the smoothstep ``s(w) = 3 w² - 2 w³``, so the command is continuous and so is
  its rate of change at both ends of the ramp.

Pure numpy; the generator (systems/generator.py) keeps ``(w, engaged)`` in its state and the
direct-law blocks blend. :func:`image_gap_px` runs a compiled kernel (control/_kernels.py) unless
``PROJSERVO_JIT=0``; :func:`image_rows` is kinematics.stereo_image_rows (compiled likewise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64
from projservo_drake.projective.kinematics import stereo_image_rows

if _jit.ENABLED:
    from projservo_drake.control import _kernels
    from projservo_drake.projective._kernels import TypingError

#: ``controller.finish`` values: no finishing stage (the paper's law alone), or the hand-over to
#: the stacked image-based law on the identified model.
FINISH_MODES = ("none", "image")
DEFAULT_FINISH = "image"


@dataclass(frozen=True)
class FinishSchedule:
    """When the finishing stage engages, releases and how fast it blends.

    rotation_deg: remaining fused rotation θs (deg) counted as "near" (nearness 1).
    image_px: largest image distance (px) of a face marker from its target counted as "near".
    release: the nearness above which an engaged stage releases (> 1: the hysteresis band).
    ramp_s: time (s) for the weight to go from 0 to 1 (or back).
    """

    rotation_deg: float = 4.0
    image_px: float = 8.0
    release: float = 2.0
    ramp_s: float = 1.0

    def __post_init__(self):
        if not (self.rotation_deg > 0 and self.image_px > 0):
            raise ValueError("finish thresholds must be > 0")
        if not self.release > 1.0:
            raise ValueError("finish release must be > 1 (hysteresis)")
        if not self.ramp_s > 0:
            raise ValueError("finish ramp must be > 0")


@dataclass(frozen=True)
class FinishState:
    """weight: the blend weight w in [0, 1]; engaged: whether w is heading for 1."""

    weight: float = 0.0
    engaged: bool = False


def nearness(theta_s: float, image_gap_px: float, schedule: FinishSchedule) -> float:
    """``max(θs / rotation_deg, gap / image_px)`` (θs in rad, gap in px): <= 1 is near the goal.

    θs is taken modulo 2π to (-π, π] in magnitude (a turn by 2π - ε is a small rotation).
    Non-finite inputs give inf (never near).
    """
    th = abs(float(theta_s))
    gap = float(image_gap_px)
    if not (math.isfinite(th) and math.isfinite(gap)):
        return float("inf")
    th = th % (2.0 * math.pi)
    th = min(th, 2.0 * math.pi - th)
    return max(math.degrees(th) / schedule.rotation_deg, gap / schedule.image_px)


def finish_step(
    state: FinishState, *, near: float, certified: bool, dt: float, schedule: FinishSchedule
) -> FinishState:
    """The next weight and engagement, one frame of ``dt`` seconds later (module docstring).

    near: :func:`nearness` at this frame; certified: the remaining motion keeps the face
    visible (e.g. directTWO's guard finds the fused rotation clear of its margin).
    """
    if state.engaged:
        engaged = bool(certified and near <= schedule.release)
    else:
        engaged = bool(certified and near <= 1.0)
    step = max(float(dt), 0.0) / schedule.ramp_s
    goal = 1.0 if engaged else 0.0
    w = float(state.weight)
    w = min(goal, w + step) if goal > w else max(goal, w - step)
    return FinishState(weight=min(1.0, max(0.0, w)), engaged=engaged)


def blend_factor(weight: float) -> float:
    """The smoothstep ``3 w² - 2 w³`` of the weight clipped to [0, 1]."""
    w = min(1.0, max(0.0, float(weight)))
    return w * w * (3.0 - 2.0 * w)


def blend(qdot_paper: np.ndarray, qdot_image, weight: float) -> np.ndarray:
    """``(1 - s) q̇_paper + s q̇_image`` with ``s = blend_factor(weight)``; q̇ (n,) rad/s.

    qdot_image may be None when ``s = 0`` (it is then not needed).
    """
    s = blend_factor(weight)
    if s == 0.0:
        return np.asarray(qdot_paper, float)
    if s == 1.0:
        return np.asarray(qdot_image, float)
    return (1.0 - s) * np.asarray(qdot_paper, float) + s * np.asarray(qdot_image, float)


def image_gap_px(P1, P2, A, A_target, use) -> float:
    """Largest image distance (px, either camera) between points A and A_target (4, N) at ``use``.

    0 when no marker is used.
    """
    if _jit.ENABLED:
        try:  # the model's cameras: float64 arrays (the kernel checks the shapes)
            gap = _kernels.image_gap(P1, P2, _c64(A), _c64(A_target), _jit.mask(use))
        except TypingError:  # not arrays: the reference takes them
            gap = -1.0
        if not gap < 0.0:
            return gap
    return image_gap_px_reference(P1, P2, A, A_target, use)


def image_gap_px_reference(P1, P2, A, A_target, use) -> float:
    """:func:`image_gap_px` in numpy."""
    k = np.flatnonzero(use)
    if k.shape[0] == 0:
        return 0.0
    P = np.concatenate((np.asarray(P1, float), np.asarray(P2, float)))
    x = (P @ np.concatenate((A[:, k], A_target[:, k]), axis=1)).reshape(2, 3, 2, -1)
    u = x[:, :2] / x[:, 2:]
    d = u[:, :, 0] - u[:, :, 1]
    return float(np.sqrt((d * d).sum(axis=1).max()))


def image_rows(kinematics, P1, P2, M_home, q, obs_pixels, goal_pixels, use):
    """Stacked image Jacobian (2 K, n) and error (2 K,) of both cameras on the projective model.

    [12]-[13] at the measured joints ``q`` (n,): points ``M(q) = H̄(q) M_home`` (M_home (4, N),
    modelled columns only), operators at Q, the identified cameras P1, P2 (3, 4).
    obs_pixels, goal_pixels: ((2, N), (2, N)) of camera 1 and 2; use: ((N,), (N,)) bool, the
    pixels seen now and in the goal. The error is current minus goal, marker-major per camera
    (:func:`~projservo_drake.projective.kinematics.stereo_image_rows`, camera 1 first).
    """
    H_bar, ops = kinematics.forward_and_operators(q)
    J, e, _ = stereo_image_rows(
        H_bar, ops, M_home, P1, P2, *obs_pixels, *goal_pixels, use[0], use[1]
    )
    return J, e


__all__ = [
    "DEFAULT_FINISH",
    "FINISH_MODES",
    "FinishSchedule",
    "FinishState",
    "blend",
    "blend_factor",
    "finish_step",
    "image_gap_px",
    "image_gap_px_reference",
    "image_rows",
    "nearness",
]
