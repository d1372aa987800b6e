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
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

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

    def __init__(self, *, setup: ControllerSetup, config, n_joints: int = 6):
        super().__init__()
        self.setup = setup
        self._n = n_joints
        self._N = setup.n_markers
        unknown = set(config.gains) - set(self.default_gains)
        if unknown:
            from projservo_drake.errors import ScenarioError

            raise ScenarioError(
                f"controller.gains.{sorted(unknown)[0]}: not a gain of {self.name} "
                f"(known: {', '.join(sorted(self.default_gains)) or 'none'})"
            )
        self.gains = {**self.default_gains, **config.gains}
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
        raise NotImplementedError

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
                qdot = np.asarray(self.compute(obs, goal, q), float)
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


class StackedPinvCalibrated(ControllerBlock):
    """Classical stereo IBVS, calibrated: pseudo-inverse of stacked image Jacobians.

    ``qdot = -lambda * pinv(J) (s - s*)`` with ``s`` the pixels of every marker
    seen in both the current and the goal image of each camera, and ``J`` the
    stacked (2 K x 6) image Jacobian computed from the calibrated cameras and
    Drake's kinematics of the arm model at the measured joint positions. A
    comparison law (the paper's section 6, law (a), with calibration).

    Gains: ``lambda`` (1/s). Needs at least 4 marker observations.
    """

    name = "stacked_pinv_calibrated"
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

    def compute(self, obs, goal, q):
        use1, use2 = stack_valid_rows(obs, goal)
        if np.count_nonzero(use1) + np.count_nonzero(use2) < self.min_points:
            raise ControlFault(ControllerStatus.MARKERS_MISSING)
        plant, ctx = self._plant, self._ctx
        plant.SetPositions(ctx, q)
        frame_T = self._tool_body.body_frame()
        X_WT = plant.EvalBodyPoseInWorld(ctx, self._tool_body).GetAsMatrix4()
        p_W = X_WT[:3, :3] @ self._geom.p_TM + X_WT[:3, 3:4]
        Jv = plant.CalcJacobianTranslationalVelocity(
            ctx,
            JacobianWrtVariable.kV,
            frame_T,
            self._geom.p_TM,
            plant.world_frame(),
            plant.world_frame(),
        ).reshape(-1, 3, self._n)
        rows, errs = [], []
        for cam, use, m, g in (
            (self.setup.cameras[0], use1, obs.m1, goal.m1),
            (self.setup.cameras[1], use2, obs.m2, goal.m2),
        ):
            if not np.any(use):
                continue
            Jp = cam.pixel_jacobian(p_W[:, use])  # (K, 2, 3)
            rows.append((Jp @ Jv[use]).reshape(-1, self._n))
            errs.append((m[:, use] - g[:, use]).T.ravel())
        J = np.vstack(rows)
        e = np.concatenate(errs)
        return -self.gains["lambda"] * (np.linalg.pinv(J, rcond=1e-6) @ e)


CONTROLLERS: dict[str, type] = {
    StackedPinvCalibrated.name: StackedPinvCalibrated,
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
