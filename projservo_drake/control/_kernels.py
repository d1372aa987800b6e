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
from projservo_drake.projective._kernels import _pymax

# Components whose rate is held at 0, by FusedBranch code: ROTATION_FIRST holds τ,
# TRANSLATION_FIRST holds θr (control.direct.direct_two).
_ROTATION_FIRST = 2
_TRANSLATION_FIRST = 3


@kernel(error_model="numpy")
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
    finite = True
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


@kernel(error_model="numpy")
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
            x = np.empty(3)
            y = np.empty(3)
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
