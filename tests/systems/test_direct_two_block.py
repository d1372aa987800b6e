"""The guard in the blocks (Drake): the generator computes and logs it, DirectTwo follows it.

(The pure guard is tested in test_direct_guard.py; this checks the wiring on the roll180 rig, and
the guard's thresholds against the Euclidean truth: Drake's kinematics and the true cameras.)
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.linalg import expm
from scipy.optimize import brentq

from projservo_drake.control.direct import FusedBranch, FusedGuard
from projservo_drake.observations import pack_observation, unpack_observation
from projservo_drake.scenario import ControllerConfig
from projservo_drake.status import ControllerStatus
from projservo_drake.systems.controllers.direct import DirectThree, DirectTwo
from projservo_drake.systems.generator import TrajectoryGenerator
from projservo_drake.systems.reconstruction import reconstruct
from projservo_drake.world import cameras_of, face_normal_and_centre, kinematic_plant, tool_pose
from tests.systems.test_direct_blocks import _guidance, _step, bench  # noqa: F401 (fixture)


def _generator_step(gen, model, obs, goal, q):
    """(guidance_object, logged guidance vector) after one update of the generator."""
    ctx = gen.CreateDefaultContext()
    gen.GetInputPort("points").FixValue(ctx, reconstruct(model.stereo, unpack_observation(obs, 8)))
    gen.GetInputPort("target_points").FixValue(
        ctx, reconstruct(model.stereo, unpack_observation(goal, 8))
    )
    gen.GetInputPort("joint_positions").FixValue(ctx, q)
    g = gen.GetOutputPort("guidance_object").Eval(ctx)
    ctx.SetDiscreteState(gen.EvalUniquePeriodicDiscreteUpdate(ctx))
    return g, gen.GetOutputPort("guidance").Eval(ctx)


def _generator(s, model, setup, **trajectory):
    """A TrajectoryGenerator at the sensor rate with the scenario's trajectory config changed."""
    return TrajectoryGenerator(
        model=model,
        on_face=setup.on_face,
        config=replace(s.trajectory, **trajectory),
        rate_hz=25,
        offset_s=0,
    )


class EuclideanFace:
    """Ground truth of the fused rotation's visibility: Drake's kinematics, the true cameras.

    The joints moving at ``q_s`` move the tool with the twist ``(w, v)`` (Drake's spatial
    Jacobian); the fused rotation ``exp(θ Ĥs)``, ``Ĥs = Σ_j q_sj Ĥ_j|Q``, is that screw motion
    carried on by θ. The face's side of camera k is ``s(θ) = n(θ) . (C_k - c(θ))`` (> 0: its
    front is seen), with the face normal n and centre c of the tool model.
    """

    def __init__(self, s):
        self.plant, self.body, self.tool = kinematic_plant(s.models)
        self.ctx = self.plant.CreateDefaultContext()
        self.centres = [cam.p_WC for cam in cameras_of(s)[:2]]

    def face(self, q):
        """(n, c) outward face normal and centre (3,) each, world frame."""
        self.plant.SetPositions(self.ctx, q)
        return face_normal_and_centre(tool_pose(self.plant, self.ctx, self.body), self.tool)

    def twist(self, q, q_s) -> np.ndarray:
        """(4, 4) twist matrix [[w]x, v_O] of the tool for joint velocities q_s, world frame."""
        plant, ctx = self.plant, self.ctx
        plant.SetPositions(ctx, q)
        frame, world = self.body.body_frame(), plant.world_frame()
        J = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kV, frame, np.zeros(3), world, world
        )
        w, v_T = np.split(J @ q_s, 2)
        p_WT = tool_pose(plant, ctx, self.body)[:3, 3]
        T = np.zeros((4, 4))
        T[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
        T[:3, 3] = v_T - np.cross(w, p_WT)  # velocity of the body point at the world origin
        return T

    @staticmethod
    def screw(T, theta):
        """exp(θ T) (4, 4) in closed form (Rodrigues; Murray, Li & Sastry (2.36))."""
        w = np.array([T[2, 1], T[0, 2], T[1, 0]])
        r = np.linalg.norm(w)
        W, v, a = T[:3, :3] / r, T[:3, 3] / r, theta * r
        E = np.eye(4)
        E[:3, :3] = np.eye(3) + math.sin(a) * W + (1 - math.cos(a)) * W @ W
        E[:3, 3] = (a * np.eye(3) + (1 - math.cos(a)) * W + (a - math.sin(a)) * W @ W) @ v
        return E

    def thresholds(self, q, q_s, q_goal, margin):
        """(θs0, θs0 after the translation): the first θ > 0 at which ``sign(s(0)) s(θ)`` comes
        down to ``margin |s(0)|`` for some camera (inf if never within a turn), with the face where
        it is and with it translated onto the goal's centre (the camera moved back by c* - c)."""
        n, c = self.face(q)
        shift = self.face(q_goal)[1] - c
        T = self.twist(q, q_s)
        grid = np.linspace(0.0, 2.0 * np.pi, 1441)
        out = []
        for d in (np.zeros(3), shift):
            first = math.inf
            for C in self.centres:
                s0 = n @ (C - c)

                def f(theta, C=C, s0=s0, d=d):
                    E = self.screw(T, theta)
                    return math.copysign(1.0, s0) * (E[:3, :3] @ n) @ (
                        C - d - E[:3, :3] @ c - E[:3, 3]
                    ) - margin * abs(s0)

                vals = np.array([f(x) for x in grid])
                if vals[0] <= 0.0:
                    first = 0.0
                    continue
                below = np.flatnonzero(vals <= 0.0)
                if below.size:
                    k = below[0]
                    first = min(first, brentq(f, grid[k - 1], grid[k], xtol=1e-12))
            out.append(first)
        return tuple(out)


def _same_angle(got, want, tol=2e-3):
    return got == want == math.inf or abs(got - want) < tol


def test_the_closed_form_screw_is_the_matrix_exponential(bench):  # noqa: F811
    s, model, obs_at, setup, gen = bench
    truth = EuclideanFace(s)
    q0 = np.radians(s.task.start_q_deg)
    T = truth.twist(q0, np.radians([10, -20, 30, 40, -50, 60]))
    for theta in (0.3, 2.0, 5.5):
        np.testing.assert_allclose(truth.screw(T, theta), expm(theta * T), atol=1e-12)


@pytest.mark.parametrize("margin", [0.0, 0.2])
def test_the_guard_is_the_euclidean_truth_of_the_fused_rotation(bench, margin):  # noqa: F811
    """On random goals, the generator's thresholds θs0 (here and after the translation) are the
    Euclidean first angles at which the fused rotation brings the face's side of a camera down
    to the margin (margin 0: shows the face's back to it), and the guard keeps the fused
    rotation exactly when θs is below both."""
    s, model, obs_at, setup, _ = bench
    truth = EuclideanFace(s)
    gen = _generator(s, model, setup, fused_visibility_margin=margin)
    q0 = np.radians(s.task.start_q_deg)
    rng = np.random.default_rng(0)
    decisions = []
    for _ in range(8):
        q_goal = q0 + np.radians(rng.uniform(-40.0, 40.0, 6))
        g, _ = _generator_step(gen, model, obs_at(q0), obs_at(q_goal), q0)
        here, there = truth.thresholds(q0, g.q_s, q_goal, margin)
        f = g.guard.fused
        assert _same_angle(f.theta_s0, here), (f.theta_s0, here)
        assert _same_angle(f.theta_s0_translated, there), (f.theta_s0_translated, there)
        clears = g.theta_s < min(here, there)
        assert min(abs(g.theta_s - here), abs(g.theta_s - there)) > 0.01  # a clear-cut case
        assert (g.guard.branch == FusedBranch.FUSED) == clears, (g.guard.branch, g.theta_s)
        decisions.append(clears)
    assert any(decisions) and not all(decisions), decisions


@pytest.mark.parametrize("coupling", [True, False])
def test_the_generator_logs_the_guard_the_law_reads(bench, coupling):  # noqa: F811
    s, model, obs_at, setup, _ = bench
    gen = _generator(s, model, setup, visibility_coupling=coupling)
    blank = gen.CreateDefaultContext()
    assert gen.GetOutputPort("guidance").Eval(blank)[gen.layout.slices["guard"]][0] == -1.0
    q0 = np.radians(s.task.start_q_deg)
    obs, goal = obs_at(q0), obs_at(q0 + np.radians([0, 0, 0, 30, -20, 45]))
    g, y = _generator_step(gen, model, obs, goal, q0)
    logged = y[gen.layout.slices["guard"]]
    if not coupling:
        assert g.guard is None and logged[0] == -1.0
        return
    # The logged vector is the guard the law reads (the guard itself: the tests above).
    f = g.guard.fused
    np.testing.assert_array_equal(
        logged, np.clip([float(g.guard.branch), f.theta_s0, f.theta_s0_translated], -1e9, 1e9)
    )
    assert logged[0] in [float(b) for b in FusedBranch]


def test_direct_two_follows_the_guards_branch(bench):  # noqa: F811
    s, model, obs_at, setup, gen = bench
    q0 = np.radians(s.task.start_q_deg)
    obs, goal = obs_at(q0), obs_at(q0 + np.radians([5, -5, 10, 40, -30, 60]))
    g = _guidance(gen, model, obs, goal, q0)
    assert g.guard is None  # compute() alone does not guard: the law is the paper's directTWO
    gains = {
        "direct_two": {"translation": 0.4, "rotation": 0.7},
        "direct_three": {"translation": 0.4, "hinge": 0.7, "planar": 0.7},
    }
    d2 = DirectTwo(setup=setup, config=ControllerConfig(name="direct_two", gains=gains))
    d3 = DirectThree(setup=setup, config=ControllerConfig(name="direct_three", gains=gains))
    fused = FusedGuard(FusedBranch.FUSED, None)
    _, plain, _ = _step(d2, obs, goal, q0, g)
    _, same, _ = _step(d2, obs, goal, q0, replace(g, guard=fused))
    np.testing.assert_array_equal(plain, same)
    _, split, _ = _step(
        d2, obs, goal, q0, replace(g, guard=replace(fused, branch=FusedBranch.SPLIT))
    )
    _, three, _ = _step(d3, obs, goal, q0, g)
    np.testing.assert_allclose(split, three, atol=1e-12)
    assert not np.allclose(split, plain, atol=1e-3 * np.linalg.norm(plain))


def test_the_scenarios_margin_reaches_the_guard(bench):  # noqa: F811
    s, model, obs_at, setup, _ = bench
    truth = EuclideanFace(s)
    q0 = np.radians(s.task.start_q_deg)
    q_goal = q0 + np.radians([0, 0, 0, 30, -20, 45])
    obs, goal = obs_at(q0), obs_at(q_goal)
    found = {}
    for margin in (0.2, 0.6):
        gen = _generator(s, model, setup, fused_visibility_margin=margin)
        g, _ = _generator_step(gen, model, obs, goal, q0)
        found[margin] = (g.guard.fused.theta_s0, g.guard.fused.theta_s0_translated)
        want = truth.thresholds(q0, g.q_s, q_goal, margin)
        assert all(map(_same_angle, found[margin], want)), (margin, found[margin], want)
    assert found[0.2] != found[0.6]  # the margin moves the thresholds


def test_the_guidance_carries_and_logs_the_capture_time_of_its_images(bench):  # noqa: F811
    s, model, obs_at, setup, _ = bench
    gen = _generator(s, model, setup)
    q0 = np.radians(s.task.start_q_deg)
    obs = unpack_observation(obs_at(q0), 8)
    x = pack_observation(obs.m1, obs.m2, obs.valid1, obs.valid2, 0.36)
    g, y = _generator_step(gen, model, x, obs_at(q0 + np.radians([5, 0, 0, 30, 0, 0])), q0)
    assert g.t_capture == 0.36
    assert y[gen.layout.slices["t_capture"]][0] == 0.36
    # No capture yet: the guidance says so, and its capture time is the port's.
    none = pack_observation(obs.m1, obs.m2, obs.valid1, obs.valid2, -1.0)
    g, y = _generator_step(gen, model, none, obs_at(q0), q0)
    assert g.status == ControllerStatus.NO_OBSERVATION and g.t_capture == -1.0
    assert y[gen.layout.slices["t_capture"]][0] == -1.0
