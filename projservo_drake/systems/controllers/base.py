"""The controller block contract, its base class and the adapter for plain systems.

Every controller block, built-in or a user's own, is a Drake System with:

- inputs ``observations`` and ``goal_observations`` (stereo observation vectors of
  size ``6 N + 1``, :mod:`projservo_drake.observations`) and ``joint_positions``
  (n, rad); a block whose class sets ``needs_generator`` also has the abstract
  input ``guidance`` (:class:`~projservo_drake.systems.generator.Guidance`, the
  paper's partition at the frame);
- outputs ``joint_velocity_command`` (n, rad/s) and ``status``
  (``[code, step_us]``, code a :class:`~projservo_drake.status.ControllerStatus`).

Class attributes the diagram reads (behaviour by attribute, never by name):

- ``default_gains``: ``{gain: value}``; a scenario's ``controller.gains.<law>``
  overrides some of them, unknown names are refused;
- ``needs_projective_model``: the block needs the identified projective arm model
  (``setup.projective_model``): the run identifies it first (or loads it);
- ``needs_generator``: the diagram adds the TrajectoryGenerator (partition,
  visibility, fused rotation) and connects its ``guidance`` output;
- ``calibrated``: the block uses the calibrated cameras (``setup.cameras``) and
  the arm's CAD kinematics (``setup.models``): tables say so;
- ``uses_fused_guard``: the block follows directTWO's visibility guard, so the
  run's metrics count ``guarded_frames``.

Constructor: ``Block(setup=ControllerSetup, config=ControllerConfig)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from operator import truediv

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    PortDataType,
)

from projservo_drake import laws
from projservo_drake.errors import ScenarioError
from projservo_drake.observations import StereoObservation, observation_size, unpack_observation
from projservo_drake.status import ControlFault, ControllerStatus


@dataclass
class ControllerSetup:
    """What the diagram hands to a controller block at construction.

    Blocks of the projective family must use only ``n_markers``, timing,
    joint limits, ``on_face`` and ``projective_model``; ``cameras`` (the rig's
    calibration, taken before any ``faults`` bump) and ``models`` (the arm and
    tool files, for Drake kinematics of the CAD model) are there for the
    calibrated laws. ``scenario`` is the resolved scenario, for a user's law that
    needs more; built-in laws do not read it.
    """

    n_markers: int
    rate_hz: float
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_limit: np.ndarray
    on_face: np.ndarray
    cameras: tuple = ()
    models: object = None
    projective_model: object = None
    scenario: object = None
    n_joints: int = 6
    # The law's name as the scenario gives it (gains are looked up under it).
    law_name: str = ""
    extras: dict = field(default_factory=dict)


def _gains_for(cls, name: str, config) -> dict:
    mine = dict(config.gains.get(name, {})) if config is not None else {}
    defaults = dict(getattr(cls, "default_gains", {}))
    unknown = set(mine) - set(defaults)
    if unknown:
        raise ScenarioError(
            f"controller.gains.{name}.{sorted(unknown)[0]}: not a gain of {name} "
            f"(known: {', '.join(sorted(defaults)) or 'none'})"
        )
    return {**defaults, **mine}


def _speed_limit(setup: ControllerSetup, config) -> np.ndarray:
    limit = np.asarray(setup.v_limit, float).copy()
    if config is not None and config.joint_speed_limit_deg_s > 0:
        limit = np.minimum(limit, np.radians(config.joint_speed_limit_deg_s))
    return limit


def limit_speed(qdot: np.ndarray, v_max: np.ndarray) -> np.ndarray:
    """Uniform scaling so that |qdot_j| <= v_max_j for all j (direction kept)."""
    ratio = (np.abs(qdot) / v_max).max()
    return qdot / ratio if ratio > 1.0 else qdot


class ControllerBlock(LeafSystem):
    """Base of every controller block: ports, timing and safety around a law.

    A subclass sets ``default_gains`` (and the attributes of the module
    docstring) and implements :meth:`compute` ``(obs, goal, q) -> qdot``; it
    raises :class:`~projservo_drake.status.ControlFault` when it must stop.
    The base class does the rest:

    - ports: declares the common inputs and outputs (and ``guidance`` when
      ``needs_generator``);
    - timing and zero-order hold: one periodic discrete update per sensor frame,
      ``config.delay_s`` after it (the computation delay); the command is held in
      discrete state until the next update;
    - safety latch: no capture yet commands zero and waits; missing markers, a
      singular or unreachable mechanism (a ControlFault), a non-finite input, a
      non-finite or wrongly shaped result or any exception the law raises command
      zero velocity from then on (run status ``stopped_unsafe``; an exception is
      ``internal_error``, reported in one line on stderr); it never emits a NaN;
    - speed limit: the joint velocity is scaled uniformly so that no joint exceeds
      the arm's limit or ``config.joint_speed_limit_deg_s``;
    - timing of the law: the wall time of each update (µs) on the ``status`` port.

    ``self.gains`` holds the defaults updated by ``config.gains[<law name>]``;
    ``self.setup`` the :class:`ControllerSetup`. A law with memory declares its
    own discrete state in ``__init__`` and overrides :meth:`compute_step`,
    which receives the mutable ``discrete_state`` (state persists between frames
    only there, never in Python attributes).
    """

    #: the law's name in tables and scenarios (the diagram sets it on the system)
    name = "base"
    default_gains: dict = {}
    calibrated = False
    needs_projective_model = False
    needs_generator = False
    uses_fused_guard = False

    def __init__(self, *, setup: ControllerSetup, config, n_joints: int | None = None):
        super().__init__()
        self.law_name = setup.law_name or self.name
        self.setup = setup
        n = int(n_joints or setup.n_joints)
        self._n = n
        self._N = setup.n_markers
        self.gains = _gains_for(type(self), self.law_name, config)
        self._v_max = _speed_limit(setup, config)
        # The speed limit in floats (limit_speed's result) when every limit is a positive float.
        fast = self._v_max.shape == (n,) and bool(np.all(self._v_max > 0.0))
        self._v_max_list = self._v_max.tolist() if fast else None
        size = observation_size(self._N)
        self._obs = self.DeclareVectorInputPort("observations", size)
        self._goal = self.DeclareVectorInputPort("goal_observations", size)
        self._goal_key, self._goal_memo = None, None
        self._q = self.DeclareVectorInputPort("joint_positions", n)
        self._guidance = None
        if self.needs_generator:
            from projservo_drake.systems.generator import Guidance

            self._guidance = self.DeclareAbstractInputPort(
                "guidance", AbstractValue.Make(Guidance(ControllerStatus.NO_OBSERVATION))
            )
        # state: [qdot (n), status code, step_us, latched]
        self._x = self.DeclareDiscreteState(np.zeros(n + 3))
        period = 1.0 / setup.rate_hz
        delay = 0.0 if config is None else config.delay_s
        self.DeclarePeriodicDiscreteUpdateEvent(period, delay, self._update)
        ticket = {self.discrete_state_ticket(self._x)}
        self.DeclareVectorOutputPort(
            "joint_velocity_command",
            BasicVector(n),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[:n]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "status",
            BasicVector(2),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[n : n + 2]),
            prerequisites_of_calc=ticket,
        )

    # -- to be provided by each law -------------------------------------------------
    def compute(self, obs: StereoObservation, goal: StereoObservation, q: np.ndarray):
        """The law: joint velocity (n,) from the observation, goal and joints."""
        raise NotImplementedError(f"{type(self).__name__} must implement compute()")

    def compute_in(self, context, obs, goal, q):
        """Hook for laws that read more inputs than the common three (e.g. ``guidance``)."""
        return self.compute(obs, goal, q)

    def compute_step(self, context, discrete_state, obs, goal, q):
        """Hook for laws with memory: may write their own groups of ``discrete_state``."""
        return self.compute_in(context, obs, goal, q)

    def guidance(self, context):
        """The generator's Guidance at this update (blocks with ``needs_generator``)."""
        return self._guidance.Eval(context)

    # -- shared machinery -------------------------------------------------------------
    def limit_speed(self, qdot: np.ndarray) -> np.ndarray:
        """Uniform scaling so that |qdot_j| <= v_max_j for all j (:func:`limit_speed`; a finite
        float (n,) command in Python floats, the same result without numpy's cost per call)."""
        v = self._v_max_list
        if (
            v is not None
            and type(qdot) is np.ndarray
            and qdot.dtype == np.float64
            and qdot.ndim == 1
        ):
            x = qdot.tolist()
            if len(x) == len(v) and math.isfinite(sum(x)):
                ratio = max(map(truediv, map(abs, x), v))
                return qdot / ratio if ratio > 1.0 else qdot
        return limit_speed(qdot, self._v_max)

    def _goal_observation(self, x):
        """(unpack_observation of the goal port's vector x, whether its seen pixels are finite),
        memoized on x's content (the goal images are constant over a run)."""
        key = x.tobytes()
        if key != self._goal_key:
            goal = unpack_observation(np.array(x, dtype=float), self._N)
            for a in (goal.m1, goal.m2, goal.valid1, goal.valid2):
                a.flags.writeable = False  # shared by the frames of a run: a law reads it
            self._goal_memo, self._goal_key = (goal, _finite_observation(goal)), key
        return self._goal_memo

    def _update(self, context, discrete_state):
        t0 = time.perf_counter()
        n = self._n
        x = context.get_discrete_state(self._x).get_value()
        out = discrete_state.get_mutable_vector(self._x)
        if x[n + 2] > 0.5:  # latched: keep commanding zero
            out.set_value(np.concatenate([np.zeros(n), x[n : n + 1], [0.0], [1.0]]))
            return
        obs = unpack_observation(self._obs.Eval(context), self._N)
        goal, goal_finite = self._goal_observation(self._goal.Eval(context))
        q = self._q.Eval(context)  # (a float64 array: the port's vector)
        status = ControllerStatus.OK
        qdot = None
        if obs.t_capture < 0:
            status = ControllerStatus.NO_OBSERVATION
        elif not (goal_finite and _finite_observation(obs) and _finite(q)):
            status = ControllerStatus.NAN_INPUT
        else:
            try:
                qdot = _command(
                    self, context, self.compute_step(context, discrete_state, obs, goal, q), n
                )
                if qdot is None:
                    status = ControllerStatus.NAN_INPUT
            except ControlFault as fault:
                status = fault.status
            # (SystemExit too: a law that calls sys.exit() must not end the run without its log)
            except (Exception, SystemExit) as e:  # noqa: BLE001  (a law's bug stops the arm)
                status = ControllerStatus.INTERNAL_ERROR
                report_law_exception(self, context.get_time(), e)
        if status == ControllerStatus.OK:
            y = self.limit_speed(qdot).tolist()
            y += (float(status), (time.perf_counter() - t0) * 1e6, 0.0)
        else:
            latched = status != ControllerStatus.NO_OBSERVATION
            y = [0.0] * n
            y += (float(status), (time.perf_counter() - t0) * 1e6, float(latched))
        out.set_value(y)


def _label(system) -> str:
    """The law a block's message names: the wrapped law's for the guard of a plain System."""
    return getattr(system, "law_label", None) or system.get_name()


def _command(system, context, raw, n: int):
    """The law's result as a finite float (n,) command, or None after one line on stderr saying
    what was wrong (non-finite values, a shape, None, complex values)."""
    if type(raw) is np.ndarray and raw.dtype == np.float64 and raw.shape == (n,):
        if _finite(raw):
            return raw
    problem = None
    if raw is None:
        problem = "None"
    elif np.iscomplexobj(raw):
        problem = "complex values"
    elif np.asarray(raw).dtype == bool:
        problem = "booleans"
    else:
        qdot = np.asarray(raw, float)
        if qdot.shape != (n,):
            problem = f"an array of shape {qdot.shape} (expected ({n},))"
        elif _finite(qdot):
            return qdot
        else:  # from inputs the block checked finite: the law's own NaN or inf
            problem = "non-finite values"
    if problem is not None:
        import sys

        line = (
            f"the controller {_label(system)!r} returned {problem} at "
            f"t = {context.get_time():.3f} s; the arm is stopped (controller status nan_input)"
        )
        print(f"projservo: {line}", file=sys.stderr)
        note_stop(system, line)
    return None


#: The attribute a block that stopped the arm keeps its first reason in (the line it printed):
#: the run's ``metrics.json`` ``error`` (simulate.collect), which a sweep's row and run folder
#: keep too (a worker's stderr is not kept).
STOP_MESSAGE = "_projservo_stop_message"


def note_stop(system, line: str) -> None:
    """Keeps ``line`` as ``system``'s reason for stopping the arm, unless it has one."""
    if getattr(system, STOP_MESSAGE, None) is None:
        try:
            setattr(system, STOP_MESSAGE, line)
        except AttributeError:  # a system that takes no attributes: the stderr line stays
            pass


def report_law_exception(system, t: float, e: Exception) -> None:
    """One line on stderr when a law raised (the block latches ``internal_error``: the arm
    stops, the run ends ``stopped_unsafe`` and keeps its results); the traceback with
    ``PROJSERVO_DEBUG=1``."""
    import os
    import sys
    import traceback

    line = (
        f"the controller {_label(system)!r} raised {type(e).__name__}: {e} at "
        f"t = {t:.3f} s; the arm is stopped (controller status internal_error)"
    )
    print(f"projservo: {line}", file=sys.stderr)
    note_stop(system, " | ".join(line.splitlines()))
    if os.environ.get("PROJSERVO_DEBUG"):
        traceback.print_exception(e, file=sys.stderr)


def _finite(x: np.ndarray) -> bool:
    """np.isfinite(x).all(), one reduction when it is (the sum of finite values may overflow:
    then the elementwise test)."""
    return math.isfinite(x.sum()) or bool(np.isfinite(x).all())


def _finite_observation(obs: StereoObservation) -> bool:
    """Whether the pixels of the seen markers are finite."""
    if math.isfinite(obs.m1.sum()) and math.isfinite(obs.m2.sum()):  # (the usual case)
        return True
    return bool(
        np.all(np.isfinite(obs.m1[:, obs.valid1])) and np.all(np.isfinite(obs.m2[:, obs.valid2]))
    )


def stack_valid_rows(obs: StereoObservation, goal: StereoObservation):
    """Masks of the markers usable in each camera (seen now and in the goal)."""
    return obs.valid1 & goal.valid1, obs.valid2 & goal.valid2


class CommandGuard(LeafSystem):
    """The base class's timing and safety for a system that is not a ControllerBlock.

    Input ``command`` (n, the wrapped system's ``joint_velocity_command``),
    ``observations`` (to tell "no capture yet" from a fault).
    Outputs ``joint_velocity_command`` (n) and ``status`` (``[code, step_us]``).
    Samples the command once per frame, ``delay_s`` after it, and holds it; a
    non-finite or wrongly shaped command latches zero velocity (``nan_input``),
    an exception raised while computing it ``internal_error``; applies the speed
    limit. ``step_us`` is the wall time of that evaluation (the wrapped
    system's computation, when its output is computed on demand).
    """

    def __init__(self, *, n: int, n_markers: int, rate_hz: float, delay_s: float, v_max):
        super().__init__()
        self._n = n
        self._N = n_markers
        self._v_max = np.asarray(v_max, float)
        self._cmd = self.DeclareVectorInputPort("command", n)
        self._obs = self.DeclareVectorInputPort("observations", observation_size(n_markers))
        self._x = self.DeclareDiscreteState(np.zeros(n + 3))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, delay_s, self._update)
        ticket = {self.discrete_state_ticket(self._x)}
        self.DeclareVectorOutputPort(
            "joint_velocity_command",
            BasicVector(n),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[:n]),
            prerequisites_of_calc=ticket,
        )
        self.DeclareVectorOutputPort(
            "status",
            BasicVector(2),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).get_value()[n : n + 2]),
            prerequisites_of_calc=ticket,
        )

    def _update(self, context, discrete_state):
        n = self._n
        x = context.get_discrete_state(self._x).get_value()
        out = discrete_state.get_mutable_vector(self._x)
        if x[n + 2] > 0.5:
            out.set_value(np.concatenate([np.zeros(n), x[n : n + 1], [0.0], [1.0]]))
            return
        t0 = time.perf_counter()
        status = ControllerStatus.OK
        qdot = np.zeros(n)
        if self._obs.Eval(context)[-1] < 0:
            status = ControllerStatus.NO_OBSERVATION
        else:
            try:
                qdot = _command(self, context, self._cmd.Eval(context), n)
                if qdot is None:
                    qdot, status = np.zeros(n), ControllerStatus.NAN_INPUT
            except ControlFault as fault:
                status = fault.status
            # (SystemExit too: a law that calls sys.exit() must not end the run without its log)
            except (Exception, SystemExit) as e:  # noqa: BLE001  (a law's bug stops the arm)
                status = ControllerStatus.INTERNAL_ERROR
                report_law_exception(self, context.get_time(), e)
        step_us = (time.perf_counter() - t0) * 1e6
        latched = status not in (ControllerStatus.OK, ControllerStatus.NO_OBSERVATION)
        qdot = np.zeros(n) if status != ControllerStatus.OK else limit_speed(qdot, self._v_max)
        out.set_value(np.concatenate([qdot, [float(status), step_us, float(latched)]]))


#: inputs a wrapped system may declare (it gets those it declares)
CONTROLLER_INPUTS = ("observations", "goal_observations", "joint_positions", "guidance")


class LeafSystemController(Diagram):
    """Any System with the controller ports, given the base class's timing and safety.

    ``system``: a LeafSystem (or Diagram) with the output
    ``joint_velocity_command`` (n) and any of the inputs
    ``observations``, ``goal_observations``, ``joint_positions`` (vector, sizes as
    for a ControllerBlock) and ``guidance`` (abstract, with ``needs_generator``).
    The wrapped system's command passes a :class:`CommandGuard` (zero-order hold
    at the frame rate ``delay_s`` after each frame, NaN latch, speed limit,
    ``status``), so the adapted block behaves as a built-in one. The class
    attributes of the wrapped system's class (``default_gains``,
    ``needs_projective_model``, ``needs_generator``, ``calibrated``) are copied.
    """

    def __init__(self, system, *, setup: ControllerSetup, config, name: str = ""):
        super().__init__()
        cls = type(system)
        label = name or cls.__qualname__
        for attr in ("default_gains", "needs_projective_model", "needs_generator", "calibrated"):
            setattr(self, attr, getattr(cls, attr, ControllerBlock.__dict__[attr]))
        self.uses_fused_guard = getattr(cls, "uses_fused_guard", False)
        self.law_name = label
        self.wrapped = system
        n = setup.n_joints
        check_ports(system, label, n=n, n_markers=setup.n_markers, wrapped=True)
        builder = DiagramBuilder()
        builder.AddSystem(system)
        guard = builder.AddSystem(
            CommandGuard(
                n=n,
                n_markers=setup.n_markers,
                rate_hz=setup.rate_hz,
                delay_s=0.0 if config is None else config.delay_s,
                v_max=_speed_limit(setup, config),
            )
        )
        guard.set_name("command_guard")
        guard.law_label = label  # its messages name the law, not the guard
        builder.Connect(
            system.GetOutputPort("joint_velocity_command"), guard.GetInputPort("command")
        )
        builder.ExportInput(guard.GetInputPort("observations"), "observations")
        for k in range(system.num_input_ports()):
            port = system.get_input_port(k)
            if port.get_name() == "observations":
                builder.ConnectInput("observations", port)
            else:
                builder.ExportInput(port, port.get_name())
        for port_name in ("goal_observations", "joint_positions"):
            if not system.HasInputPort(port_name):
                # Declared anyway, so that the diagram can connect every block the same way.
                src = builder.AddSystem(_Sink(_size(port_name, n, setup.n_markers)))
                builder.ExportInput(src.get_input_port(0), port_name)
        builder.ExportOutput(
            guard.GetOutputPort("joint_velocity_command"), "joint_velocity_command"
        )
        builder.ExportOutput(guard.GetOutputPort("status"), "status")
        builder.BuildInto(self)


class _Sink(LeafSystem):
    def __init__(self, size: int):
        super().__init__()
        self.DeclareVectorInputPort("u", size)


def _size(port_name: str, n: int, n_markers: int) -> int:
    return n if port_name == "joint_positions" else observation_size(n_markers)


def check_ports(system, label: str, *, n: int, n_markers: int, wrapped: bool = False) -> None:
    """Refuses a controller system whose ports break the block contract (ScenarioError)."""
    where = f"controller.name: controller '{label}'"
    if not system.HasOutputPort("joint_velocity_command"):
        raise ScenarioError(f"{where} has no output port 'joint_velocity_command'")
    out = system.GetOutputPort("joint_velocity_command")
    if out.get_data_type() != PortDataType.kVectorValued or out.size() != n:
        raise ScenarioError(f"{where}: output 'joint_velocity_command' must be a vector of {n}")
    if not wrapped and not system.HasOutputPort("status"):
        raise ScenarioError(f"{where} has no output port 'status'")
    for k in range(system.num_input_ports()):
        port = system.get_input_port(k)
        pname = port.get_name()
        if pname not in CONTROLLER_INPUTS:
            raise ScenarioError(
                f"{where}: unknown input port '{pname}' (a block may read "
                f"{', '.join(CONTROLLER_INPUTS)})"
            )
        if pname == "guidance":
            continue
        want = _size(pname, n, n_markers)
        if port.get_data_type() != PortDataType.kVectorValued or port.size() != want:
            raise ScenarioError(f"{where}: input '{pname}' must be a vector of {want}")
    if getattr(system, "needs_generator", False) and not system.HasInputPort("guidance"):
        raise ScenarioError(f"{where} sets needs_generator but has no input port 'guidance'")


def make_controller(name_or_class, *, setup: ControllerSetup, config, name: str = ""):
    """The controller block of a law name, import path or class, ready to add to a builder.

    A ControllerBlock subclass is built as ``Class(setup=, config=)``; any other
    System is built the same way (or with no argument when its constructor takes
    none) and wrapped in :class:`LeafSystemController`. The block's ports are
    checked (ScenarioError naming the law when they break the contract).
    """
    if isinstance(name_or_class, str):
        cls = laws.load_class(name_or_class)
        label = name or name_or_class
    else:
        cls = name_or_class
        label = name or laws.label_of(cls)
        laws.check_class(cls, label, field_name="controller")  # as a named law is checked
    if not setup.law_name:
        from dataclasses import replace

        setup = replace(setup, law_name=label)
    style = laws.constructor_style(cls, label)
    try:
        if issubclass(cls, ControllerBlock):
            block = cls(setup=setup, config=config)
        elif style == "setup_config":
            block = cls(setup=setup, config=config)
        else:
            block = cls()
    except ScenarioError:
        raise
    except (Exception, SystemExit) as e:
        msg = str(e).splitlines()[0] if str(e) else ""
        raise ScenarioError(
            f"controller.name: controller '{label}' failed to construct: {type(e).__name__}: {msg}"
        ) from None
    if not isinstance(block, ControllerBlock):
        if isinstance(block, LeafSystemController):
            return block
        if isinstance(block, Diagram) and block.HasOutputPort("status"):
            check_ports(block, label, n=setup.n_joints, n_markers=setup.n_markers)
            return block
        return LeafSystemController(block, setup=setup, config=config, name=label)
    check_ports(block, label, n=setup.n_joints, n_markers=setup.n_markers)
    return block
