"""The ground-truth monitor's arithmetic at one frame (systems.monitor.GroundTruthMonitor).

:func:`truth_sample` computes the monitor's sample vector (the layout of
systems.monitor.MonitorLayout) from the true tool pose, the markers' true projection and the
loop's signals; one compiled call unless ``PROJSERVO_JIT=0`` (:func:`truth_sample_reference`,
numpy, is the reference). No Drake import: the block passes arrays.
"""

import math

import numpy as np

from projservo_drake.projective import _jit
from projservo_drake.projective._jit import c64 as _c64

if _jit.ENABLED:
    from projservo_drake.control import _kernels
    from projservo_drake.projective._kernels import TypingError


class TruthConstants:
    """What the sample needs that is constant over a run (float arrays in C order).

    goal_p: (3, N) the markers at the goal pose; goal_px: (k, 2, N) their goal pixels; X_TF:
    (4, 4) the face frame in the tool frame; p_WC: (k, 3) the cameras' centres; bounds:
    (k, 2, 1) the largest pixel coordinates (width - 1, height - 1); c0, c1: (3,) the face
    centre at the start and at the goal.
    """

    def __init__(self, *, goal_p, goal_px, X_TF, p_WC, bounds, c0, c1):
        self.goal_p, self.goal_px, self.X_TF = _c64(goal_p), _c64(goal_px), _c64(X_TF)
        self.p_WC, self.bounds = _c64(p_WC), _c64(bounds)
        self.c0 = _c64(c0)
        self.c01 = _c64(np.asarray(c1, float) - self.c0)
        self.c01_L2 = float(self.c01 @ self.c01)


def truth_sample(X_WT, p, uv, depth, state, command, status, const: TruthConstants):
    """The monitor's sample (systems.monitor.MonitorLayout's order, n = len(command) joints).

    X_WT: (4, 4) the tool pose; p: (3, N) the markers in the world; uv, depth: (k, 2, N) and
    (k, N) their pixels and depths in the k cameras; state: (2 n) [q, v]; command: (n,);
    status: (2,) the controller's [code, step_us]. Fields: marker errors (m), image errors (px;
    a NaN or infinite one 1e6), the face's visibility cosine per camera, markers outside each
    image, whether the command is not finite, |v|, q, the command (NaN as 0), the face centre,
    the tool rotation (row-major), the centre's distance to the segment start-goal, the pixels
    (NaN as -1e6), the status.
    """
    if _jit.ENABLED:
        try:
            y = _kernels.truth_sample(
                _c64(X_WT), _c64(p), _c64(uv), _c64(depth), _c64(state), _c64(command),
                _c64(status), const.goal_p, const.goal_px, const.X_TF, const.p_WC, const.bounds,
                const.c0, const.c01, const.c01_L2,
            )  # fmt: skip
        except TypingError:  # not float arrays: the reference takes them
            y = None
        if y is not None and y.shape[0]:
            return y
    return truth_sample_reference(X_WT, p, uv, depth, state, command, status, const)


def truth_sample_reference(X_WT, p, uv, depth, state, command, status, const: TruthConstants):
    """:func:`truth_sample` in numpy."""
    n = len(command)
    N = p.shape[1]
    d = p - const.goal_p
    e = uv - const.goal_px
    img_err = np.sqrt((e * e).sum(axis=1)).ravel()
    img_err = np.nan_to_num(img_err, nan=1e6, posinf=1e6)
    X_WF = X_WT @ const.X_TF
    normal, centre = X_WF[:3, 2], X_WF[:3, 3]
    dc = const.p_WC - centre  # (k, 3)
    inside = (depth > 0) & ((uv >= 0) & (uv <= const.bounds)).all(axis=1)
    cmd = np.asarray(command, float)
    finite_cmd = bool(np.isfinite(cmd).all())
    x = np.asarray(state, float)
    a, ab, L2 = const.c0, const.c01, const.c01_L2
    s = 0.0 if L2 < 1e-12 else min(max(float((centre - a) @ ab) / L2, 0.0), 1.0)
    r = centre - (a + s * ab)
    return np.concatenate(
        (
            np.sqrt((d * d).sum(axis=0)),  # marker_error_m
            img_err,  # image_error_px
            (dc @ normal) / np.sqrt((dc * dc).sum(axis=1)),  # visibility_cosine
            N - inside.sum(axis=1),  # out_of_image
            (float(not finite_cmd),),  # nan_command
            np.abs(x[n:]),  # joint_speed
            x[:n],  # q
            cmd if finite_cmd else np.nan_to_num(cmd),  # command
            centre,
            X_WT[:3, :3].ravel(),  # tool_rotation
            (math.sqrt(float(r @ r)),),  # centre_deviation_m
            np.nan_to_num(uv.ravel(), nan=-1e6),  # true_px
            np.asarray(status, float),  # controller_status, controller_step_us
        ),
        dtype=float,
    )
