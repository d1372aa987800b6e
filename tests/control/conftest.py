"""The kinematic setup the direct-law tests share: the synthetic scene seen in a projective
frame, its projective kinematics at home, the markers there and the plane at infinity."""

import pytest

from projservo_drake.projective.kinematics import ProjectiveKinematics
from projservo_drake.projective.partition import plane_at_infinity
from tests.projective.test_partition import make_scene


@pytest.fixture(scope="module")
def setup():
    scene = make_scene()
    q0 = scene.world.q_home
    kin = ProjectiveKinematics(H_hat=scene.ops(q0), q_home=q0)
    A_home = scene.points(q0)
    return scene, kin, A_home, plane_at_infinity(scene.ops(q0))
