"""Trajectories [23]-[24]: profiles, end point, sampled visibility, coupling."""

import numpy as np
import pytest

from projservo_drake.projective.trajectory import (
    Profile,
    Profiles,
    couple_visibility,
    desired_displacement,
    ordered_profiles,
    sample_trajectory,
)
from tests.projective.test_partition import make_scene, random_targets, run, unit_cols


@pytest.fixture(scope="module")
def scene():
    return make_scene()


@pytest.mark.parametrize("kind", ["linear", "exponential"])
@pytest.mark.parametrize("plateau", [0.0, 0.4])
def test_profiles_are_monotone_flat_then_reach_one(kind, plateau):
    p = Profile(kind, 0.7, plateau)
    s = np.linspace(0.0, 8.0, 2001)
    mu = p(s)
    assert mu[0] == 0.0 and np.all(np.diff(mu) >= 0.0)
    np.testing.assert_array_equal(mu[s <= plateau], 0.0)
    assert p(p.end()) == pytest.approx(1.0, abs=1e-2 if kind == "exponential" else 1e-12)
    # The rate is the derivative (central differences away from the kinks).
    fd = np.gradient(mu, s)
    ok = (np.abs(s - plateau) > 0.01) & (np.abs(s - plateau - 0.7) > 0.01)
    np.testing.assert_allclose(p.rate(s)[ok], fd[ok], atol=1e-3)


@pytest.mark.parametrize(
    "order", ["simultaneous", "translation-first", "rotation-first", "planar-first"]
)
def test_end_of_the_trajectory_is_the_target(scene, order):
    rng = np.random.default_rng(2)
    q = scene.world.q_home
    A = scene.points(q)
    qs = random_targets(scene, rng, 1, spread=0.6)[0]
    p = run(scene, A, scene.points(qs), q)
    prof = ordered_profiles(order, kind="linear", t_star=1.0)
    H = desired_displacement(p, prof(prof.end()))
    np.testing.assert_allclose(unit_cols(H @ A), unit_cols(scene.points(qs)), atol=1e-9)
    # The centre moves on a straight line (rotations fix it): collinear with start and end.
    samp = sample_trajectory(
        p, p.centre[:, None], prof, (scene.O1, scene.O2), np.linspace(0, prof.end(), 9)
    )
    C = np.array([scene.to_euclid(X)[:, 0] for X in samp.points])
    d = C[-1] - C[0]
    np.testing.assert_allclose(np.cross(C - C[0], d), 0.0, atol=1e-9)


def _euclid_visible(scene, samp):
    out = []
    for X, a in zip(samp.points, samp.face_planes):
        aw = np.linalg.solve(scene.H_PE.T, a)
        c = scene.to_euclid(X)[:, 0]
        out.append([aw[:3] @ (cam.centre - c) for cam in scene.world.cameras])
    s = np.array(out)
    return s * np.sign(s[0]) > 0


def test_sampled_visibility_agrees_with_the_euclidean_normal(scene):
    rng = np.random.default_rng(8)
    q = scene.world.q_home
    flips = 0
    for qs in random_targets(scene, rng, 12, spread=1.0):
        p = run(scene, scene.points(q), scene.points(qs), q)
        if not p.ok:
            continue
        for order in ("simultaneous", "translation-first", "rotation-first"):
            prof = ordered_profiles(order)
            sig = np.linspace(0, prof.end(), 60)
            samp = sample_trajectory(p, p.centre[:, None], prof, (scene.O1, scene.O2), sig)
            ev = _euclid_visible(scene, samp)
            np.testing.assert_array_equal(samp.visible, ev)
            flips += int(not samp.all_visible)
    assert flips > 0  # the check saw both outcomes


def test_coupling_returns_a_visible_trajectory_or_none(scene):
    """The coupled profiles keep the face visible (Euclidean check on a fine grid); the base
    profiles come back unchanged when already visible; None only when no order is visible."""
    rng = np.random.default_rng(8)
    q = scene.world.q_home
    seen = {"unchanged": 0, "none": 0}
    for qs in random_targets(scene, rng, 8, spread=1.0):
        p = run(scene, scene.points(q), scene.points(qs), q)
        if not p.ok:
            continue
        base = Profiles()
        cams = (scene.O1, scene.O2)
        prof = couple_visibility(p, base, cams, delays=np.linspace(0.1, 2.0, 8))
        if prof is None:
            seen["none"] += 1
            for order in ("simultaneous", "translation-first", "rotation-first"):
                o = ordered_profiles(order)
                sig = np.linspace(0, o.end(), 100)
                assert not sample_trajectory(p, p.centre[:, None], o, cams, sig).all_visible
            continue
        sig = np.linspace(0, prof.end(), 300)
        samp = sample_trajectory(p, p.centre[:, None], prof, cams, sig)
        assert samp.all_visible and _euclid_visible(scene, samp).all()
        seen["unchanged"] += int(prof == base)
        np.testing.assert_allclose(
            unit_cols(desired_displacement(p, prof(prof.end())) @ scene.points(q)),
            unit_cols(scene.points(qs)),
            atol=1e-9,
        )
    assert seen["unchanged"] > 0 and seen["none"] > 0
