"""The compiled kernels behind control/ against their numpy references.

Fusion's joint coordinates (QR, with numpy's lstsq where the operators are rank deficient),
directTWO's visibility guard, the joint velocity of directTWO (every branch of the guard) and of
directTHREE, the generator's stages in one call (fused_partition) and the pseudo-inverse of the
classical laws: same values to relative 1e-9, same branches, same errors, on random tasks
(hypothesis draws the seeds) and on degenerate ones.
"""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from projservo_drake.control import classical, direct, finish
from projservo_drake.control.direct import ControlError, FusedBranch, Reference
from projservo_drake.projective import _jit
from projservo_drake.projective.kinematics import ProjectiveKinematics
from projservo_drake.projective.partition import face_side, partition_reference, plane_at_infinity
from tests.projective.test_kernels import (
    RTOL,
    assert_same_partition,
    close,
    deviation,
    perturbed,
    same_statuses,
)
from tests.projective.test_partition import FACE, make_scene

pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="PROJSERVO_JIT=0: no kernel to compare")

SETTINGS = settings(max_examples=40, deadline=None, database=None)
seeds = st.integers(0, 2**32 - 1)


def _task(seed, spread=0.8):
    """A random task of a random projective frame: (scene, partition, ops_q, rng)."""
    rng = np.random.default_rng(seed)
    scene = make_scene(int(rng.integers(1000)))
    q0 = scene.world.q_home
    q = q0 + rng.normal(scale=0.3, size=6)
    qs = q0 + rng.uniform(-spread, spread, 6)
    ops = scene.ops(q)
    A, As = scene.points(q), scene.points(qs)
    p = partition_reference(
        A, As, face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2, positive_angles=True
    )
    return scene, p, ops, rng, (A, As)


def _outcome(f, *args, **kw):
    """f's result, or the type and message of the error it raised."""
    try:
        return f(*args, **kw)
    except (ControlError, np.linalg.LinAlgError, ValueError, ZeroDivisionError) as e:
        return (type(e), str(e))


def assert_same_outcome(k, r):
    if isinstance(r, tuple) and isinstance(r[0], type):
        assert k == r
    else:
        close(k, r)


@SETTINGS
@given(seed=seeds)
def test_fused_rotation_equals_the_reference(seed):
    scene, p, ops, rng, _ = _task(seed)
    if not p.ok:
        return
    variants = [ops]
    dup = ops.copy()
    dup[5] = dup[3]  # two joints alike: rank deficient, numpy's minimum-norm lstsq
    variants.append(dup)
    for o in variants:
        qk, Hk, tk = direct.fused_rotation(p, o)
        qr, Hr, tr = direct.fused_rotation_reference(p, o)
        assert abs(tk - tr) <= RTOL * max(1.0, tr)
        close(Hk, Hr, rtol=1e-9 / max(abs(np.sin(0.5 * tr)), 1e-3))
        close(qk, qr, rtol=1e-8 if o is dup else RTOL)


def test_fused_rotation_of_zero_angles_equals_the_reference():
    _, p, ops, _, _ = _task(5)
    from dataclasses import replace

    for tr, tp in ((0.0, 0.0), (0.0, -0.7), (0.4, 0.0), (-0.4, 0.0)):
        q = replace(p, theta_r=tr, theta_p=tp)
        for k, r in zip(direct.fused_rotation(q, ops), direct.fused_rotation_reference(q, ops)):
            close(k, r)


@SETTINGS
@given(seed=seeds, margin=st.sampled_from([0.0, 0.2, 0.6, 0.9]), given_thr=st.booleans())
def test_guard_equals_the_reference(seed, margin, given_thr):
    scene, p, ops, rng, _ = _task(seed)
    if not p.ok:
        return
    centres = (scene.O1, scene.O2)
    q_s, _, ts = direct.fused_rotation_reference(p, ops)
    Hs = (q_s @ ops.reshape(6, 16)).reshape(4, 4)
    thr = direct.visibility_thresholds_reference(p, centres) if given_thr else None
    gk = direct.guard_fused_rotation(p, Hs, ts, centres, thresholds=thr, margin=margin)
    gr = direct.guard_fused_rotation_reference(p, Hs, ts, centres, thresholds=thr, margin=margin)
    assert gk.branch == gr.branch
    close(
        [gk.fused.theta_s0, gk.fused.theta_s0_translated],
        [gr.fused.theta_s0, gr.fused.theta_s0_translated],
    )
    close(gk.fused.levels, gr.fused.levels)


def _laws(p, ops, rng):
    """(name, kernel call, reference call) of the direct laws on partition p."""
    q_s, _, ts = direct.fused_rotation_reference(p, ops)
    ref2 = Reference(rng.normal(size=2), rng.normal(size=2))
    ref3 = Reference(rng.normal(size=3), rng.normal(size=3))
    limit = float(rng.uniform(0.01, 2.0))
    for branch in FusedBranch:
        for reference in (None, ref2 if branch == FusedBranch.FUSED else ref3):
            for kw in (dict(), dict(max_joint_speed=limit)):
                for fused in (None, (q_s, ts)) if branch == FusedBranch.FUSED else (None,):
                    args = (p, [0.5, 0.8], ops)
                    kw2 = dict(kw, reference=reference, fused=fused, branch=branch)
                    yield (direct.direct_two, direct.direct_two_reference, args, kw2)
    for reference in (None, ref3):
        for kw in (dict(), dict(max_joint_speed=limit)):
            args = (p, np.array([0.5, 0.3, 0.8]))
            yield (
                direct.direct_three,
                direct.direct_three_reference,
                args,
                dict(kw, reference=reference),
            )


@SETTINGS
@given(seed=seeds)
def test_direct_laws_equal_the_reference_on_every_branch(seed):
    _, p, ops, rng, _ = _task(seed)
    if not p.ok:
        return
    for kernel, reference, args, kw in _laws(p, ops, rng):
        assert_same_outcome(_outcome(kernel, *args, **kw), _outcome(reference, *args, **kw))


def test_direct_laws_fail_as_the_reference():
    """A partition that is not ok, wrong gains, a reference of the wrong size, non-finite
    values: the same ControlError (or numpy's error) from both."""
    from dataclasses import replace

    _, p, ops, rng, _ = _task(7)
    assert p.ok
    q_s, _, ts = direct.fused_rotation_reference(p, ops)
    bad = replace(p, status="singular")
    nan = replace(p, tau=np.nan)
    cases = [
        (direct.direct_two, direct.direct_two_reference, (bad, [0.5, 0.5], ops), {}),
        (direct.direct_two, direct.direct_two_reference, (nan, [0.5, 0.5], ops), {}),
        (direct.direct_two, direct.direct_two_reference, (p, [0.5, 0.5, 0.5], ops), {}),
        (direct.direct_two, direct.direct_two_reference, (p, [0.5], ops), dict(branch=1)),
        (
            direct.direct_two,
            direct.direct_two_reference,
            (p, [0.5, 0.5], ops),
            dict(reference=Reference(np.zeros(3), np.zeros(3))),
        ),  # fmt: skip
        (
            direct.direct_two,
            direct.direct_two_reference,
            (p, [0.5, 0.5], ops),
            dict(fused=(q_s * np.nan, ts)),
        ),  # fmt: skip
        (direct.direct_two, direct.direct_two_reference, (p, [np.inf, 0.5], ops), {}),
        (direct.direct_three, direct.direct_three_reference, (bad, [0.5, 0.5, 0.5]), {}),
        (direct.direct_three, direct.direct_three_reference, (p, [0.5, 0.5]), {}),
        (
            direct.direct_three,
            direct.direct_three_reference,
            (p, [0.5, 0.5, 0.5]),
            dict(reference=Reference(np.full(3, np.nan), np.zeros(3))),
        ),  # fmt: skip
    ]
    for kernel, reference, args, kw in cases:
        r = _outcome(reference, *args, **kw)
        assert isinstance(r, tuple) and isinstance(r[0], type), (args[1:], kw)
        assert _outcome(kernel, *args, **kw) == r


@SETTINGS
@given(
    seed=seeds,
    centre=st.sampled_from([None, 4]),
    margin=st.sampled_from([None, 0.2, 0.8]),
    spread=st.sampled_from([0.05, 0.8]),
)
def test_fused_partition_equals_the_functions_one_after_the_other(seed, centre, margin, spread):
    scene, _, ops, rng, (A, As) = _task(seed, spread)
    ai = plane_at_infinity(ops)
    kw = dict(
        face=FACE,
        ops_q=ops,
        P1=scene.P1,
        P2=scene.P2,
        optical_centres=(scene.O1, scene.O2),
        centre=centre,
        a_inf=ai,
        target=face_side(As, FACE, ai, centre),
        positive_angles=True,
        guard_margin=margin,
    )
    k = direct.fused_partition(A, As, **kw)
    r = direct.fused_partition_reference(A, As, **kw)
    # The reference on inputs perturbed by 1e-12: its conditioning (tests/projective/test_kernels).
    Ap, Asp, kw["ops_q"] = perturbed(rng, A, As, ops)
    kw["target"] = face_side(Asp, FACE, ai, centre)
    rp = direct.fused_partition_reference(Ap, Asp, **kw)
    assume(same_statuses(r[0], rp[0]))
    assert_same_partition(k[0], r[0], rp[0])
    if not r[0].ok:
        assert k[1:] == r[1:] == (None, None, 0.0, None, None)
        return
    close(k[1], r[1], spread=deviation(rp[1], r[1]))
    close(k[2], r[2], spread=deviation(rp[2], r[2]))
    assert abs(k[3] - r[3]) <= RTOL * max(1.0, r[3]) + 10.0 * abs(rp[3] - r[3])
    for f in ("tau0", "tau0_hinged", "theta0_minus", "theta0_plus", "theta0_minus_translated"):
        kf, rf = getattr(k[4], f), getattr(r[4], f)
        close(kf, rf, spread=deviation(getattr(rp[4], f), rf))
    assert k[4].reference_signs == r[4].reference_signs
    if margin is None:
        assert k[5] is r[5] is None
    else:
        assume(rp[5].branch == r[5].branch)
        assert k[5].branch == r[5].branch
        close(
            k[5].fused.levels,
            r[5].fused.levels,
            spread=deviation(rp[5].fused.levels, r[5].fused.levels),
        )
        th = lambda g: [g.fused.theta_s0, g.fused.theta_s0_translated]  # noqa: E731
        close(th(k[5]), th(r[5]), spread=deviation(th(rp[5]), th(r[5])))


@SETTINGS
@given(seed=seeds, margin=st.sampled_from([None, 0.2]), centre=st.sampled_from([None, 4]))
def test_bound_fused_partition_equals_fused_partition(seed, margin, centre):
    """FusedPartition (the generator's call, constants bound once) is fused_partition."""
    scene, _, ops, _, (A, As) = _task(seed)
    ai = plane_at_infinity(ops)
    const = dict(P1=scene.P1, P2=scene.P2, optical_centres=(scene.O1, scene.O2), a_inf=ai,
                 centre=centre, guard_margin=margin)  # fmt: skip
    target = face_side(As, FACE, ai, centre)
    face = np.asarray(FACE, dtype=np.int64)
    k = direct.FusedPartition(**const)(np.ascontiguousarray(A), As, face, ops, target)
    r = direct.fused_partition(
        A, As, face=FACE, ops_q=ops, target=target, positive_angles=True, **const
    )
    assert_same_partition(k[0], r[0])
    for a, b in zip(k[1:4], r[1:4]):
        assert (a is None and b is None) or np.array_equal(a, b)
    assert k[4] == r[4] and k[5] == r[5]


def _inputs_task(seed):
    """The generator's inputs for a random task: markers with NaN, unseen and moved ones."""
    rng = np.random.default_rng(seed)
    scene = make_scene(int(rng.integers(1000)))
    q0 = scene.world.q_home
    q = q0 + rng.normal(scale=0.3, size=6)
    kin = ProjectiveKinematics(scene.ops(q0), q0)
    X = scene.world.marker_points(q)
    X[:, rng.random(8) < 0.2] += rng.normal(scale=0.03, size=(3, 1))  # moved off the model
    A = scene.from_euclid(X)
    A[:, rng.random(8) < 0.1] = np.nan  # NaN columns (used or not)
    valid, valid_t = rng.random(8) > 0.15, rng.random(8) > 0.1
    on_face = np.zeros(8, bool)
    on_face[FACE] = True
    if rng.random() < 0.1:
        q[int(rng.integers(6))] = np.nan
    kw = dict(P1=scene.P1, P2=scene.P2, M_home=scene.points(q0), on_face=on_face)
    return kin, A, valid, valid_t, q, kw


@SETTINGS
@given(seed=seeds, gate=st.sampled_from([None, 1.0, 400.0]), centre=st.sampled_from([-1, 4, 7]))
def test_generator_inputs_equal_the_reference(seed, gate, centre):
    kin, A, valid, valid_t, q, kw = _inputs_task(seed)
    k = direct.generator_inputs(kin, A, valid, valid_t, q, gate2=gate, centre=centre, **kw)
    r = direct.generator_inputs_reference(kin, A, valid, valid_t, q, gate2=gate, centre=centre,
                                          **kw)  # fmt: skip
    assert k[0] == r[0]
    np.testing.assert_array_equal(k[1], r[1])  # A, as a C-contiguous array
    assert k[1].flags.c_contiguous
    if r[0] == direct.INPUTS_NAN:
        assert k[2] is k[3] is r[2] is r[3] is None
        return
    close(k[2], r[2])
    close(k[3], r[3])
    np.testing.assert_array_equal(k[4], r[4])  # use
    np.testing.assert_array_equal(k[5], r[5])  # face
    assert k[5].dtype == np.int64


@SETTINGS
@given(seed=seeds, gate=st.sampled_from([None, 400.0]), centre=st.sampled_from([-1, 4]))
def test_bound_generator_inputs_equal_generator_inputs(seed, gate, centre):
    """GeneratorInputs (the generator's call, constants bound once) is generator_inputs."""
    kin, A, valid, valid_t, q, kw = _inputs_task(seed)
    k = direct.GeneratorInputs(kin, gate2=gate, centre=centre, **kw)(A, valid, valid_t, q)
    r = direct.generator_inputs(kin, A, valid, valid_t, q, gate2=gate, centre=centre, **kw)
    assert k[0] == r[0]
    for a, b in zip(k[1:], r[1:]):
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)  # (NaN where NaN)


def test_generator_inputs_codes():
    """Each code from a case built for it, on both paths (not just kernel == reference)."""
    kin, _, _, _, _, kw = _inputs_task(3)
    scene = make_scene(int(np.random.default_rng(3).integers(1000)))  # _inputs_task's scene
    A = kw["M_home"]  # the markers at home, as the model predicts them: the gate keeps them all
    ones = np.ones(8, bool)
    for f in (direct.generator_inputs, direct.generator_inputs_reference):
        q = kin.q_home.copy()
        assert f(kin, A, ones, ones, q, gate2=1.0, **kw)[0] == direct.INPUTS_OK
        assert list(f(kin, A, ones, ones, q, gate2=1.0, **kw)[5]) == list(FACE)
        An = A.copy()
        An[2, 5] = np.nan
        assert f(kin, An, ones, ones, q, gate2=1.0, **kw)[0] == direct.INPUTS_NAN
        unseen = ones.copy()
        unseen[5] = False  # the NaN marker unused: fine
        assert f(kin, An, unseen, ones, q, gate2=1.0, **kw)[0] == direct.INPUTS_OK
        assert f(kin, A, ones, ones, q + np.nan, gate2=1.0, **kw)[0] == direct.INPUTS_NAN
        few = np.zeros(8, bool)
        few[FACE[:2]] = True
        assert f(kin, A, few, ones, q, gate2=1.0, **kw)[0] == direct.INPUTS_MISSING
        no_centre = ones.copy()
        no_centre[7] = False
        assert f(kin, A, ones, no_centre, q, gate2=None, centre=7, **kw)[0] == 2
        # A marker 50 px off its prediction: dropped by a 10 px gate, kept without the gate.
        X = scene.world.marker_points(kin.q_home)
        X[:, FACE[0]] += [0.05, 0.0, 0.0]
        Am = scene.from_euclid(X)
        use = f(kin, Am, ones, ones, q, gate2=100.0, **kw)[4]
        assert not use[FACE[0]] and use.sum() == 7
        assert f(kin, Am, ones, ones, q, gate2=None, **kw)[4].all()


def test_fused_partition_of_a_singular_task_stops_at_the_partition():
    scene = make_scene()
    q = scene.world.q_home.copy()
    q[4] = 0.0
    ops = scene.ops(q)
    kw = dict(face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2, optical_centres=(scene.O1,))
    A, As = scene.points(q), scene.points(scene.world.q_home + 0.2)
    k = direct.fused_partition(A, As, guard_margin=0.2, **kw)
    r = direct.fused_partition_reference(A, As, guard_margin=0.2, **kw)
    assert r[0].status == "singular"
    assert_same_partition(k[0], r[0])
    assert k[1:] == r[1:]


shapes = st.sampled_from([(16, 6), (8, 6), (6, 6), (4, 6), (12, 3), (1, 6), (6, 1)])


@SETTINGS
@given(
    seed=seeds,
    shape=shapes,
    rank=st.sampled_from([None, 1, 3]),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
)
def test_pinv_solve_equals_numpy(seed, shape, rank, scale):
    rng = np.random.default_rng(seed)
    m, n = shape
    J = scale * rng.normal(size=shape)
    if rank is not None and rank < min(shape):
        J = scale * rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
    e = rng.normal(size=m)
    x, x_ref = classical.pinv_solve(J, e), classical.pinv_solve_reference(J, e)
    # The solution is determined to eps * cond(J) on the kept singular values.
    s = np.linalg.svd(J, compute_uv=False)
    kept = s[s > classical.RCOND * s[0]]
    close(x, x_ref, rtol=max(RTOL, 1e-14 * kept[0] / kept[-1]))
    close(
        classical.stacked_pinv_law(J, e, 0.7),
        -0.7 * x_ref,
        rtol=max(RTOL, 1e-14 * kept[0] / kept[-1]),
    )


def test_pinv_solve_of_degenerate_matrices_equals_numpy():
    rng = np.random.default_rng(1)
    cases = [np.zeros((8, 6)), np.zeros((0, 6)), np.ones((8, 6)), np.eye(6)[:, [0, 0, 1, 2, 3, 4]]]
    for J in cases:
        e = rng.normal(size=J.shape[0])
        close(classical.pinv_solve(J, e), classical.pinv_solve_reference(J, e))
    J = rng.normal(size=(8, 6))
    J[2, 3] = np.nan
    e = rng.normal(size=8)
    assert _outcome(classical.pinv_solve, J, e) == _outcome(classical.pinv_solve_reference, J, e)


@SETTINGS
@given(seed=seeds)
def test_image_gap_equals_the_reference(seed):
    """The finishing stage's image gap: random tasks, random markers used."""
    scene, p, ops, rng, (A, As) = _task(seed)
    use = rng.random(A.shape[1]) < 0.7
    A = A.copy()
    A[:, ~use & (rng.random(A.shape[1]) < 0.5)] = np.nan  # not used: never read
    gap = finish.image_gap_px(scene.P1, scene.P2, A, As, use)
    ref = finish.image_gap_px_reference(scene.P1, scene.P2, A, As, use)
    close(gap, ref)
    assert type(gap) is type(ref) is float


def test_image_gap_of_degenerate_input_equals_the_reference():
    """No marker used, a NaN or an inf point used, a point at infinity, lists, and shapes the
    kernel cannot take: the same value or the same error."""
    scene, p, ops, rng, (A, As) = _task(3)
    P1, P2 = scene.P1, scene.P2
    use = np.ones(A.shape[1], bool)
    nan, inf, far = A.copy(), A.copy(), A.copy()
    nan[1, 2] = np.nan
    inf[0, 4] = np.inf
    far[3, 1] = 0.0
    cases = [
        (P1, P2, A, As, np.zeros_like(use)),
        (P1, P2, nan, As, use),
        (P1, P2, inf, As, use),
        (P1, P2, far, As, use),
        (P1, P2, A, As, np.arange(A.shape[1]) == 3),
        (P1.tolist(), P2, A, As, use.tolist()),
        (P1, P2, A[:, :5], As, use),
        (P1[:2], P2, A, As, use),
    ]
    for args in cases:
        outcomes = []
        for f in (finish.image_gap_px, finish.image_gap_px_reference):
            try:
                with np.errstate(invalid="ignore"):  # the reference's NaN
                    outcomes.append(f(*args))
            except Exception as e:  # noqa: BLE001  (the same exception type is what is checked)
                outcomes.append(type(e))
        if isinstance(outcomes[1], type):
            assert outcomes[0] is outcomes[1]
        else:
            close(*outcomes)


def test_warm_up_runs_every_kernel():
    """warm_up compiles (or loads) every kernel the public functions dispatch to: its task's
    partition is ok, so the stages after it (fusion, thresholds, guard, the laws) run too."""
    from projservo_drake.control import _kernels as control_kernels
    from projservo_drake.control.kernels_warm_up import warm_up
    from projservo_drake.projective import _kernels as projective_kernels

    warm_up()
    kernels = {
        f"{m.__name__}.{name}": getattr(m, name)
        for m in (projective_kernels, control_kernels)
        for name in dir(m)
        if not name.startswith("_") and hasattr(getattr(m, name), "signatures")
    }
    # face_side: compiled but called by nothing (partition.face_side is the Python loop).
    kernels.pop("projservo_drake.projective._kernels.face_side")
    assert len(kernels) >= 15
    assert [name for name, k in kernels.items() if not k.signatures] == []


def _truth_case(seed):
    """A monitor sample's arguments: random pose, markers, pixels with NaN/inf/outside ones."""
    from scipy.spatial.transform import Rotation

    from projservo_drake.control.monitor_math import TruthConstants

    rng = np.random.default_rng(seed)
    N, n = int(rng.integers(3, 10)), 6
    X_WT = np.eye(4)
    X_WT[:3, :3] = Rotation.random(random_state=rng.integers(2**31)).as_matrix()
    X_WT[:3, 3] = rng.normal(size=3)
    p = rng.normal(size=(3, N))
    uv = rng.uniform(-50, 700, size=(2, 2, N))
    depth = rng.normal(1.0, 1.0, size=(2, N))
    for a, bad in ((uv, (np.nan, np.inf, -np.inf)), (depth, (np.nan,))):
        mask = rng.random(a.shape) < 0.1
        a[mask] = rng.choice(bad, size=mask.sum())
    cmd = rng.normal(size=n)
    if rng.random() < 0.3:
        cmd[int(rng.integers(n))] = rng.choice([np.nan, np.inf, -np.inf])
    X_TF = np.eye(4)
    X_TF[:3, 3] = rng.normal(scale=0.05, size=3)
    c0 = rng.normal(size=3)
    c1 = c0 if rng.random() < 0.2 else rng.normal(size=3)  # a zero-length segment too
    const = TruthConstants(
        goal_p=rng.normal(size=(3, N)), goal_px=rng.uniform(0, 640, (2, 2, N)), X_TF=X_TF,
        p_WC=rng.normal(size=(2, 3)) + [0, 0, 3], bounds=np.array([[[639.0], [479.0]]] * 2),
        c0=c0, c1=c1,
    )  # fmt: skip
    for a in (p, uv, depth):
        a.flags.writeable = False  # as rig.MarkerProjection gives them
    return X_WT, p, uv, depth, rng.normal(size=2 * n), cmd, rng.normal(size=2), const


@SETTINGS
@given(seed=seeds)
def test_truth_sample_equals_the_reference(seed):
    from projservo_drake.control import monitor_math

    args = _truth_case(seed)
    k = monitor_math.truth_sample(*args)
    r = monitor_math.truth_sample_reference(*args)
    assert k.shape == r.shape
    np.testing.assert_allclose(k, r, rtol=1e-12, atol=1e-12)


def test_truth_sample_fields_by_hand():
    """The sample's fields on a case computed by hand (not by the code under test)."""
    from projservo_drake.control import monitor_math
    from projservo_drake.systems.monitor import MonitorLayout

    N = 2
    X_WT = np.eye(4)
    X_WT[:3, 3] = [0.0, 0.0, 1.0]  # the tool 1 m up; the face frame is the tool's
    p = np.array([[0.0, 0.1], [0.0, 0.0], [1.0, 1.0]])
    uv = np.array([[[100.0, np.nan], [200.0, 5.0]], [[700.0, 10.0], [20.0, 30.0]]])
    depth = np.array([[1.0, 1.0], [1.0, -1.0]])
    const = monitor_math.TruthConstants(
        goal_p=np.array([[0.0, 0.1], [0.0, 0.0], [1.3, 1.0]]),
        goal_px=np.array([[[103.0, 0.0], [204.0, 5.0]], [[700.0, 10.0], [20.0, 30.0]]]),
        X_TF=np.eye(4), p_WC=np.array([[0.0, 0.0, 3.0], [3.0, 0.0, 1.0]]),
        bounds=np.array([[[639.0], [479.0]]] * 2), c0=np.array([1.0, 0.0, 1.0]),
        c1=np.array([1.0, 0.0, 2.0]),
    )  # fmt: skip
    cmd = np.array([0.1, np.nan, 0.0, 0.0, 0.0, 0.0])
    state = np.arange(12.0) - 6.0
    for f in (monitor_math.truth_sample, monitor_math.truth_sample_reference):
        y = MonitorLayout(N, 6).split(
            f(X_WT, p, uv, depth, state, cmd, np.array([3.0, 7.5]), const)
        )
        np.testing.assert_allclose(y["marker_error_m"], [0.3, 0.0], atol=1e-15)
        np.testing.assert_allclose(y["image_error_px"], [5.0, 1e6, 0.0, 0.0])
        # Camera 1 straight above the face (cos 1), camera 2 level with it (cos 0).
        np.testing.assert_allclose(y["visibility_cosine"], [1.0, 0.0], atol=1e-15)
        # Camera 1: the NaN pixel is out; camera 2: u = 700 > 639 and a depth < 0.
        np.testing.assert_array_equal(y["out_of_image"], [1, 2])
        assert y["nan_command"][0] == 1.0
        np.testing.assert_array_equal(y["command"], [0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
        np.testing.assert_array_equal(y["q"], state[:6])
        np.testing.assert_array_equal(y["joint_speed"], np.abs(state[6:]))
        np.testing.assert_array_equal(y["centre"], [0.0, 0.0, 1.0])
        np.testing.assert_array_equal(y["tool_rotation"], np.eye(3).ravel())
        assert y["centre_deviation_m"][0] == pytest.approx(1.0)  # to the segment's end c0
        assert y["true_px"][1] == -1e6 and y["true_px"][0] == 100.0
        np.testing.assert_array_equal(y["controller_status"], [3.0])
        np.testing.assert_array_equal(y["controller_step_us"], [7.5])
