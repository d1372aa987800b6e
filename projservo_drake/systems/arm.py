"""The arm's joint interfaces: what turns a joint-velocity command into motion.

Two kinds (``arm_interface.kind``), with the same ports for the loop (:class:`ArmPorts`):

- ``dynamic``: :func:`add_joint_velocity_interface`: the command is integrated at
  the plant step into a desired state that :func:`add_joint_tracking` (Drake's
  InverseDynamicsController on the 1 kHz MultibodyPlant, gravity and inertia
  compensated) tracks. The identification's trial motions use the same tracking.
- ``kinematic``: :func:`add_kinematic_interface`: :class:`KinematicJoints` makes the
  joints follow the zero-order-held command exactly, in closed form between the
  command's updates, within the joint limits; nothing steps at 1 kHz. The plant
  only gives kinematics, body poses and (through the world's
  MultibodyPositionToGeometryPose) the scene graph's geometry.

:func:`add_arm_interface` picks one from the scenario.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.controllers import InverseDynamicsController
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.primitives import (
    Adder,
    ConstantVectorSource,
    DiscreteTimeIntegrator,
    FirstOrderLowPassFilter,
    Gain,
    Multiplexer,
    Saturation,
)


@dataclass
class ArmPorts:
    """The ports an arm interface gives the loop.

    command: input, joint velocity command (n, rad/s, held by the controller);
    state: output ``[q, v]`` (2 n) of the arm; body_poses: output, the plant's body
    poses (abstract, for the sensors and the monitor); integrator: the
    DiscreteTimeIntegrator of the command (its value is ``q_d - q_start``); tool_pose:
    output, the tool body's pose alone (16, :func:`tool_pose_input`'s layout) when the
    interface gives it (the kinematic one), else None: the loop then connects it, not
    ``body_poses``, to the ideal sensor and the monitor (one vector, not every body's pose).
    """

    command: object
    state: object
    body_poses: object
    integrator: object = None
    tool_pose: object = None


#: Size of a ``tool_pose`` port: X_WT (4, 4) column by column (:func:`tool_pose_input`).
TOOL_POSE_SIZE = 16


def tool_pose_input(context, tool_pose, body_poses, body_index: int) -> np.ndarray:
    """X_WT (4, 4) of a block's pose inputs at ``context``: its ``tool_pose`` input (16, the
    matrix column by column, as Eigen stores it) when that has a value, else body
    ``body_index`` of its ``body_poses`` input (the plant's list of RigidTransform).

    Either way the same values in the same layout as ``RigidTransform.GetAsMatrix4()`` (a
    column-major array): the one vector costs a microsecond where the list of every body's
    pose costs ten.
    """
    if tool_pose.HasValue(context):
        return tool_pose.Eval(context).reshape(4, 4, order="F")
    return body_poses.Eval(context)[body_index].GetAsMatrix4()


def add_joint_tracking(builder, world, arm_config, desired_state_port):
    """InverseDynamicsController of the arm tracking ``desired_state_port`` ([q, v]).

    Gravity and inertia compensated; PD(I) gains of ``arm_config``
    (:class:`~projservo_drake.scenario.ArmInterfaceConfig`). Returns the controller.
    """
    plant = world.plant
    n = plant.num_positions()
    a = arm_config
    idc = builder.AddSystem(
        InverseDynamicsController(
            plant,
            kp=np.full(n, a.kp),
            ki=np.full(n, a.ki),
            kd=np.full(n, a.kd),
            has_reference_acceleration=False,
        )
    )
    idc.set_name("inverse_dynamics")
    builder.Connect(desired_state_port, idc.get_input_port_desired_state())
    builder.Connect(plant.get_state_output_port(world.arm), idc.get_input_port_estimated_state())
    builder.Connect(idc.get_output_port_control(), plant.get_actuation_input_port(world.arm))
    return idc


def add_joint_velocity_interface(
    builder, world, arm_config, *, q_start, step_s: float, joint_lag_s: float = 0.0
) -> ArmPorts:
    """Joint-velocity interface: command -> integrated desired state -> tracked plant.

    The command (n, rad/s) is integrated at ``step_s`` (the plant step) into
    ``q_d = q_start + ∫ qdot``; the desired state ``[q_d, qdot]`` is tracked by
    :func:`add_joint_tracking`. The integrator starts at zero and ``q_start`` is
    added to it, so the diagram's default context starts at rest at ``q_start``
    (set the plant's default positions to it too). With ``joint_lag_s`` > 0 the
    command first passes a first-order lag (the joints track the commanded
    velocity with that time constant).

    ``q_d`` stays within the arm's joint limits, as the kinematic interface's joints do: the
    integrator's input, which is also the desired velocity, is the command plus
    ``(sat(q_d) - q_d) / step_s``: a joint commanded into its limit is held there with zero
    desired velocity (its integrator does not wind up) and moves back as soon as the command
    reverses. Without it the tracking error of a joint blocked at its limit grew without bound,
    and the inverse dynamics' coupling torques swung the other joints (a joint at +1 rad/s into
    its limit for 4 s turned a joint commanded to hold still by 130°). Within the limits the
    correction is exactly 0 and changes nothing.
    """
    plant = world.plant
    n = plant.num_positions()
    entry = builder.AddSystem(Adder(1, n))  # a pass-through: the interface's command input
    entry.set_name("joint_velocity_command")
    command = entry.get_output_port(0)
    if joint_lag_s > 0:
        lag = builder.AddSystem(FirstOrderLowPassFilter(joint_lag_s, n))
        lag.set_name("joint_velocity_lag")
        builder.Connect(command, lag.get_input_port(0))
        command = lag.get_output_port(0)
    integrator = builder.AddSystem(DiscreteTimeIntegrator(n, step_s))
    integrator.set_name("velocity_integrator")
    start = builder.AddSystem(ConstantVectorSource(np.asarray(q_start, float)))
    start.set_name("q_start")
    q_d = builder.AddSystem(Adder(2, n))
    q_d.set_name("q_desired")
    desired = builder.AddSystem(Multiplexer([n, n]))
    desired.set_name("desired_state")
    # Anti-windup at the joint limits: u = command + (sat(q_d) - q_d) / step_s, the
    # difference taken first (exactly 0 within the limits, so that u is the command itself).
    limited = builder.AddSystem(Saturation(world.q_lower, world.q_upper))
    limited.set_name("q_desired_within_limits")
    negate = builder.AddSystem(Gain(-1.0, n))
    excess = builder.AddSystem(Adder(2, n))
    back = builder.AddSystem(Gain(1.0 / step_s, n))
    u = builder.AddSystem(Adder(2, n))
    for system, name in ((negate, "q_desired_negated"), (excess, "q_desired_excess"),
                         (back, "anti_windup"), (u, "integrated_rate")):  # fmt: skip
        system.set_name(name)
    builder.Connect(start.get_output_port(), q_d.get_input_port(0))
    builder.Connect(integrator.get_output_port(0), q_d.get_input_port(1))
    builder.Connect(q_d.get_output_port(0), limited.get_input_port())
    builder.Connect(q_d.get_output_port(0), negate.get_input_port())
    builder.Connect(limited.get_output_port(), excess.get_input_port(0))
    builder.Connect(negate.get_output_port(), excess.get_input_port(1))
    builder.Connect(excess.get_output_port(0), back.get_input_port())
    builder.Connect(command, u.get_input_port(0))
    builder.Connect(back.get_output_port(), u.get_input_port(1))
    builder.Connect(u.get_output_port(0), integrator.get_input_port(0))
    builder.Connect(limited.get_output_port(), desired.get_input_port(0))
    builder.Connect(u.get_output_port(0), desired.get_input_port(1))  # 0 into a limit
    add_joint_tracking(builder, world, arm_config, desired.get_output_port(0))
    return ArmPorts(
        command=entry.get_input_port(0),
        state=plant.get_state_output_port(world.arm),
        body_poses=plant.get_body_poses_output_port(),
        integrator=integrator,
    )


class KinematicJoints(LeafSystem):
    """Joints that follow a zero-order-held velocity command exactly (a kinematic arm).

    Input ``command`` (n, rad/s). Outputs ``state`` (``[q, v]``, 2 n), ``positions``
    (n), ``body_poses`` (abstract list of RigidTransform, as the plant's port) and, given
    ``tool_body_index``, ``tool_pose`` (that body's pose alone, :data:`TOOL_POSE_SIZE`,
    :func:`tool_pose_input`'s layout).

    Discrete state ``[q_k (n), w_k (n), t_k]``: the joints at the last update and the
    velocity then. The update runs at the command's update times (``period``,
    ``offset``: the controller's frame rate and delay), where Drake's simultaneous
    updates still read the command that was held since ``t_k``; it integrates that
    command over ``[t_k, t]``. Between updates the outputs are the closed form for
    the command now held (direct feedthrough of ``command``): with no lag
    ``q(t) = q_k + u (t - t_k)``; with a first-order lag of time constant ``lag_s``
    the velocity is ``w(t) = u + (w_k - u) e^(-Δ/τ)`` and
    ``q(t) = q_k + u Δ + (w_k - u) τ (1 - e^(-Δ/τ))``. Each joint stops at its
    limits (velocity 0 there). The command must change only at those update times:
    every controller block holds its command between them.
    """

    def __init__(
        self, *, plant, q_start, q_lower, q_upper, period, offset, lag_s=0.0, tool_body_index=None
    ):
        super().__init__()
        n = len(q_start)
        self._n = n
        self._lo = np.asarray(q_lower, float)
        self._hi = np.asarray(q_upper, float)
        # q strictly inside its limits: (sign q - bound).min() > 0 with rows [q - lo, hi - q]
        # (one test for both: a difference of two doubles is > 0 exactly when x > y).
        self._sign = np.array([[1.0], [-1.0]])
        self._bound = np.stack([self._lo, -self._hi])
        self._lo_list, self._hi_list = self._lo.tolist(), self._hi.tolist()
        self._tau = float(lag_s)
        self._plant = plant
        # A scratch context of the (not simulated) plant, for the body poses only: written
        # from this system's own output in every calc, never read across calcs.
        self._plant_ctx = plant.CreateDefaultContext()
        self._body_poses = plant.get_body_poses_output_port()
        self._u = self.DeclareVectorInputPort("command", n)
        x0 = np.concatenate([np.asarray(q_start, float), np.zeros(n), [0.0]])
        self._x = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period, offset, self._update)
        prereq = {
            self.discrete_state_ticket(self._x),
            self.input_port_ticket(self._u.get_index()),
            self.time_ticket(),
        }
        self._state_port = self.DeclareVectorOutputPort(
            "state", BasicVector(2 * n), self._calc_state, prerequisites_of_calc=prereq
        )
        self.DeclareVectorOutputPort(
            "positions",
            BasicVector(n),
            lambda c, o: o.SetFromVector(self._state_port.Eval(c)[:n]),
            prerequisites_of_calc=prereq,
        )
        self.DeclareAbstractOutputPort(
            "body_poses",
            lambda: AbstractValue.Make([RigidTransform()] * plant.num_bodies()),
            self._calc_poses,
            prerequisites_of_calc=prereq,
        )
        if tool_body_index is not None:
            self._tool_body = plant.get_body(BodyIndex(int(tool_body_index)))
            self.DeclareVectorOutputPort(
                "tool_pose",
                BasicVector(TOOL_POSE_SIZE),
                self._calc_tool_pose,
                prerequisites_of_calc=prereq,
            )

    def advance(self, q, w, u, dt):
        """(q, w) after ``dt`` s of command ``u`` from joints ``q`` moving at ``w``."""
        if self._tau > 0:
            decay = math.exp(-dt / self._tau)
            w_new = u + (w - u) * decay
            q_new = q + u * dt + (w - u) * self._tau * (1.0 - decay)
        else:
            w_new = u
            q_new = q + u * dt
        if (self._sign * q_new - self._bound).min() > 0:
            return q_new, w_new  # the usual case: no joint at a limit (none NaN either)
        at_limit = (q_new <= self._lo) | (q_new >= self._hi)
        q_new = np.clip(q_new, self._lo, self._hi)
        return q_new, np.where(at_limit, 0.0, w_new)

    def _calc_state(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        n = self._n
        u = self._u.Eval(context)
        if self._tau == 0:
            # advance() without a lag, in floats (the same two roundings a joint, q + u dt):
            # the usual case, no joint reaching a limit, in a few Python operations.
            xl, ul = x.tolist(), u.tolist()
            dt = context.get_time() - xl[2 * n]
            state = [q + v * dt for q, v in zip(xl, ul)]  # (zip: the n joints of q_k)
            for lo, q, hi in zip(self._lo_list, state, self._hi_list):
                if not lo < q < hi:
                    break
            else:
                state.extend(ul)
                output.SetFromVector(state)
                return
        q, w = self.advance(x[:n], x[n : 2 * n], u, context.get_time() - x[2 * n])
        output.SetFromVector(np.concatenate([q, w]))

    def _calc_poses(self, context, value):
        q = self._state_port.Eval(context)[: self._n]
        self._plant.SetPositions(self._plant_ctx, q)
        # Copied as an AbstractValue (C++), not through a Python list of RigidTransforms.
        value.SetFrom(self._body_poses.EvalAbstract(self._plant_ctx))

    def _calc_tool_pose(self, context, output):
        # The body's entry of the body poses (MultibodyPlant's body_poses port copies
        # EvalBodyPoseInWorld of each body), without the others.
        self._plant.SetPositions(self._plant_ctx, self._state_port.Eval(context)[: self._n])
        X_WT = self._plant.EvalBodyPoseInWorld(self._plant_ctx, self._tool_body).GetAsMatrix4()
        output.SetFromVector(X_WT.ravel(order="F"))

    def _update(self, context, discrete_state):
        # [q, w] now is the state output's value (cached when the controller, updated at the
        # same time, has read the joints), then t_k.
        x = discrete_state.get_mutable_vector(self._x).get_mutable_value()
        x[:-1] = self._state_port.Eval(context)
        x[-1] = context.get_time()


def add_kinematic_interface(
    builder, world, *, q_start, period: float, offset: float, joint_lag_s: float = 0.0
) -> ArmPorts:
    """A kinematic arm (:class:`KinematicJoints`) in a kinematic world; returns its ports.

    period, offset: when the command changes (the controller's frame period and delay).
    """
    if not world.kinematic:
        raise ValueError("a kinematic arm interface needs a world built with kinematic=True")
    joints = builder.AddSystem(
        KinematicJoints(
            plant=world.plant,
            q_start=q_start,
            q_lower=world.q_lower,
            q_upper=world.q_upper,
            period=period,
            offset=offset,
            lag_s=joint_lag_s,
            tool_body_index=world.tool_body.index(),
        )
    )
    joints.set_name("kinematic_joints")
    builder.Connect(joints.GetOutputPort("positions"), world.positions_input)
    return ArmPorts(
        command=joints.GetInputPort("command"),
        state=joints.GetOutputPort("state"),
        body_poses=joints.GetOutputPort("body_poses"),
        tool_pose=joints.GetOutputPort("tool_pose"),
    )


def add_arm_interface(builder, world, scenario, *, q_start) -> ArmPorts:
    """The scenario's arm interface (``arm_interface.kind``) at ``q_start``."""
    if scenario.arm_interface.kind == "kinematic":
        return add_kinematic_interface(
            builder,
            world,
            q_start=q_start,
            period=1.0 / scenario.sensor.rate_hz,
            offset=scenario.controller.delay_s,
            joint_lag_s=scenario.faults.joint_lag_s,
        )
    world.plant.SetDefaultPositions(world.arm, q_start)
    return add_joint_velocity_interface(
        builder,
        world,
        scenario.arm_interface,
        q_start=q_start,
        step_s=scenario.plant_step_s,
        joint_lag_s=scenario.faults.joint_lag_s,
    )
