"""Controller blocks: one port signature, swapped by name.

Every block is a :class:`ControllerBlock`:

- inputs ``observations`` and ``goal_observations`` (stereo observation
  vectors, :mod:`projservo_drake.observations`) and ``joint_positions`` (n);
- outputs ``joint_velocity_command`` (n, rad/s) and ``status``
  (``[code, step_us]``, code a :class:`~projservo_drake.status.ControllerStatus`).

The block updates once per sensor frame, ``delay_s`` after it, and holds its
command in discrete state until the next frame (zero-order hold). The base
class applies, around the law's :meth:`ControllerBlock.compute`: the safety
latch (missing markers, singular or unreachable mechanism, NaN upstream, any
exception: zero velocity from then on), the joint-speed limit by uniform
scaling of the whole joint velocity (direction kept), and the timing of the
update (wall clock, microseconds). It never emits a NaN.

:data:`CONTROLLERS` maps scenario names to block classes.
"""

import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.control.classical import (
    blockwise_pinv_law,
    euclidean_points_law,
    euclidean_triangulate,
    pbvs_law,
    pose_error,
    rigid_registration,
    stacked_pinv_law,
)
from projservo_drake.control.direct import ControlError as DirectControlError
from projservo_drake.control.direct import FusedBranch, Reference, direct_three, direct_two
from projservo_drake.observations import StereoObservation, observation_size, unpack_observation
from projservo_drake.status import ControlFault, ControllerStatus


@dataclass
class ControllerSetup:
    """What the diagram hands to a controller block at construction.

    Blocks of the projective family must use only ``n_markers``, timing,
    joint limits, ``on_face`` and ``projective_model``; ``cameras`` and
    ``scenario`` (for a kinematic plant) are there for the calibrated laws.
    """

    n_markers: int
    rate_hz: float
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_limit: np.ndarray
    on_face: np.ndarray
    cameras: tuple = ()
    scenario: object = None
    projective_model: object = None
    extras: dict = field(default_factory=dict)


class ControllerBlock(LeafSystem):
    """Base of every controller block (see the module docstring for ports).

    Subclasses set ``default_gains`` and implement ``compute(obs, goal, q)``
    returning the joint velocity (n,), raising
    :class:`~projservo_drake.status.ControlFault` when they must stop.
    """

    name = "base"
    default_gains: dict = {}
    #: whether the block needs the calibrated cameras / Drake kinematics
    calibrated = False
    #: whether the block needs the identified projective model
    needs_projective_model = False
    #: whether the block reads the TrajectoryGenerator (input ``guidance``)
    needs_generator = False

    def __init__(self, *, setup: ControllerSetup, config, n_joints: int = 6):
        super().__init__()
        self.setup = setup
        self._n = n_joints
        self._N = setup.n_markers
        mine = dict(config.gains.get(self.name, {}))
        unknown = set(mine) - set(self.default_gains)
        if unknown:
            from projservo_drake.errors import ScenarioError

            raise ScenarioError(
                f"controller.gains.{self.name}.{sorted(unknown)[0]}: not a gain of {self.name} "
                f"(known: {', '.join(sorted(self.default_gains)) or 'none'})"
            )
        self.gains = {**self.default_gains, **mine}
        limit = np.asarray(setup.v_limit, float).copy()
        if config.joint_speed_limit_deg_s > 0:
            limit = np.minimum(limit, np.radians(config.joint_speed_limit_deg_s))
        self._v_max = limit
        size = observation_size(self._N)
        self._obs = self.DeclareVectorInputPort("observations", size)
        self._goal = self.DeclareVectorInputPort("goal_observations", size)
        self._q = self.DeclareVectorInputPort("joint_positions", n_joints)
        # state: [qdot (n), status code, step_us, latched]
        self._x = self.DeclareDiscreteState(np.zeros(n_joints + 3))
        period = 1.0 / setup.rate_hz
        self.DeclarePeriodicDiscreteUpdateEvent(period, config.delay_s, self._update)
        ticket = {self.discrete_state_ticket(self._x)}
        self.DeclareVectorOutputPort(
            "joint_velocity_command",
            BasicVector(n_joints),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[:n_joints]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "status",
            BasicVector(2),
            lambda c, o: o.SetFromVector(
                c.get_discrete_state(self._x).get_value()[n_joints : n_joints + 2]
            ),
            prerequisites_of_calc=ticket,
        )

    # -- to be provided by each law -------------------------------------------------
    def compute(self, obs: StereoObservation, goal: StereoObservation, q: np.ndarray):
        """The law: joint velocity (n,) from the observation, goal and joints."""
        raise NotImplementedError(f"{type(self).__name__} must implement compute()")

    def compute_in(self, context, obs, goal, q):
        """Hook for laws that read more inputs than the common three."""
        return self.compute(obs, goal, q)

    # -- shared machinery -------------------------------------------------------------
    def limit_speed(self, qdot: np.ndarray) -> np.ndarray:
        """Uniform scaling so that |qdot_j| <= v_max_j for all j."""
        ratio = float(np.max(np.abs(qdot) / self._v_max))
        return qdot / ratio if ratio > 1.0 else qdot

    def _update(self, context, discrete_state):
        t0 = time.perf_counter()
        n = self._n
        x = context.get_discrete_state(self._x).get_value()
        out = discrete_state.get_mutable_vector(self._x)
        if x[n + 2] > 0.5:  # latched: keep commanding zero
            out.set_value(np.concatenate([np.zeros(n), x[n : n + 1], [0.0], [1.0]]))
            return
        obs = unpack_observation(self._obs.Eval(context), self._N)
        goal = unpack_observation(self._goal.Eval(context), self._N)
        q = np.asarray(self._q.Eval(context), float)
        status = ControllerStatus.OK
        qdot = np.zeros(n)
        if obs.t_capture < 0:
            status = ControllerStatus.NO_OBSERVATION
        elif (
            not _finite_observation(obs)
            or not _finite_observation(goal)
            or not np.all(np.isfinite(q))
        ):
            status = ControllerStatus.NAN_INPUT
        else:
            try:
                qdot = np.asarray(self.compute_in(context, obs, goal, q), float)
                if qdot.shape != (n,) or not np.all(np.isfinite(qdot)):
                    status = ControllerStatus.NAN_INPUT
            except ControlFault as fault:
                status = fault.status
            except (np.linalg.LinAlgError, ValueError, FloatingPointError, ZeroDivisionError):
                status = ControllerStatus.INTERNAL_ERROR
        latched = status not in (ControllerStatus.OK, ControllerStatus.NO_OBSERVATION)
        qdot = np.zeros(n) if status != ControllerStatus.OK else self.limit_speed(qdot)
        step_us = (time.perf_counter() - t0) * 1e6
        out.set_value(np.concatenate([qdot, [float(status), step_us, float(latched)]]))


def _finite_observation(obs: StereoObservation) -> bool:
    return bool(
        np.all(np.isfinite(obs.m1[:, obs.valid1])) and np.all(np.isfinite(obs.m2[:, obs.valid2]))
    )


def stack_valid_rows(obs: StereoObservation, goal: StereoObservation):
    """Masks of the markers usable in each camera (seen now and in the goal)."""
    return obs.valid1 & goal.valid1, obs.valid2 & goal.valid2


class ProjectiveImageLaw(ControllerBlock):
    """Base of image-based laws on the identified projective kinematics.

    The image Jacobians of every modelled marker come from the projective
    model alone (paper [12]-[13]): points ``M(q) = H̄(q) M_home`` at the
    measured joints, operators at Q [25], and the identified cameras. No
    Euclidean calibration is used, so the comparison with the direct laws is
    fair. Gains: ``lambda`` (1/s).
    """

    default_gains = {"lambda": 0.5}
    needs_projective_model = True
    min_points = 4

    def __init__(self, *, setup: ControllerSetup, config, **kw):
        super().__init__(setup=setup, config=config, **kw)
        if setup.projective_model is None:
            raise ValueError(f"{self.name} needs an identified projective model")
        self._model = setup.projective_model
        self._modelled = np.all(np.isfinite(self._model.M_home), axis=0)

    def image_rows(self, obs, goal, q):
        """[(J_c (2 K_c, n), e_c (2 K_c,))] for camera 1 and camera 2."""
        from projservo_drake.projective.kinematics import image_jacobians, point_jacobians

        H_bar, ops = self._model.kinematics.forward_and_operators(q)
        use1, use2 = stack_valid_rows(obs, goal)
        use1, use2 = use1 & self._modelled, use2 & self._modelled
        if np.count_nonzero(use1) + np.count_nonzero(use2) < self.min_points:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        M = H_bar @ self._model.M_home[:, self._modelled]
        J_M = point_jacobians(ops, M)
        index = np.cumsum(self._modelled) - 1
        out = []
        for P, use, m, g in (
            (self._model.stereo.P1, use1, obs.m1, goal.m1),
            (self._model.stereo.P2, use2, obs.m2, goal.m2),
        ):
            k = index[use]
            J = image_jacobians(P, M[:, k], J_M[k]).reshape(-1, self._n)
            out.append((J, (m[:, use] - g[:, use]).T.ravel()))
        return out


class StackedPinv(ProjectiveImageLaw):
    """Stereo IBVS: pseudo-inverse of both cameras' stacked image Jacobians.

    The paper's classical law (a), on the identified projective kinematics.
    """

    name = "stacked_pinv"

    def compute(self, obs, goal, q):
        (J1, e1), (J2, e2) = self.image_rows(obs, goal, q)
        return stacked_pinv_law(np.vstack([J1, J2]), np.concatenate([e1, e2]), self.gains["lambda"])


class BlockwisePinv(ProjectiveImageLaw):
    """Stereo IBVS, block-wise: the mean of the two monocular pseudo-inverse laws.

    The paper's classical law (b), on the identified projective kinematics.
    """

    name = "blockwise_pinv"

    def compute(self, obs, goal, q):
        return blockwise_pinv_law(self.image_rows(obs, goal, q), self.gains["lambda"])


class CalibratedLaw(ControllerBlock):
    """Base of the laws that may use the calibrated rig and the arm's CAD model.

    They use the cameras' calibration and Drake's kinematics of the arm model
    at the measured joints (a calibrated robot), as the paper's law (c) and the
    usual calibrated peers do. Gains: ``lambda`` (1/s).
    """

    default_gains = {"lambda": 0.5}
    calibrated = True
    min_points = 4

    def __init__(self, *, setup: ControllerSetup, config, **kw):
        super().__init__(setup=setup, config=config, **kw)
        from projservo_drake.world import kinematic_plant

        # A scratch plant and context for the model kinematics: overwritten from
        # the joint-position input at every update, never read across updates.
        self._plant, self._tool_body, self._geom = kinematic_plant(setup.scenario)
        self._ctx = self._plant.CreateDefaultContext()

    def marker_kinematics(self, q):
        """Model marker positions p_W (3, N), Jacobians Jv (N, 3, n), tool pose X_WT."""
        plant, ctx = self._plant, self._ctx
        plant.SetPositions(ctx, q)
        X_WT = plant.EvalBodyPoseInWorld(ctx, self._tool_body).GetAsMatrix4()
        p_W = X_WT[:3, :3] @ self._geom.p_TM + X_WT[:3, 3:4]
        Jv = plant.CalcJacobianTranslationalVelocity(
            ctx,
            JacobianWrtVariable.kV,
            self._tool_body.body_frame(),
            self._geom.p_TM,
            plant.world_frame(),
            plant.world_frame(),
        ).reshape(-1, 3, self._n)
        return p_W, Jv, X_WT

    def spatial_jacobian(self, q, p_T):
        """(6, n) Jacobian of [w; v] of the tool point p_T (tool frame), world frame."""
        plant, ctx = self._plant, self._ctx
        plant.SetPositions(ctx, q)
        return plant.CalcJacobianSpatialVelocity(
            ctx,
            JacobianWrtVariable.kV,
            self._tool_body.body_frame(),
            np.asarray(p_T, float),
            plant.world_frame(),
            plant.world_frame(),
        )

    def calibrated_image_rows(self, obs, goal, q, cameras=(0, 1)):
        use = stack_valid_rows(obs, goal)
        if sum(np.count_nonzero(use[c]) for c in cameras) < self.min_points:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        p_W, Jv, _ = self.marker_kinematics(q)
        rows = []
        for c in cameras:
            u = use[c]
            if not np.any(u):
                continue
            cam = self.setup.cameras[c]
            m, g = (obs.m1, goal.m1) if c == 0 else (obs.m2, goal.m2)
            J = (cam.pixel_jacobian(p_W[:, u]) @ Jv[u]).reshape(-1, self._n)
            rows.append((J, (m[:, u] - g[:, u]).T.ravel()))
        return rows

    def triangulated(self, obs):
        """(3, N) calibrated triangulation of the markers seen by both cameras, mask."""
        both = obs.valid_both
        if np.count_nonzero(both) < 3:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        X = np.full((3, obs.n_markers), np.nan)
        c1, c2 = self.setup.cameras
        X[:, both] = euclidean_triangulate(c1.P, c2.P, obs.m1[:, both], obs.m2[:, both])
        return X, both


class StackedPinvCalibrated(CalibratedLaw):
    """Classical stereo IBVS, calibrated: pseudo-inverse of stacked image Jacobians.

    ``qdot = -lambda * pinv(J) (s - s*)`` with ``s`` the pixels of every marker
    seen in both the current and the goal image of each camera, and ``J`` the
    stacked (2 K x 6) image Jacobian computed from the calibrated cameras and
    Drake's kinematics of the arm model at the measured joint positions. A
    calibrated reference for the paper's law (a).
    """

    name = "stacked_pinv_calibrated"

    def compute(self, obs, goal, q):
        rows = self.calibrated_image_rows(obs, goal, q)
        J = np.vstack([r[0] for r in rows])
        e = np.concatenate([r[1] for r in rows])
        return stacked_pinv_law(J, e, self.gains["lambda"])


class MonoIBVS(CalibratedLaw):
    """Monocular IBVS of points with the current interaction matrix (camera 1).

    The classical law of ViSP's and Corke's toolboxes, eye-to-hand: the image
    Jacobian of each point uses its current depth (from the calibrated model),
    ``qdot = -lambda pinv(L_s cVe eJe) (s - s*)``.
    """

    name = "mono_ibvs"

    def compute(self, obs, goal, q):
        ((J, e),) = self.calibrated_image_rows(obs, goal, q, cameras=(0,))
        return stacked_pinv_law(J, e, self.gains["lambda"])


class EuclideanPoints(CalibratedLaw):
    """Servoing of Euclidean 3D points triangulated by the calibrated rig.

    The paper's classical law (c): ``qdot = -lambda pinv(J_X) (X - X*)``.
    """

    name = "euclidean_points"

    def compute(self, obs, goal, q):
        X, both = self.triangulated(obs)
        Xg, both_g = self.triangulated(goal)
        use = both & both_g
        if np.count_nonzero(use) < 3:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        _, Jv, _ = self.marker_kinematics(q)
        return euclidean_points_law(X[:, use], Xg[:, use], Jv[use], self.gains["lambda"])


class PBVS(CalibratedLaw):
    """Pose-based servoing: the tool pose from calibrated stereo, straight to the goal.

    The tool pose is registered (Kabsch) from the triangulated markers to the
    tool's marker model; the error is the rotation vector and the translation
    of the face centre, each decaying at ``lambda``.
    """

    name = "pbvs"

    def compute(self, obs, goal, q):
        X, both = self.triangulated(obs)
        Xg, both_g = self.triangulated(goal)
        if np.count_nonzero(both) < 3 or np.count_nonzero(both_g) < 3:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        p_TM, X_TF = self._geom.p_TM, self._geom.X_TF
        R, t = rigid_registration(p_TM[:, both], X[:, both])
        Rg, tg = rigid_registration(p_TM[:, both_g], Xg[:, both_g])
        c_T = X_TF[:3, 3]
        err = pose_error(R, R @ c_T + t, Rg, Rg @ c_T + tg)
        return pbvs_law(err, self.spatial_jacobian(q, c_T), self.gains["lambda"])


class DirectLaw(ControllerBlock):
    """Base of the paper's direct control (section 5): reads the generator.

    Extra input ``guidance`` (abstract, the TrajectoryGenerator's
    ``guidance_object``): the partition at the current frame and joints, the
    fused rotation and, with ``trajectory.feed_forward``, the reference along
    the profile. A partition that is not ok (markers missing, singular, not
    reachable) latches the block's safety stop. The step time reported
    includes the generator's partition, computed on demand at this update.
    """

    needs_projective_model = True
    needs_generator = True

    def __init__(self, *, setup: ControllerSetup, config, **kw):
        super().__init__(setup=setup, config=config, **kw)
        from projservo_drake.systems.generator import Guidance

        self._guidance = self.DeclareAbstractInputPort(
            "guidance", AbstractValue.Make(Guidance(ControllerStatus.NO_OBSERVATION))
        )

    def compute_in(self, context, obs, goal, q):
        g = self._guidance.Eval(context)
        if g.status == ControllerStatus.NO_OBSERVATION:
            return np.zeros(self._n)
        if g.status != ControllerStatus.OK:
            raise ControlFault(g.status)
        try:
            return self.law(g)
        except DirectControlError as e:
            raise ControlFault(ControllerStatus.INTERNAL_ERROR, str(e)) from None


class DirectThree(DirectLaw):
    """directTHREE [26]-[27]: e = (τ, θr, θp), one gain each, three mechanisms.

    Gains: ``translation``, ``hinge``, ``planar`` (1/s).
    """

    name = "direct_three"
    default_gains = {"translation": 0.5, "hinge": 0.5, "planar": 0.5}

    def law(self, g):
        gains = [self.gains["translation"], self.gains["hinge"], self.gains["planar"]]
        ref = None
        if g.reference is not None:
            ref = Reference(g.reference.e_ref[:3], g.reference.de_ref[:3])
        return direct_three(g.partition, gains, reference=ref)


class DirectTwo(DirectLaw):
    """directTWO [28]-[32]: the two rotations fused, e = (τ, θs).

    Gains: ``translation``, ``rotation`` (1/s). With ``trajectory.visibility_coupling``
    the generator's visibility guard (``Guidance.guard``, control.direct) picks the
    motion: the fused rotation while it keeps the face visible with a margin, else the
    partition's translation, hinge and planar revolution (the rotation gain for both
    angles). The branch is in the generator's logged ``guidance`` vector (slice
    ``guard``), so the log shows what this law did at each frame.
    """

    name = "direct_two"
    default_gains = {"translation": 0.5, "rotation": 0.5}

    def law(self, g):
        gains = [self.gains["translation"], self.gains["rotation"]]
        branch = FusedBranch.FUSED if g.guard is None else g.guard.branch
        ref = None
        if g.reference is not None:
            k = [0, 3] if branch == FusedBranch.FUSED else [0, 1, 2]
            ref = Reference(g.reference.e_ref[k], g.reference.de_ref[k])
        # The generator has fused the rotations already.
        return direct_two(
            g.partition,
            gains,
            g.ops_q,
            reference=ref,
            fused=(g.q_s, g.theta_s),
            branch=branch,
        )


CONTROLLERS: dict[str, type] = {
    cls.name: cls
    for cls in (
        DirectTwo,
        DirectThree,
        StackedPinv,
        BlockwisePinv,
        StackedPinvCalibrated,
        MonoIBVS,
        EuclideanPoints,
        PBVS,
    )
}


def make_controller(name: str, *, setup: ControllerSetup, config) -> ControllerBlock:
    from projservo_drake.errors import ScenarioError

    try:
        cls = CONTROLLERS[name]
    except KeyError:
        known = ", ".join(sorted(CONTROLLERS))
        raise ScenarioError(
            f"controller.name: unknown controller '{name}' (known: {known})"
        ) from None
    return cls(setup=setup, config=config)
