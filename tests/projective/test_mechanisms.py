"""Projective mechanisms [14]-[16] against the Euclidean ground truth."""

import numpy as np
import pytest

from projservo_drake.projective import lie
from projservo_drake.projective.mechanisms import (
    planar_revolution,
    planar_revolution_jacobian,
    revolution_about_axis,
    translation_along_axis,
    translation_jacobian,
    translation_parameter,
)
from projservo_drake.projective.partition import face_plane
from tests.projective.test_partition import FACE, make_scene


@pytest.fixture(scope="module")
def scene():
    return make_scene()


QS = [None, np.array([0.5, -0.2, 1.3, -0.6, 0.9, 1.0])]


def _q(scene, q):
    return scene.world.q_home if q is None else q


@pytest.mark.parametrize("qi", range(len(QS)))
def test_translation_is_pure_along_the_axis(scene, qi):
    q = _q(scene, QS[qi])
    A = scene.points(q)
    X = scene.world.marker_points(q)
    m = translation_along_axis(scene.ops(q), A[:, 0], A[:, 3])
    assert m.ok
    np.testing.assert_allclose(np.linalg.norm(m.q_hat), 1.0, atol=1e-12)
    T = scene.euclid_op(m.H_hat)
    np.testing.assert_allclose(T[:3, :3], 0.0, atol=1e-10)  # no rotation
    d = X[:, 3] - X[:, 0]
    v = T[:3, 3]
    np.testing.assert_allclose(np.cross(v, d), 0.0, atol=1e-10 * np.linalg.norm(v))
    assert v @ d > 0 and translation_parameter(m.H_hat, A[:, 0], A[:, 3]) > 0
    np.testing.assert_allclose(m.H_hat @ m.H_hat, 0.0, atol=1e-12)
    np.testing.assert_allclose(
        translation_jacobian(scene.ops(q), A[:, 0], A[:, 3]) @ m.q_hat, 0.0, atol=1e-12
    )


@pytest.mark.parametrize("qi", range(len(QS)))
def test_revolution_fixes_the_axis_points(scene, qi):
    q = _q(scene, QS[qi])
    A = scene.points(q)
    X = scene.world.marker_points(q)
    m = revolution_about_axis(scene.ops(q), A[:, 1], A[:, 5])
    assert m.ok and lie.is_rotation_operator(m.H_hat, rtol=1e-9)
    np.testing.assert_allclose(m.H_hat @ A[:, [1, 5]], 0.0, atol=1e-12)
    w = scene.omega(m.H_hat)
    np.testing.assert_allclose(np.linalg.norm(w), 1.0, atol=1e-9)  # radians
    np.testing.assert_allclose(np.cross(w, X[:, 5] - X[:, 1]), 0.0, atol=1e-9)
    # A marker off the axis moves.
    assert np.linalg.norm(m.H_hat @ A[:, 0]) > 1e-3


@pytest.mark.parametrize("qi", range(len(QS)))
def test_planar_revolution_fixes_the_face_plane_and_point(scene, qi):
    q = _q(scene, QS[qi])
    A = scene.points(q)
    a = face_plane(A[:, FACE])
    m = planar_revolution(scene.ops(q), a, A[:, 4])
    assert m.ok and lie.is_rotation_operator(m.H_hat, rtol=1e-9)
    np.testing.assert_allclose(a @ m.H_hat, 0.0, atol=1e-12)  # plane velocity -Ĥ^T a = 0
    np.testing.assert_allclose(m.H_hat @ A[:, 4], 0.0, atol=1e-12)
    n = scene.world.face_normal(q)
    np.testing.assert_allclose(np.cross(scene.omega(m.H_hat), n), 0.0, atol=1e-9)
    np.testing.assert_allclose(
        planar_revolution_jacobian(scene.ops(q), a, A[:, 4]) @ m.q_hat, 0.0, atol=1e-12
    )


def test_spherical_wrist_cannot_translate_not_reachable(scene):
    """Under-actuation: joints 4-6 only rotate about the wrist centre."""
    q = scene.world.q_home
    A = scene.points(q)
    m = translation_along_axis(scene.ops(q)[3:], A[:, 0], A[:, 3])
    assert m.status == "not_reachable"
    np.testing.assert_array_equal(m.q_hat, 0.0)
    np.testing.assert_array_equal(m.H_hat, 0.0)
    assert m.singular_values[-1] > 1e-2 * m.singular_values[0]


@pytest.mark.parametrize("make", ["translation", "revolution", "planar"])
def test_wrist_singularity_is_singular(scene, make):
    q = scene.world.q_home.copy()
    q[4] = 0.0  # joints 4 and 6 aligned: a fixing motion q4 = -q6
    A = scene.points(q)
    ops = scene.ops(q)
    if make == "translation":
        m = translation_along_axis(ops, A[:, 0], A[:, 3])
    elif make == "revolution":
        m = revolution_about_axis(ops, A[:, 1], A[:, 5])
    else:
        m = planar_revolution(ops, face_plane(A[:, FACE]), A[:, 4])
    assert m.status == "singular"
    np.testing.assert_array_equal(m.q_hat, 0.0)
    # The fixing motion is in the reported kernel.
    fix = np.zeros(6)
    fix[3], fix[5] = 1.0, -1.0
    B = m.basis / np.linalg.norm(m.basis, axis=0)
    assert np.linalg.norm(B.T @ fix) / np.sqrt(2) > 0.99


def test_regular_configuration_near_the_wrist_singularity_is_still_ok(scene):
    q = scene.world.q_home.copy()
    q[4] = 0.2
    A = scene.points(q)
    assert revolution_about_axis(scene.ops(q), A[:, 1], A[:, 5]).ok
