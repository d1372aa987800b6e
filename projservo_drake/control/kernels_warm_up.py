"""Compile, or load from numba's cache, every kernel of the control loop once.

:func:`warm_up` runs each public function that dispatches to a kernel (projective/_kernels.py,
control/_kernels.py) once on a small synthetic task, with the argument types the loop passes. A
test session (tests/conftest.py) or a sweep calls it before its subprocesses start, so that they
all load the cache instead of compiling side by side; benchmarks/control_step.py times it cold
(empty ``NUMBA_CACHE_DIR``) and warm. No Drake import.
"""

import os

import numpy as np

#: The stages the warm-up runs: the partition's kernel (the largest) and all the others, so
#: that two processes can compile them side by side.
STAGES = ("partition", "others")


def warm_up(processes: int = 1) -> None:
    """Compile every kernel of the control loop, or load it from numba's cache (a 6R arm in a
    Euclidean frame seen by two cameras is the task). Does nothing with ``PROJSERVO_JIT=0``;
    with ``auto`` in a process that runs the reference (the cache was cold at import), compiles
    them in a child process (:func:`~projservo_drake.projective._jit.compile_now`).

    processes: 2 compiles the partition's kernel in a subprocess while this process compiles
    the others, then loads it from the cache the subprocess wrote (about half the wall time of a
    cold cache on two free cores; the subprocess is started only if that kernel is not in the
    cache yet).
    """
    from projservo_drake.projective import _jit

    if not _jit.ENABLED:
        if _jit.SETTING == "auto":  # this process runs the reference: fill the cache for others
            _jit.compile_now()
        return
    if processes > 1 and not _cached("partition_fused"):
        child = _spawn("partition")
        try:
            _warm(("others",))
        finally:
            child.wait()
    _warm(STAGES)
    if cache_complete():
        _jit.mark_cache_ready()  # PROJSERVO_JIT=auto runs the kernels from now on


def _dispatchers():
    """Every compiled kernel (numba dispatcher) of the two kernel modules."""
    from projservo_drake.control import _kernels as control_kernels
    from projservo_drake.projective import _kernels as projective_kernels

    for module in (projective_kernels, control_kernels):
        for value in vars(module).values():
            if hasattr(value, "_cache") and hasattr(value, "py_func"):
                yield value


def cache_complete() -> bool:
    """Whether numba's cache holds a fresh entry of every kernel (an index whose source stamp
    matches the source; the helpers compiled for linking only are not cached); False when that
    cannot be told."""
    from projservo_drake.projective import _jit

    try:
        kernels = [d for d in _dispatchers() if d.py_func not in _jit._LINK_ONLY]
        return bool(kernels) and all(d._cache._cache_file._load_index() for d in kernels)
    except Exception:  # noqa: BLE001  (numba's private layout: not complete)
        return False


def _cached(name: str) -> bool:
    """Whether numba's cache has an index for the kernel (False if that cannot be told)."""
    from projservo_drake.projective import _kernels

    try:
        return os.path.exists(getattr(_kernels, name)._cache._cache_file._index_path)
    except Exception:  # noqa: BLE001  (numba's private layout: a cold-cache guess is harmless)
        return False


def _spawn(stage: str):
    """A subprocess that runs one stage of the warm-up (same interpreter, package, cache)."""
    import subprocess

    from projservo_drake.projective import _jit

    code = f"from projservo_drake.control.kernels_warm_up import _warm; _warm(({stage!r},))"
    return subprocess.Popen(_jit.child_command(code), env=_jit._child_env())


def _warm(stages) -> None:
    """Run the named stages of the warm-up (STAGES) once each."""
    from projservo_drake.control import classical, direct, finish, monitor_math
    from projservo_drake.projective import (
        kinematics,
        lie,
        partition,
        stereo,
        structure_fit,
        visibility,
    )

    # Joint axes (direction, a point) of a regular 6R arm: operators of rank 6 at home, so that
    # the task's partition is ok and the stages after it run too.
    axes = ((0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1))
    points = ((0, 0, 0.3), (0, 0, 0.45), (0.05, 0, 0.9), (0, 0, 1.1), (0.02, 0, 1.35),
              (0.01, 0.02, 1.35))  # fmt: skip
    H_hat = np.zeros((6, 4, 4))
    for j, (w, c) in enumerate(zip(axes, points)):
        W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        H_hat[j, :3, :3] = W
        H_hat[j, :3, 3] = -W @ np.array(c, float)
    q_home = np.array([0.2, 0.3, 1.0, 0.3, 0.5, 0.2])
    kin = kinematics.ProjectiveKinematics(H_hat=H_hat, q_home=q_home)
    X = np.array([[0.05, -0.05, -0.05, 0.03, 0.0, 0.05, 0.03, -0.03],
                  [0.04, 0.04, -0.04, -0.04, 0.01, -0.01, 0.0, -0.01],
                  [1.49] * 6 + [1.54, 1.53]])  # fmt: skip
    M = np.vstack((X, np.ones((1, 8))))
    H_bar, ops = kin.forward_and_operators(q_home + 0.1)
    M_goal = H_bar @ M
    Ps = []
    for x in (-0.15, 0.15):
        R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
        t = -R @ np.array([x, 0.0, 3.0])
        Ps.append(
            np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]]) @ np.hstack((R, t[:, None]))
        )
    P1, P2 = Ps
    m1, m2 = (P1 @ M)[:2] / (P1 @ M)[2], (P2 @ M)[:2] / (P2 @ M)[2]
    valid = np.ones(8, bool)
    face = np.arange(6)
    a_inf = np.array([0.0, 0.0, 0.0, 1.0])
    centres = (np.array([-0.15, 0.0, 3.0, 1.0]), np.array([0.15, 0.0, 3.0, 1.0]))
    target = partition.face_side(M_goal, face, a_inf)
    H_bar, ops = kin.forward_and_operators(q_home)
    kw = dict(face=face, ops_q=ops, P1=P1, P2=P2, a_inf=a_inf, target=target)
    if "partition" in stages:
        partition.partition(M, M_goal, positive_angles=True, **kw)
        direct.fused_partition(M, M_goal, optical_centres=centres, positive_angles=True,
                               guard_margin=0.2, **kw)  # fmt: skip
        # The triangulation too, so that the two processes of warm_up(processes=2) take about
        # the same time (its point helper is in the cache by then: the structure fit, first of
        # the other stage, compiles it).
        stereo.triangulate_linear(P1, P2, m1, m2)
        stereo.reconstruct_points(P1, P2, m1, m2, valid, 0.0, 3.0)
    if "others" not in stages:
        return
    # The structure fit (upgrade: this Euclidean frame), as the reconstruction and the tests
    # call it: the points vector and the fit with a scalar and a per-pixel sigma.
    S = structure_fit.MarkerStructure(P1=P1, P2=P2, M_home=M, upgrade=np.eye(4))
    S.reconstruct_points(m1, m2, valid, valid, 0.0, sigma_px=0.5, max_reprojection_px=3.0)
    S.fit(m1, m2, valid, valid, sigma_px=0.5)
    S.fit(m1, m2, valid, valid, sigma_px=np.full((2, 8), 0.5), H0=np.eye(4))
    H_bar, ops = kin.forward_and_operators(q_home)
    kinematics.prediction_gate(P1, P2, M, H_bar, M, valid, 625.0)
    direct.generator_inputs(kin, M, valid, valid, q_home, P1=P1, P2=P2, M_home=M, on_face=valid,
                            gate2=625.0)  # fmt: skip
    J = kinematics.point_jacobians(ops, M)
    kinematics.image_jacobians(P1, M, J)
    rows, e, _ = kinematics.stereo_image_rows(H_bar, ops, M, P1, P2, m1, m2, m1, m2, valid, valid)
    classical.pinv_solve(rows, e)
    finish.image_gap_px(P1, P2, M, M_goal, valid)
    # The monitor's sample, with the arguments the loop passes (the projection read-only: the
    # wrapper converts it to the kernels' one array type, _jit.c64).
    uv = np.stack((m1, m2))
    p_W, depth = X.copy(), np.full((2, 8), 3.0)
    for a in (p_W, uv, depth):
        a.flags.writeable = False
    const = monitor_math.TruthConstants(goal_p=X, goal_px=np.stack((m1, m2)), X_TF=np.eye(4),
                                        p_WC=np.array([[-0.15, 0, 3], [0.15, 0, 3]]),
                                        bounds=np.array([[[639.0], [479.0]]] * 2),
                                        c0=np.zeros(3), c1=np.ones(3))  # fmt: skip
    monitor_math.truth_sample(np.eye(4), p_W, uv, depth, np.zeros(12), np.zeros(6),
                              np.zeros(2), const)  # fmt: skip
    lie.fuse_rotations(H_hat[0], 0.3, H_hat[5], 0.2)
    # The partition's reference gives the other stages a Partition without its kernel.
    p = partition.partition_reference(M, M_goal, positive_angles=True, **kw)
    # (ok: the arm above is regular; tests/control/test_kernels.py checks every kernel ran)
    q_s, Hs, theta_s = direct.fused_rotation(p, ops)
    v = visibility.visibility_thresholds(p, centres)
    direct.guard_fused_rotation(p, Hs, theta_s, centres, thresholds=v)
    direct.direct_two(p, [0.5, 0.5], ops, fused=(q_s, theta_s), max_joint_speed=1.0)
    direct.direct_two(p, [0.5, 0.5], ops, branch=direct.FusedBranch.SPLIT)
    direct.direct_three(p, [0.5, 0.5, 0.5])
