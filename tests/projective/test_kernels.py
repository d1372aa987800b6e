"""Every compiled kernel of projective/ against its numpy reference (projective/_kernels.py).

Same results and statuses on random tasks (hypothesis draws the seeds: projective frame,
configurations, targets, noise) and on the degenerate ones the references single out. Results
agree to relative 1e-9 (``close``: each entry within 1e-9 of itself or of the array's largest
entry). Where a random task is ill-conditioned (a long translation whose τ is the ratio of two
small numbers, a fused rotation's coordinates), rounding in another order moves the result by
more: there the tolerance adds the reference's own change when its inputs are perturbed by
1e-12 relative (its conditioning, measured), and a task whose statuses change under that
perturbation sits on a threshold and is discarded. Two quantities are not determined finely by
either computation, and the test says why where it loosens: singular values near 0 of a
mechanism's Jacobian come from the square root of an eigenvalue of its Gram matrix, which both
compute to ``eps * s_1²``, so they agree to ``~1e-8 s_1`` only; the kernel vector of a mechanism
that is not ok has no sign.
"""

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from projservo_drake.projective import _jit, kinematics, lie, stereo, visibility
from projservo_drake.projective.kinematics import ProjectiveKinematics
from projservo_drake.projective.partition import (
    face_side,
    partition,
    partition_reference,
    plane_at_infinity,
)
from projservo_drake.projective.stereo import ProjectiveError
from projservo_drake.projective.structure_fit import MarkerStructure, se3_exp
from tests.projective import synthetic as syn
from tests.projective import test_structure_fit as sf
from tests.projective.test_fast_paths import _unit_operators
from tests.projective.test_partition import FACE, _normal, make_scene, rigid

pytestmark = pytest.mark.skipif(not _jit.ENABLED, reason="PROJSERVO_JIT=0: no kernel to compare")

# database=None: no .hypothesis/ directory written into the repository.
SETTINGS = settings(max_examples=40, deadline=None, database=None)
seeds = st.integers(0, 2**32 - 1)
RTOL = 1e-9


def close(kernel, reference, rtol=RTOL, spread=0.0):
    """Same shape; every entry within rtol of itself or of the largest entry, plus ``spread``
    (the reference's change under a 1e-12 relative perturbation of its inputs); NaN, inf equal."""
    k, r = np.asarray(kernel, float), np.asarray(reference, float)
    assert k.shape == r.shape
    finite = np.abs(r[np.isfinite(r)])
    scale = finite.max() if finite.size else 0.0
    tol = rtol * (np.abs(r) + scale) + 10.0 * np.asarray(spread, float)
    with np.errstate(invalid="ignore"):  # inf - inf
        same = (k == r) | (np.isnan(k) & np.isnan(r)) | (np.abs(k - r) <= tol)
    assert same.all(), (
        f"kernel {k[~same]} reference {r[~same]} tolerance {np.broadcast_to(tol, r.shape)[~same]}"
    )


def deviation(perturbed, reference):
    """|perturbed - reference| entry by entry (0 where either is not finite)."""
    if perturbed is None:
        return 0.0
    with np.errstate(invalid="ignore"):  # inf - inf
        d = np.abs(np.asarray(perturbed, float) - np.asarray(reference, float))
    return np.where(np.isfinite(d), d, 0.0)


def perturbed(rng, *arrays, rel=1e-12):
    """The arrays, each entry multiplied by 1 + rel N(0, 1)."""
    return [x * (1.0 + rel * rng.standard_normal(np.shape(x))) for x in arrays]


def same_statuses(a, b) -> bool:
    mechs = ("translation", "hinge", "planar")
    return (a.status, a.degenerate, *(getattr(a, m).status for m in mechs)) == (
        b.status,
        b.degenerate,
        *(getattr(b, m).status for m in mechs),
    )


def assert_same_mechanism(mk, mr, mp=None):
    assert (mk.kind, mk.status) == (mr.kind, mr.status)
    g = (lambda f: getattr(mp, f)) if mp is not None else (lambda f: None)
    close(mk.q_hat, mr.q_hat, spread=deviation(g("q_hat"), mr.q_hat))
    close(mk.H_hat, mr.H_hat, spread=deviation(g("H_hat"), mr.H_hat))
    s = mr.singular_values
    assert mk.singular_values.shape == s.shape
    if s.size:
        # Square roots of eigenvalues of the Gram matrix: near 0 they are sqrt(eps) s_1.
        np.testing.assert_allclose(mk.singular_values, s, rtol=RTOL, atol=1e-7 * s[0])
    assert mk.basis.shape == mr.basis.shape
    if mr.status == "ok" or not mr.basis.size:
        close(mk.basis, mr.basis, spread=deviation(g("basis"), mr.basis))
    else:  # the kernel vector of a mechanism that is not ok: no sign
        sign = np.sign(np.vdot(mk.basis, mr.basis)) or 1.0
        # (a nearly singular mechanism's kernel vector is as sensitive as its Gram is ill
        # conditioned: allow the reference's own change under the perturbation, aligned)
        bp = None if mp is None or mp.basis.shape != mr.basis.shape else mp.basis
        if bp is not None:
            bp = (np.sign(np.vdot(bp, mr.basis)) or 1.0) * bp
        close(sign * mk.basis, mr.basis, rtol=1e-7, spread=deviation(bp, mr.basis))


def assert_same_partition(pk, pr, pp=None):
    """pk (kernel) equals pr (reference); pp: the reference on perturbed inputs, or None."""
    assert pk.status == pr.status
    assert pk.degenerate == pr.degenerate
    for name in ("tau", "theta_r", "theta_p"):
        a, b = getattr(pk, name), getattr(pr, name)
        d = 0.0 if pp is None else 10.0 * abs(getattr(pp, name) - b)
        assert abs(a - b) <= RTOL * max(1.0, abs(b)) + d, (name, a, b)
    for name in ("translation", "hinge", "planar"):
        mp = None if pp is None else getattr(pp, name)
        assert_same_mechanism(getattr(pk, name), getattr(pr, name), mp)
    for name in ("centre", "centre_target", "face_plane", "target_plane", "translated_plane"):
        r = getattr(pr, name)
        close(getattr(pk, name), r, spread=deviation(None if pp is None else getattr(pp, name), r))


def both_partitions(scene, A, As, q, **kw):
    """(kernel, reference) partitions of A -> As at q (operators of the scene's frame)."""
    ops = scene.ops(q)
    args = dict(face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2, **kw)
    return partition(A, As, **args), partition_reference(A, As, **args)


# --- triangulation ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rig():
    world = syn.make_world()
    rng = np.random.default_rng(3)
    qs = syn.configurations_around_home(world, 30, 0.25, rng)
    return world, stereo.build_stereo(*syn.identification_pixels(world, qs, 0.5, rng))


@SETTINGS
@given(seed=seeds, noise=st.sampled_from([0.0, 0.02, 0.5, 2.0, 20.0]))
def test_triangulation_equals_opencv(rig, seed, noise):
    world, st_ = rig
    rng = np.random.default_rng(seed)
    q = syn.configurations_around_home(world, 1, 0.4, rng)[0]
    m1, m2 = world.pixels_of(world.marker_points(q), noise, rng)
    M, res = stereo.triangulate_linear(st_.P1, st_.P2, m1, m2)
    M_ref, res_ref = stereo.triangulate_linear_reference(st_.P1, st_.P2, m1, m2)
    close(M, M_ref)
    np.testing.assert_allclose(res, res_ref, rtol=RTOL, atol=1e-9)


@SETTINGS
@given(seed=seeds)
def test_reconstruction_equals_the_reference_with_missing_and_wrong_markers(rig, seed):
    world, st_ = rig
    rng = np.random.default_rng(seed)
    q = syn.configurations_around_home(world, 1, 0.4, rng)[0]
    m1, m2 = world.pixels_of(world.marker_points(q), 0.5, rng)
    valid = rng.random(8) > 0.2
    m1[:, rng.random(8) < 0.15] = np.nan  # lost in one image
    k = int(rng.integers(8))
    valid[k] = True
    m1[:, [k]], m2[:, [k]] = world.pixels_of(world.marker_points(q)[:, [k]])
    line = st_.F @ np.append(m1[:, k], 1.0)  # an outlier: 40 px off its epipolar line
    m2[:, k] += 40.0 * line[:2] / np.linalg.norm(line[:2])
    for max_px in (3.0, 1e9):
        out = stereo.reconstruct_points(st_.P1, st_.P2, m1, m2, valid, 1.25, max_px)
        ref = stereo.reconstruct_points_reference(st_.P1, st_.P2, m1, m2, valid, 1.25, max_px)
        np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
        np.testing.assert_array_equal(out[32:], ref[32:])  # valid flags and t_capture
        close(out, ref)
    assert not stereo.reconstruct_points(st_.P1, st_.P2, m1, m2, valid, 0.0, 3.0)[32 + k]


def test_reconstruction_of_nothing_and_of_non_finite_pixels():
    sc = make_scene()
    m1, m2 = sc.world.pixels(sc.world.q_home)
    m1[:, 2] = np.inf
    for valid in (np.zeros(8, bool), np.ones(8, bool)):
        out = stereo.reconstruct_points(sc.P1, sc.P2, m1, m2, valid, -1.0, 3.0)
        ref = stereo.reconstruct_points_reference(sc.P1, sc.P2, m1, m2, valid, -1.0, 3.0)
        close(out, ref)
    empty = np.zeros((2, 0))
    close(
        stereo.reconstruct_points(sc.P1, sc.P2, empty, empty, np.zeros(0, bool), 0.5, 3.0),
        stereo.reconstruct_points_reference(sc.P1, sc.P2, empty, empty, np.zeros(0, bool), 0.5, 3),
    )


# --- kinematics ---------------------------------------------------------------------------


@SETTINGS
@given(seed=seeds, prismatic=st.sampled_from([(), (2,), (0, 5)]), n=st.sampled_from([6, 7]))
def test_forward_and_operators_equal_the_reference(seed, prismatic, n):
    rng = np.random.default_rng(seed)
    pr = np.zeros(n, bool)
    pr[list(prismatic)] = True
    kin = ProjectiveKinematics(_unit_operators(rng, pr), rng.standard_normal(n), pr)
    q = kin.q_home + rng.uniform(-np.pi, np.pi, n)
    H, ops = kin.forward_and_operators(q)
    H_ref, ops_ref = kin.forward_and_operators_reference(q)
    close(H, H_ref)
    close(ops, ops_ref)


@SETTINGS
@given(seed=seeds)
def test_jacobians_and_stacked_image_rows_equal_the_reference(seed):
    rng = np.random.default_rng(seed)
    sc = make_scene(int(rng.integers(1000)))
    q = syn.configurations_around_home(sc.world, 1, 0.4, rng)[0]
    kin = ProjectiveKinematics(sc.ops(sc.world.q_home), sc.world.q_home)
    H_bar, ops = kin.forward_and_operators(q)
    M_home = sc.points(sc.world.q_home)
    M = H_bar @ M_home
    J = kinematics.point_jacobians(ops, M)
    close(J, kinematics.point_jacobians_reference(ops, M))
    for P in (sc.P1, sc.P2):
        close(kinematics.image_jacobians(P, M, J), kinematics.image_jacobians_reference(P, M, J))
    m1, m2 = sc.world.pixels_of(sc.world.marker_points(q), 0.5, rng)
    g1, g2 = sc.world.pixels(sc.world.q_home)
    use1, use2 = rng.random(8) > 0.3, rng.random(8) > 0.3
    if rng.random() < 0.2:
        use2[:] = False  # one camera sees nothing
    args = (H_bar, ops, M_home, sc.P1, sc.P2, m1, m2, g1, g2, use1, use2)
    J, e, k1 = kinematics.stereo_image_rows(*args)
    J_ref, e_ref, k1_ref = kinematics.stereo_image_rows_reference(*args)
    assert k1 == k1_ref == 2 * use1.sum()
    close(J, J_ref)
    close(e, e_ref)


@SETTINGS
@given(seed=seeds, gate=st.sampled_from([0.5, 25.0]))
def test_prediction_gate_equals_the_reference(seed, gate):
    rng = np.random.default_rng(seed)
    sc = make_scene()
    q = syn.configurations_around_home(sc.world, 1, 0.3, rng)[0]
    kin = ProjectiveKinematics(sc.ops(sc.world.q_home), sc.world.q_home)
    H_bar, _ = kin.forward_and_operators(q)
    M_home = sc.points(sc.world.q_home)
    X = sc.world.marker_points(q)
    X[:, rng.random(8) < 0.3] += rng.normal(scale=0.02, size=(3, 1))  # moved off the model
    A = sc.from_euclid(X)
    A[:, rng.random(8) < 0.1] = np.nan
    use = rng.random(8) > 0.2
    out = kinematics.prediction_gate(sc.P1, sc.P2, A, H_bar, M_home, use, gate**2)
    ref = kinematics.prediction_gate_reference(sc.P1, sc.P2, A, H_bar, M_home, use, gate**2)
    np.testing.assert_array_equal(out, ref)
    assert not (out & ~use).any()


# --- the partition ------------------------------------------------------------------------


@SETTINGS
@given(
    seed=seeds,
    spread=st.sampled_from([0.1, 0.4, 0.8]),
    noise=st.sampled_from([0.0, 0.5, 2.0]),
    centre=st.sampled_from([None, 4]),
    positive=st.booleans(),
    prepared=st.booleans(),
)
# a nearly singular mechanism whose kernel vector differs by 6e-7 relative between the two
# eigen-solvers (found by a non-derandomized run: within the reference's own sensitivity)
@example(seed=26376, spread=0.4, noise=0.5, centre=None, positive=False, prepared=False)
def test_partition_equals_the_reference_on_random_tasks(
    seed, spread, noise, centre, positive, prepared
):
    rng = np.random.default_rng(seed)
    scene = make_scene(int(rng.integers(1000)))
    q0 = scene.world.q_home
    q = q0 + rng.normal(scale=0.3, size=6)
    qs = q0 + rng.uniform(-spread, spread, 6)
    X, Xs = scene.world.marker_points(q), scene.world.marker_points(qs)
    if noise:
        A, As = scene.noisy_points(X, noise, rng), scene.noisy_points(Xs, noise, rng)
    else:
        A, As = scene.points(q), scene.points(qs)
    ops = scene.ops(q)
    kw = dict(face=FACE, P1=scene.P1, P2=scene.P2, centre=centre, positive_angles=positive)
    if prepared:  # as the control loop calls it: a_inf and the target's side given
        kw["a_inf"] = plane_at_infinity(ops)
        kw["target"] = face_side(As, FACE, kw["a_inf"], centre)
    pk, pr = partition(A, As, ops_q=ops, **kw), partition_reference(A, As, ops_q=ops, **kw)
    Ap, Asp, opsp = perturbed(rng, A, As, ops)
    if prepared:
        kw["target"] = face_side(Asp, FACE, kw["a_inf"], centre)
    pp = partition_reference(Ap, Asp, ops_q=opsp, **kw)
    assume(same_statuses(pr, pp))  # else on a threshold (measure zero)
    assert_same_partition(pk, pr, pp)


def _degenerate_tasks(scene):
    """(name, A, A_target, q, expectation) for the partition's degenerate branches."""
    q = scene.world.q_home
    X = scene.world.marker_points(q)
    c = X[:, FACE].mean(axis=1)
    n = _normal(X[:, FACE])
    A = scene.points(q)
    rot = Rotation.from_rotvec
    yield "centre on target", A, scene.from_euclid(rigid(X, rot([0.3, -0.2, 0.4]).as_matrix(), c))
    shift = 0.05 * np.cross(n, [0.0, 0.0, 1.0])
    yield "face in target plane", A, scene.from_euclid(rigid(X, rot(0.7 * n).as_matrix(), c, shift))
    k = np.cross(n, [1.0, 0.0, 0.0])
    tiny = rot(np.radians(0.01) * k / np.linalg.norm(k)).as_matrix()
    yield "hinge below a pixel", A, scene.from_euclid(rigid(X, tiny, c))
    axis = X[:, FACE[0]] - c
    flip = rot(np.pi * axis / np.linalg.norm(axis)).as_matrix()
    yield "backside up", A, scene.from_euclid(rigid(X, flip, c))
    yield "on target", A, A.copy()
    yield "translation only", A, scene.from_euclid(X + np.array([[0.05], [-0.03], [0.02]]))
    yield (
        "half turn about the normal",
        A,
        scene.from_euclid(rigid(X, rot(np.pi * n).as_matrix(), c)),
    )


@pytest.mark.parametrize("centre", [None, 4])
@pytest.mark.parametrize("positive", [False, True])
def test_partition_equals_the_reference_on_degenerate_tasks(centre, positive):
    scene = make_scene()
    q = scene.world.q_home
    seen = set()
    for _name, A, As in _degenerate_tasks(scene):
        pk, pr = both_partitions(scene, A, As, q, centre=centre, positive_angles=positive)
        assert_same_partition(pk, pr)
        seen.add(pr.degenerate)
    # The cases reach every zero component.
    assert {d[0] for d in seen} == {True, False} and {d[1] for d in seen} == {True, False}
    assert True in {d[2] for d in seen}


def test_partition_statuses_singular_and_not_reachable_equal_the_reference():
    scene = make_scene()
    q = scene.world.q_home.copy()
    q[4] = 0.0  # the wrist singularity
    qs = scene.world.q_home + 0.2
    pk, pr = both_partitions(scene, scene.points(q), scene.points(qs), q)
    assert pr.status == "singular"
    assert_same_partition(pk, pr)
    # A 5-joint arm cannot realize the mechanisms: not reachable.
    ops = scene.ops(scene.world.q_home)[:5]
    q = scene.world.q_home
    args = dict(face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2)
    A, As = scene.points(q), scene.points(qs)
    pk, pr = partition(A, As, **args), partition_reference(A, As, **args)
    assert pr.status == "not_reachable"
    assert_same_partition(pk, pr)


def test_partition_input_the_kernel_cannot_take_goes_to_the_reference():
    """Too few face markers, an index out of range, a negative centre: the same outcome."""
    scene = make_scene()
    q = scene.world.q_home
    A, As = scene.points(q), scene.points(q + 0.2)
    ops = scene.ops(q)
    base = dict(ops_q=ops, P1=scene.P1, P2=scene.P2)
    for kw in (dict(face=FACE[:2]), dict(face=np.array([0, 1, 9])), dict(face=FACE, centre=-1)):
        outcomes = []
        for f in (partition, partition_reference):
            try:
                outcomes.append(f(A, As, **base, **kw))
            except Exception as e:  # noqa: BLE001  (the same exception is what is checked)
                outcomes.append(type(e))
        if isinstance(outcomes[1], type):
            assert outcomes[0] is outcomes[1]
        else:
            assert_same_partition(*outcomes)


# --- visibility and fusion ----------------------------------------------------------------


def _random_partition(seed):
    rng = np.random.default_rng(seed)
    scene = make_scene(int(rng.integers(1000)))
    q0 = scene.world.q_home
    q = q0 + rng.normal(scale=0.3, size=6)
    qs = q0 + rng.uniform(-0.8, 0.8, 6)
    ops = scene.ops(q)
    p = partition_reference(
        scene.points(q), scene.points(qs), face=FACE, ops_q=ops, P1=scene.P1, P2=scene.P2
    )
    return scene, p, ops, rng


@SETTINGS
@given(seed=seeds, margin=st.sampled_from([0.0, 0.2, 0.6, 0.95]))
def test_visibility_thresholds_equal_the_reference(seed, margin):
    scene, p, ops, rng = _random_partition(seed)
    if not p.ok:
        return
    centres = (scene.O1, scene.O2) if rng.random() < 0.8 else (scene.O1,)
    vk = visibility.visibility_thresholds(p, centres)
    vr = visibility.visibility_thresholds_reference(p, centres)
    assert vk.reference_signs == vr.reference_signs
    for f in ("tau0", "tau0_hinged", "theta0_minus", "theta0_plus"):
        close(getattr(vk, f), getattr(vr, f))
    close(vk.theta0_minus_translated, vr.theta0_minus_translated)
    close(vk.theta0_plus_translated, vr.theta0_plus_translated)
    Hs, _ = lie.fuse_rotations_reference(p.hinge.H_hat, p.theta_r, p.planar.H_hat, p.theta_p)
    fk = visibility.fused_rotation_thresholds(p, Hs, centres, margin=margin)
    fr = visibility.fused_rotation_thresholds_reference(p, Hs, centres, margin=margin)
    close([fk.theta_s0, fk.theta_s0_translated], [fr.theta_s0, fr.theta_s0_translated])
    close(fk.levels, fr.levels)
    assert type(fk.levels[0]) is type(fr.levels[0]) is float


def _rotation_operators(rng):
    """Two unit revolute operators about axes through one point, in a random frame."""
    T = np.eye(4) + 0.3 * rng.standard_normal((4, 4))
    c = rng.standard_normal(3)
    H = []
    for _ in range(2):
        w = rng.standard_normal(3)
        H.append(np.linalg.solve(T, syn.revolute_twist(w, c) @ T))
    return H


angles = st.floats(-np.pi, np.pi, allow_nan=False)


@SETTINGS
@given(seed=seeds, theta_r=angles, theta_p=angles)
def test_fusion_equals_the_reference(seed, theta_r, theta_p):
    Hr, Hp = _rotation_operators(np.random.default_rng(seed))
    for tr, tp, B in ((theta_r, theta_p, Hp), (theta_r, -theta_r, Hr), (0.0, 0.0, Hp)):
        Hk, tk = lie.fuse_rotations(Hr, tr, B, tp)
        Hf, tf = lie.fuse_rotations_reference(Hr, tr, B, tp)
        assert abs(tk - tf) <= RTOL * max(1.0, tf)
        close(Hk, Hf, rtol=1e-9 / max(abs(np.sin(0.5 * tf)), 1e-3))  # Ĥs = X / sin(θs/2)


# --- the structure fit --------------------------------------------------------------------


@pytest.fixture(scope="module")
def fit_worlds():
    return {name: syn.make_world(**kw) for name, kw in sf.WORLDS.items()}


def _fit(f, *args, **kw):
    """f's fit, or its ProjectiveError's message."""
    try:
        return f(*args, **kw)
    except ProjectiveError as e:
        return str(e)


def assert_same_fit(fk, fr, exact: bool):
    """The kernel's fit fk equals the reference's fr (or both raised the same message).

    exact: the images are noise-free; then the misses at the optimum are rounding (~1e-13 px),
    compared within 1e-10 px, and so is the cost the Levenberg-Marquardt steps compare, so the
    number of steps it takes to see that no step gains is not determined (not compared).
    """
    if isinstance(fr, str):
        assert fk == fr
        return
    assert not isinstance(fk, str), fk
    for f in ("H", "T", "points", "information"):
        close(getattr(fk, f), getattr(fr, f))
    close(fk.residual_px, fr.residual_px, spread=1e-11)
    close(fk.rms_px, fr.rms_px, spread=1e-11)
    np.testing.assert_array_equal(fk.used1, fr.used1)
    np.testing.assert_array_equal(fk.used2, fr.used2)
    assert fk.rejected == fr.rejected
    if not exact:
        assert fk.iterations == fr.iterations
    assert type(fk.rms_px) is type(fr.rms_px) is float


def assert_same_points(S, m1, m2, v1, v2, sigma, max_px):
    """MarkerStructure.reconstruct_points equals its reference (points vector, NaN and flags)."""
    N = S.N
    out = S.reconstruct_points(m1, m2, v1, v2, 0.75, sigma_px=sigma, max_reprojection_px=max_px)
    ref = S.reconstruct_points_reference(
        m1, m2, v1, v2, 0.75, sigma_px=sigma, max_reprojection_px=max_px
    )
    np.testing.assert_array_equal(np.isnan(out), np.isnan(ref))
    np.testing.assert_array_equal(out[4 * N :], ref[4 * N :])  # valid flags and t_capture
    close(out, ref)


@SETTINGS
@given(
    seed=seeds,
    world_name=st.sampled_from(sorted(sf.WORLDS)),
    noise=st.sampled_from([0.0, 0.1, 0.5, 2.0]),
    outlier_px=st.sampled_from([1.0, 3.0, np.inf]),
    per_pixel_sigma=st.booleans(),
    start=st.booleans(),
)
def test_structure_fit_equals_the_reference(
    fit_worlds, seed, world_name, noise, outlier_px, per_pixel_sigma, start
):
    """Random structures (projective frame, gauge), poses, noise, missing markers, a wrong
    detection, weights, a given start or the triangulated one: the same fit or the same error."""
    world = fit_worlds[world_name]
    rng = np.random.default_rng(seed)
    S, _ = sf.exact_model(world, rng)
    q = world.q_home + rng.uniform(-0.5, 0.5, size=6)
    m1, m2 = world.pixels(q, noise, rng)
    v1 = rng.random(8) > rng.choice([0.0, 0.3, 0.6])
    v2 = rng.random(8) > rng.choice([0.0, 0.3, 0.6])
    m1[:, ~v1 & (rng.random(8) < 0.5)] = np.nan  # lost, not valid
    if rng.random() < 0.5:  # a wrong detection
        m2[:, rng.integers(8)] += rng.normal(scale=20.0, size=2)
    sigma = rng.uniform(0.2, 2.0, size=(2, 8)) if per_pixel_sigma else float(rng.uniform(0.2, 2))
    H0 = None
    if start:
        full = np.ones(8, bool)
        T = S.fit_reference(*world.pixels(q), full, full).T
        H0 = S.displacement(se3_exp(rng.normal(scale=0.05, size=6)) @ T)
    kw = dict(H0=H0, sigma_px=sigma, outlier_px=outlier_px)
    fk = _fit(S.fit, m1, m2, v1, v2, **kw)
    fr = _fit(S.fit_reference, m1, m2, v1, v2, **kw)
    assert_same_fit(fk, fr, exact=noise == 0.0)
    for max_px in (3.0, 1e9):
        assert_same_points(S, m1, m2, v1, v2, float(np.min(sigma)), max_px)


def test_structure_fit_equals_the_reference_on_degenerate_input(fit_worlds):
    """Each error of the fit, a rejection chain down to too few pixels, a pose the pixels do
    not determine, unmodelled markers, and input the kernel cannot take: the same outcome."""
    world = fit_worlds["standard"]
    rng = np.random.default_rng(17)
    S, H_PE = sf.exact_model(world, rng)
    q = world.q_home + np.array([0.2, -0.1, 0.15, 0.3, -0.2, 0.4])
    m1, m2 = world.pixels(q, 0.5, rng)
    full = np.ones(8, bool)
    H = S.fit_reference(m1, m2, full, full).H
    two = np.zeros(8, bool)
    two[[0, 3]] = True
    nan = m1.copy()
    nan[:, 5] = np.nan
    inf = m2.copy()
    inf[1, 2] = np.inf
    cases = [
        ((m1, m2, full, full), dict()),
        ((nan, m2, full, full), dict()),  # NaN pixels marked valid
        ((m1, inf, full, np.arange(8) != 2), dict()),  # inf on a pixel not valid: fine
        ((m1, inf, full, full), dict()),
        ((m1, m2, two, two), dict()),  # 2 markers triangulated: no start
        ((m1, m2, two, two), dict(H0=H)),  # 4 pixels of 2 markers: a free rotation
        ((m1, m2, two, np.eye(8, dtype=bool)[0]), dict(H0=H)),  # 3 pixels
        ((m1, m2, full, full), dict(sigma_px=0.0)),
        ((m1, m2, full, full), dict(sigma_px=np.nan)),
        ((m1, m2, full, full), dict(sigma_px=-1.0)),
        ((m1, m2, full, full), dict(sigma_px=np.where(full, 0.5, 0.5) * [[1.0], [np.inf]])),
        ((m1, m2, full, full), dict(outlier_px=1e-6)),  # rejects down to 3 pixels
        ((m1, m2, full, full), dict(outlier_px=0.0, max_iterations=0)),
        ((m1, m2, full, full), dict(max_iterations=1)),
        ((m1.tolist(), m2.tolist(), full.tolist(), full.tolist()), dict()),  # lists
        ((m1[:, :5], m2, full, full), dict()),  # shapes
        ((m1, m2, full[:5], full), dict()),
        ((m1, m2, full, full), dict(sigma_px=np.ones((2, 5)))),
        ((m1, m2, full, full), dict(H0=np.eye(3))),
    ]
    for args, kw in cases:
        outcomes = []
        for f in (S.fit, S.fit_reference):
            try:
                outcomes.append(f(*args, **kw))
            except ProjectiveError as e:
                outcomes.append(str(e))
            except Exception as e:  # noqa: BLE001  (the same exception type is what is checked)
                outcomes.append(type(e))
        if isinstance(outcomes[1], type):
            assert outcomes[0] is outcomes[1], (kw, outcomes)
        else:
            assert_same_fit(*outcomes, exact=False)
    # One camera's pixels of the face alone, from a start: a fit of coplanar markers.
    face = np.arange(8) < syn.N_FACE_MARKERS
    for args in ((m1, m2, face, np.zeros(8, bool)), (m1, m2, face, face)):
        assert_same_fit(_fit(S.fit, *args, H0=H), _fit(S.fit_reference, *args, H0=H), False)
    # A marker the model lacks is never used (its pixels would be an outlier).
    M_home = S.M_home.copy()
    M_home[:, 4] = np.nan
    S4 = MarkerStructure(P1=S.P1, P2=S.P2, M_home=M_home, upgrade=S.G)
    bad = m1.copy()
    bad[:, 4] += 50.0
    assert_same_fit(
        _fit(S4.fit, bad, m2, full, full), _fit(S4.fit_reference, bad, m2, full, full), False
    )
    # The reconstruction: a fit, the triangulation when the fit fails, non-finite pixels and a
    # marker the model lacks.
    for S_, a1, a2, w1, w2 in (
        (S, m1, m2, full, full),
        (S, m1, m2, two, two),
        (S, m1, m2, full, np.zeros(8, bool)),
        (S, nan, inf, full, full),
        (S4, bad, m2, full, full),
    ):
        assert_same_points(S_, a1, a2, w1, w2, 0.5, 3.0)
