"""Compiled kernels (numba) of control/: the direct laws' joint velocity and the finishing
stage's image gap.

direct_velocity: the reference is control.direct (direct_three_reference, direct_two_reference):
the rates ``r = Λ e`` (or ``-ė_ref + Λ (e - e_ref)`` with a reference), ``q̇ = Σ_k r_k q_hat_k``,
the check that q̇ is finite and the uniform joint-speed limit, in one call. image_gap: the
reference is control.finish.image_gap_px_reference. The public functions dispatch here unless
``PROJSERVO_JIT=0`` (projective/_jit.py). No Drake import; not public API.
"""

import math

import numpy as np

from projservo_drake.projective._jit import kernel
from projservo_drake.projective._kernels import _I0, _NP, _NP_IN, _TRUE, _local1, _pymax, _pymin

# Components whose rate is held at 0, by FusedBranch code: ROTATION_FIRST holds τ,
# TRANSLATION_FIRST holds θr (control.direct.direct_two).
_ROTATION_FIRST = 2
_TRANSLATION_FIRST = 3


@kernel(**_NP)
def direct_velocity(k, e0, e1, e2, l0, l1, l2, e_ref, de_ref, q0, q1, q2, branch, limit, v_max):
    """q̇ (n,) of a direct law and whether it is finite (nothing else is checked here).

    k = 2: directTWO fused, errors (e0, e1) = (τ, θs), gains (l0, l1), rows q0 = q_hat_t,
    q1 = q_hat_s; k = 3: errors (τ, θr, θp), gains (l0, l1, l2), rows q0, q1, q2 = q_hat_t,
    q_hat_r, q_hat_p. e_ref, de_ref: (k,) reference, or (0,) for none; branch: directTWO's
    FusedBranch code (holds τ for ROTATION_FIRST, θr for TRANSLATION_FIRST; any other code holds
    nothing); limit, v_max: the uniform joint-speed limit (control.direct.limit_joint_speed)
    when limit is True.
    """
    e = (e0, e1, e2)
    lam = (l0, l1, l2)
    r0 = r1 = r2 = 0.0
    for i in range(k):
        if e_ref.shape[0] == 0:
            ri = lam[i] * e[i]
        else:
            ri = -de_ref[i] + lam[i] * (e[i] - e_ref[i])
        if i == 0:
            r0 = ri
        elif i == 1:
            r1 = ri
        else:
            r2 = ri
    if k == 3 and branch == _ROTATION_FIRST:
        r0 = 0.0
    elif k == 3 and branch == _TRANSLATION_FIRST:
        r1 = 0.0
    n = q0.shape[0]
    qdot = np.empty(n)
    finite = _TRUE
    peak = 0.0
    for j in range(n):
        v = r0 * q0[j] + r1 * q1[j]
        if k == 3:
            v += r2 * q2[j]
        qdot[j] = v
        if not math.isfinite(v):
            finite = False
        peak = _pymax(peak, abs(v))  # max() (one compiled helper serves all)
    if finite and limit and peak > v_max:
        s = v_max / peak
        for j in range(n):
            qdot[j] = qdot[j] * s
    return qdot, finite


@kernel(**_NP)
def image_gap(P1, P2, A, At, use):
    """The largest image distance (px) between the columns of A and At (4, N) where use (N,) is
    set, in either camera P1, P2 (3, 4); 0 when none is used (control.finish.image_gap_px: np.max,
    so a NaN distance is the result). -1 when the shapes do not fit (nothing computed)."""
    N = use.shape[0]
    shapes = A.shape[0] == 4 and A.shape[1] == N and At.shape[0] == 4 and At.shape[1] == N
    shapes = shapes and P1.shape[0] == 3 and P1.shape[1] == 4 and P2.shape[0] == 3
    if not (shapes and P2.shape[1] == 4):
        return -1.0
    worst = 0.0
    for k in range(N):
        if not use[k]:
            continue
        for cam in range(2):
            P = P1 if cam == 0 else P2
            x = _local1(3)
            y = _local1(3)
            for r in range(3):
                xr = yr = 0.0  # the sums in the same order, as loops: fewer subscripts to compile
                for c in range(4):
                    xr += P[r, c] * A[c, k]
                    yr += P[r, c] * At[c, k]
                x[r] = xr
                y[r] = yr
            du = x[0] / x[2] - y[0] / y[2]
            dv = x[1] / x[2] - y[1] / y[2]
            d2 = du * du + dv * dv
            if worst == worst and (d2 > worst or d2 != d2):
                worst = d2
    return math.sqrt(worst)


@kernel(**_NP_IN)
def _nan_to_num(x, nan):
    """np.nan_to_num(x, nan=nan) of one float: NaN as ``nan``, ±inf as the largest floats."""
    if x != x:
        return nan
    if x > 1.7976931348623157e308:
        return 1.7976931348623157e308
    if x < -1.7976931348623157e308:
        return -1.7976931348623157e308
    return x


@kernel(**_NP)
def truth_sample(X_WT, p, uv, depth, state, command, status, goal_p, goal_px, X_TF, p_WC, bounds,
                 c0, c01, c01_L2):  # fmt: skip
    """The ground-truth monitor's sample: control.monitor_math.truth_sample_reference in one
    call (its arguments, the TruthConstants' fields spelled out). An empty array when the
    shapes do not fit (the caller runs the reference)."""
    N = p.shape[1]
    k = uv.shape[0]
    n = command.shape[0]
    shapes = p.shape[0] == 3 and uv.shape[1] == 2 and uv.shape[2] == N and depth.shape[0] == k
    shapes = shapes and depth.shape[1] == N and state.shape[0] == 2 * n and status.shape[0] == 2
    shapes = shapes and goal_p.shape[0] == 3 and goal_p.shape[1] == N and goal_px.shape[0] == k
    shapes = shapes and goal_px.shape[2] == N and p_WC.shape[0] == k and bounds.shape[0] == k
    shapes = shapes and X_WT.shape[0] == 4 and X_WT.shape[1] == 4
    if not shapes:
        return np.empty(0)
    y = np.empty(N + k * N + 2 * k + 1 + 3 * n + 3 + 9 + 1 + 2 * k * N + 2)
    i = _I0
    for m in range(N):  # marker_error_m
        a = p[0, m] - goal_p[0, m]
        b = p[1, m] - goal_p[1, m]
        c = p[2, m] - goal_p[2, m]
        y[i] = math.sqrt(a * a + b * b + c * c)
        i += 1
    for cam in range(k):  # image_error_px
        for m in range(N):
            a = uv[cam, 0, m] - goal_px[cam, 0, m]
            b = uv[cam, 1, m] - goal_px[cam, 1, m]
            e = math.sqrt(a * a + b * b)
            y[i] = e if e <= 1.7976931348623157e308 else 1e6  # NaN and inf: 1e6
            i += 1
    # The face frame X_WT X_TF: its z axis (the normal) and origin (the centre).
    nz = _local1(3)
    ce = _local1(3)
    for r in range(3):
        nz[r] = X_WT[r, 0] * X_TF[0, 2] + X_WT[r, 1] * X_TF[1, 2] + X_WT[r, 2] * X_TF[2, 2]
        nz[r] += X_WT[r, 3] * X_TF[3, 2]
        ce[r] = X_WT[r, 0] * X_TF[0, 3] + X_WT[r, 1] * X_TF[1, 3] + X_WT[r, 2] * X_TF[2, 3]
        ce[r] += X_WT[r, 3] * X_TF[3, 3]
    for cam in range(k):  # visibility_cosine
        a = p_WC[cam, 0] - ce[0]
        b = p_WC[cam, 1] - ce[1]
        c = p_WC[cam, 2] - ce[2]
        y[i] = (a * nz[0] + b * nz[1] + c * nz[2]) / math.sqrt(a * a + b * b + c * c)
        i += 1
    for cam in range(k):  # out_of_image
        out = _I0
        for m in range(N):
            u, v = uv[cam, 0, m], uv[cam, 1, m]
            inside = depth[cam, m] > 0.0 and u >= 0.0 and v >= 0.0
            inside = inside and u <= bounds[cam, 0, 0] and v <= bounds[cam, 1, 0]
            if not inside:
                out += 1
        y[i] = out
        i += 1
    finite = _TRUE
    for j in range(n):
        if not math.isfinite(command[j]):
            finite = False
    y[i] = 0.0 if finite else 1.0  # nan_command
    i += 1
    for j in range(n):  # joint_speed
        y[i] = abs(state[n + j])
        i += 1
    for j in range(n):  # q
        y[i] = state[j]
        i += 1
    for j in range(n):  # command (np.nan_to_num's values when not finite)
        y[i] = _nan_to_num(command[j], 0.0)
        i += 1
    for r in range(3):  # centre
        y[i] = ce[r]
        i += 1
    for r in range(3):  # tool_rotation, row-major
        for c in range(3):
            y[i] = X_WT[r, c]
            i += 1
    # centre_deviation_m: the distance of the centre to the segment c0 -> c0 + c01.
    s = 0.0
    if c01_L2 >= 1e-12:
        s = (ce[0] - c0[0]) * c01[0] + (ce[1] - c0[1]) * c01[1] + (ce[2] - c0[2]) * c01[2]
        s = _pymin(_pymax(s / c01_L2, 0.0), 1.0)  # min(max()): no overload of its own
    a = ce[0] - (c0[0] + s * c01[0])
    b = ce[1] - (c0[1] + s * c01[1])
    c = ce[2] - (c0[2] + s * c01[2])
    y[i] = math.sqrt(a * a + b * b + c * c)
    i += 1
    for cam in range(k):  # true_px (np.nan_to_num(nan=-1e6)'s values)
        for r in range(2):
            for m in range(N):
                y[i] = _nan_to_num(uv[cam, r, m], -1e6)
                i += 1
    y[i] = status[0]
    y[i + 1] = status[1]
    return y
