"""Visibility thresholds (section 4.2) against the Euclidean face normal and camera centres."""

import numpy as np
import pytest

from projservo_drake.projective import lie
from projservo_drake.projective.visibility import (
    face_visible,
    hinge_thresholds,
    translation_threshold,
    visibility_thresholds,
)
from tests.projective.test_partition import make_scene, random_targets, run


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def _euclid_face(scene, H, p):
    """Euclidean outward normal and centre of the face after the projective motion H."""
    a = np.linalg.solve(H.T, p.face_plane)  # H^-T a
    aw = np.linalg.solve(scene.H_PE.T, a)  # plane in W
    c = scene.to_euclid((H @ p.centre)[:, None])[:, 0]
    n = aw[:3] / np.linalg.norm(aw[:3])
    return n, c


def _partitions(scene, k=6):
    rng = np.random.default_rng(5)
    q = scene.world.q_home
    for qs in random_targets(scene, rng, k, spread=0.8):
        p = run(scene, scene.points(q), scene.points(qs), q)
        assert p.ok
        yield p


def test_start_is_visible_in_the_euclidean_sense(scene):
    q = scene.world.q_home
    c = scene.world.marker_points(q)[:, :6].mean(axis=1)
    n = scene.world.face_normal(q)
    for cam in scene.world.cameras:
        assert n @ (cam.centre - c) > 0


def test_translation_threshold_is_where_the_normal_is_perpendicular_to_the_camera(scene):
    cams = scene.world.cameras
    for p in _partitions(scene):
        for O, cam in zip((scene.O1, scene.O2), cams):
            t0 = translation_threshold(p.face_plane, p.translation.H_hat, O)
            assert np.isfinite(t0)
            n, c = _euclid_face(scene, lie.translation_exp(p.translation.H_hat, t0), p)
            r = cam.centre - c
            assert abs(n @ r) / np.linalg.norm(r) < 1e-9


def test_hinge_thresholds_are_where_the_normal_is_perpendicular_to_the_camera(scene):
    cams = scene.world.cameras
    found = 0
    for p in _partitions(scene):
        for O, cam in zip((scene.O1, scene.O2), cams):
            lo, hi = hinge_thresholds(p.face_plane, p.hinge.H_hat, O)
            assert lo <= 0.0 <= hi
            for th in (lo, hi):
                if not np.isfinite(th):
                    continue
                found += 1
                n, c = _euclid_face(scene, lie.rotation_exp(p.hinge.H_hat, th), p)
                r = cam.centre - c
                assert abs(n @ r) / np.linalg.norm(r) < 1e-9
            # Inside (lo, hi) visible, just outside not: the Euclidean sense agrees.
            for th, vis in (
                (0.5 * (lo + hi) if np.isfinite(lo + hi) else 0.0, True),
                (hi + 1e-3, False),
                (lo - 1e-3, False),
            ):
                if not np.isfinite(th):
                    continue
                H = lie.rotation_exp(p.hinge.H_hat, th)
                n, c = _euclid_face(scene, H, p)
                n0, c0 = _euclid_face(scene, np.eye(4), p)  # the start is visible (test above)
                assert ((n @ (cam.centre - c)) * (n0 @ (cam.centre - c0)) > 0) == vis
                a = np.linalg.solve(H.T, p.face_plane)
                assert face_visible(a, O, np.sign(p.face_plane @ O)) == vis
    assert found > 0


def test_thresholds_are_the_most_conservative_over_both_cameras(scene):
    for p in _partitions(scene, 3):
        v = visibility_thresholds(p, (scene.O1, scene.O2))
        t = [
            translation_threshold(p.face_plane, p.translation.H_hat, O)
            for O in (scene.O1, scene.O2)
        ]
        pos = [x for x in t if x > 0]
        assert v.tau0 == (min(pos) if pos else np.inf)
        h = [hinge_thresholds(p.face_plane, p.hinge.H_hat, O) for O in (scene.O1, scene.O2)]
        assert v.theta0_plus == min(x[1] for x in h)
        assert v.theta0_minus == max(x[0] for x in h)
        assert v.reference_signs == tuple(np.sign(p.face_plane @ O) for O in (scene.O1, scene.O2))


def test_planar_revolution_never_changes_visibility(scene):
    for p in _partitions(scene, 3):
        for th in np.linspace(-np.pi, np.pi, 13):
            a = np.linalg.solve(lie.rotation_exp(p.planar.H_hat, th).T, p.face_plane)
            for O in (scene.O1, scene.O2):
                assert np.sign(a @ O) == np.sign(p.face_plane @ O)
