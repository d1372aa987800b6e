"""TrajectoryGenerator: the paper's task partition and trajectories as a block.

At each sensor frame it partitions the reaching task (paper [17]-[22]) from
the oriented projective points of the current and the goal images and the
projective kinematics at the measured joints, computes the visibility
thresholds (section 4.2), the fused rotation [30]-[32] and the feed-forward
reference along the chosen profile [23]-[24]. With a finishing stage
(``controller.finish``, :mod:`projservo_drake.control.finish`) it also keeps the
hand-over's weight: how far the direct laws have handed the motion over to the
image-based law near the goal. Pure math in ``projservo_drake.projective`` and
``projservo_drake.control``.
"""

import time
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.control.direct import (
    INPUTS_NAN,
    INPUTS_OK,
    FusedBranch,
    FusedPartition,
    GeneratorInputs,
    Reference,
    guard_fused_rotation,
)
from projservo_drake.control.finish import FinishState, finish_step, image_gap_px, nearness
from projservo_drake.observations import points_size, unpack_points
from projservo_drake.projective import trajectory as traj
from projservo_drake.projective.partition import face_side, plane_at_infinity
from projservo_drake.status import ControllerStatus

_STATUS = {
    "ok": ControllerStatus.OK,
    "not_reachable": ControllerStatus.NOT_REACHABLE,
    "singular": ControllerStatus.SINGULAR,
}


class GuidanceLayout:
    """Named slices of the generator's ``guidance`` vector (n joints)."""

    def __init__(self, n: int = 6):
        sizes = [
            ("status", 1),  # ControllerStatus code
            ("errors", 4),  # tau, theta_r, theta_p, theta_s
            ("q_t", n),
            ("q_r", n),
            ("q_p", n),
            ("q_s", n),
            ("thresholds", 3),  # tau0, theta0-, theta0+ (inf clipped to 1e9)
            ("e_ref", 4),  # reference errors along the profile
            ("de_ref", 4),  # their rates
            ("t_capture", 1),
            ("compute_us", 1),
            # directTWO's visibility guard: FusedBranch code (-1: none), then the fused
            # rotation's thresholds theta_s0 here and after the translation (inf clipped to 1e9)
            ("guard", 3),
            # the finishing stage (control.finish): blend weight w (-1: no finishing stage),
            # engaged (0/1), nearness (inf clipped to 1e9)
            ("finish", 3),
        ]
        self.slices, k = {}, 0
        for name, m in sizes:
            self.slices[name] = slice(k, k + m)
            k += m
        self.size = k


@dataclass
class Guidance:
    """What the direct controllers read (abstract output ``guidance_object``).

    status: ControllerStatus; partition: the Partition (None if not computed);
    ops_q: (n, 4, 4) operators at Q; q_s, theta_s: the fused rotation;
    reference: feed-forward Reference on (tau, theta_r, theta_p, theta_s) or
    None; compute_us: wall time of the partition (µs); guard: directTWO's
    visibility guard (control.direct.FusedGuard), None when not computed;
    image_gap_px: the largest image distance of a used face marker from its target;
    finish: the finishing stage's control.finish.FinishState at this frame (None without
    a finishing stage), near: its nearness. fused_guard: the guard's decision computed with
    the partition (whether or not the law follows it: the finishing stage's certificate),
    None when not computed. t_capture: the capture time of the frame's images (s; -1 when
    the guidance was not computed from the ports).
    """

    status: ControllerStatus
    partition: object = None
    ops_q: np.ndarray = None
    q_s: np.ndarray = None
    theta_s: float = 0.0
    thresholds: object = None
    reference: Reference = None
    compute_us: float = 0.0
    guard: object = None
    image_gap_px: float = float("inf")
    finish: FinishState = None
    near: float = float("inf")
    fused_guard: object = None
    t_capture: float = -1.0


class TrajectoryGenerator(LeafSystem):
    """Partition, visibility thresholds and reference, once per sensor frame.

    Inputs: ``points`` and ``target_points`` ((5 N + 1,), from
    ProjectiveReconstruction: the current and the goal images), and
    ``joint_positions`` (n).
    Outputs: ``guidance_object`` (abstract :class:`Guidance`, computed from the
    inputs, the time and the reference latch) and ``guidance`` (vector,
    :class:`GuidanceLayout`, for logging: the snapshot of the last update).
    State: the reference latch ``[latched, t0, e0 (4), plateau_t, plateau_r,
    plateau_p]``, set at the first frame with a valid partition, the
    finishing stage's ``[weight, engaged]`` and the snapshot; all written by a
    discrete update at the sensor rate, ``offset_s`` after the frame (give it the
    controller's delay, so the partition the controller evaluates is the one
    recorded).

    finish: a :class:`~projservo_drake.control.finish.FinishSchedule`, or None for no
    finishing stage (the paper's laws alone). The weight at a frame is the step
    (control.finish.finish_step) from the stored state with this frame's nearness;
    the hand-over is certified when the remaining fused rotation clears the
    visibility guard's margin (control.direct.guard_fused_rotation) from the present
    position and after the translation.
    """

    def __init__(self, *, model, on_face, config, rate_hz: float, offset_s: float, finish=None):
        super().__init__()
        self._model = model
        self._cfg = config
        self._finish_schedule = finish
        self._dt = 1.0 / rate_hz
        self._n = model.kinematics.n
        self._N = len(on_face)
        self._on_face = np.asarray(on_face, bool) & np.all(np.isfinite(model.M_home), axis=0)
        self._a_inf = plane_at_infinity(model.kinematics.H_hat)
        self._M_home = np.nan_to_num(model.M_home)
        self._centres = model.stereo.optical_centres()
        self._P1, self._P2 = model.stereo.P1, model.stereo.P2
        self._P12 = np.concatenate((self._P1, self._P2))
        self._gate = float(config.prediction_gate_px)
        self._gate2 = self._gate**2
        # The guard is computed with the partition when the law follows it or the finishing
        # stage needs its certificate.
        needs_guard = config.visibility_coupling or finish is not None
        self._guard_margin = float(config.fused_visibility_margin) if needs_guard else None
        self._target_memo = {}
        self._target_key = self._target_points = None
        # The finite check, kinematics and prediction gate in one call (control.direct.
        # GeneratorInputs); the partition, the fused rotation, the visibility thresholds and
        # directTWO's guard in another (control.direct.FusedPartition).
        centre = config.centre_marker
        self._frame_inputs = GeneratorInputs(
            model.kinematics, P1=self._P1, P2=self._P2, M_home=self._M_home,
            on_face=self._on_face, gate2=self._gate2 if self._gate > 0.0 else None,
            centre=centre,
        )  # fmt: skip
        self._fused = FusedPartition(
            P1=self._P1, P2=self._P2, optical_centres=self._centres, a_inf=self._a_inf,
            centre=None if centre < 0 else centre, guard_margin=self._guard_margin,
        )  # fmt: skip
        self.layout = GuidanceLayout(self._n)
        if tuple(self.layout.slices) != _GUIDANCE_FIELDS:
            raise AssertionError("GuidanceLayout and TrajectoryGenerator._guidance_vector disagree")
        size = points_size(self._N)
        self._pts = self.DeclareVectorInputPort("points", size)
        self._target = self.DeclareVectorInputPort("target_points", size)
        self._q = self.DeclareVectorInputPort("joint_positions", self._n)
        self._latch = self.DeclareDiscreteState(np.zeros(9))
        self._finish = self.DeclareDiscreteState(np.zeros(2))  # [weight, engaged]
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, offset_s, self._update)
        prereq = {
            self.input_port_ticket(self._pts.get_index()),
            self.input_port_ticket(self._target.get_index()),
            self.input_port_ticket(self._q.get_index()),
            self.discrete_state_ticket(self._latch),
            self.discrete_state_ticket(self._finish),
            self.time_ticket(),
        }
        self._obj = self.DeclareAbstractOutputPort(
            "guidance_object",
            lambda: AbstractValue.Make(Guidance(ControllerStatus.NO_OBSERVATION)),
            self._calc_object,
            prerequisites_of_calc=prereq,
        )
        # The logged vector is a snapshot taken by the update, at the controller's
        # update time: the controller's evaluation of ``guidance_object`` is then
        # reused from the cache instead of partitioning again for the logger.
        blank = np.zeros(self.layout.size)
        blank[self.layout.slices["status"]] = float(ControllerStatus.NO_OBSERVATION)
        blank[self.layout.slices["guard"]] = -1.0
        blank[self.layout.slices["finish"]] = [-1.0 if finish is None else 0.0, 0.0, 1e9]
        self._snapshot = self.DeclareDiscreteState(blank)
        self.DeclareVectorOutputPort(
            "guidance",
            BasicVector(self.layout.size),
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._snapshot).get_value()),
            prerequisites_of_calc={self.discrete_state_ticket(self._snapshot)},
        )

    # -- profiles -----------------------------------------------------------------------
    def _profiles(self, plateaus=None):
        """The configured profiles; ``plateaus`` (3,) replaces their initial plateaus."""
        c = self._cfg
        base = traj.ordered_profiles(c.order, kind=c.profile, t_star=c.t_star_s)
        if plateaus is None:
            return base
        return traj.Profiles(
            replace(base.translation, plateau=float(plateaus[0])),
            replace(base.hinge, plateau=float(plateaus[1])),
            replace(base.planar, plateau=float(plateaus[2])),
        )

    # -- the partition ------------------------------------------------------------------
    def compute(self, A, valid, A_target, valid_target, q) -> Guidance:
        """The guidance for points A (4, N), target (4, N), joints q (n,).

        θr, θp come out >= 0 (their mechanisms' signs flipped to match): a mechanism is a
        kernel vector, so its sign is arbitrary from frame to frame and ``θ Ĥ`` is what is
        defined; fixed signs make the errors of successive frames comparable, which the
        feed-forward reference needs.
        """
        t0 = time.perf_counter()
        centre = self._cfg.centre_marker
        # The finite check, the kinematics at q and the prediction gate in one call: a wrong
        # detection that happens to lie on its epipolar line passes the reconstruction's test;
        # the model's prediction at the measured joints catches it (the gate allows for the
        # motion during the latency).
        code, A, H_bar, ops_q, use, face = self._frame_inputs(A, valid, valid_target, q)
        if code == INPUTS_NAN:
            return Guidance(ControllerStatus.NAN_INPUT)
        if code != INPUTS_OK:
            return Guidance(ControllerStatus.MARKERS_MISSING)
        centre = None if centre < 0 else centre
        part, q_s, _, theta_s, thresholds, guard = self._fused(
            A, A_target, face, ops_q, self._target_side(A_target, face, centre)
        )
        status = _STATUS.get(part.status, ControllerStatus.INTERNAL_ERROR)
        if status != ControllerStatus.OK:
            return Guidance(status, part, ops_q, compute_us=(time.perf_counter() - t0) * 1e6)
        g = Guidance(status, part, ops_q, q_s, theta_s, thresholds, fused_guard=guard)
        if self._finish_schedule is not None:
            on_face = use & self._on_face
            g.image_gap_px = image_gap_px(self._P1, self._P2, A, A_target, on_face)
        g.compute_us = (time.perf_counter() - t0) * 1e6
        return g

    def add_guard(self, g: Guidance) -> Guidance:
        """Sets ``g.guard``, directTWO's visibility guard, when the coupling is on (in place).

        The feed-back counterpart of the trajectory's coupling: whether directTWO's fused
        rotation keeps the face visible, else which partitioned motion does. Ĥs as the
        joints perform it, Σ_j q_sj Ĥ_j|Q (the least-squares fit of the fused operator).
        """
        if g.status == ControllerStatus.OK and self._cfg.visibility_coupling:
            g.guard = g.fused_guard if g.fused_guard is not None else self._guard(g)
        return g

    def _guard(self, g: Guidance):
        """guard_fused_rotation of the rotation the joints perform, Σ_j q_sj Ĥ_j|Q."""
        Hs = (g.q_s @ g.ops_q.reshape(self._n, 16)).reshape(4, 4)
        return guard_fused_rotation(
            g.partition,
            Hs,
            g.theta_s,
            self._centres,
            thresholds=g.thresholds,
            margin=self._cfg.fused_visibility_margin,
        )

    def add_finish(self, g: Guidance, finish_state) -> Guidance:
        """Sets ``g.finish`` and ``g.near``: the finishing stage one frame after
        ``finish_state`` ([weight, engaged]), when there is one (in place)."""
        sched = self._finish_schedule
        if sched is None:
            return g
        w, engaged = finish_state.tolist()
        prev = FinishState(w, engaged > 0.5)
        if g.status == ControllerStatus.NO_OBSERVATION:
            g.finish = prev
            return g
        ok = g.status == ControllerStatus.OK
        g.near = nearness(g.theta_s, g.image_gap_px, sched) if ok else float("inf")
        g.finish = finish_step(
            prev, near=g.near, certified=ok and self._certified(g), dt=self._dt, schedule=sched
        )
        return g

    def _certified(self, g: Guidance) -> bool:
        """The remaining motion keeps the face visible: the fused rotation by θs clears the
        guard's margin here and after the translation (the guard's FUSED branch)."""
        guard = g.guard if g.guard is not None else g.fused_guard
        if guard is None:
            guard = self._guard(g)
        return guard.branch == FusedBranch.FUSED

    def _target_side(self, A_target, face, centre):
        """face_side of the target, memoized on its content (a pure function's cache: the
        target images are constant over a run, the face indices change only when a marker is
        lost or found)."""
        key = (A_target.tobytes(), face.tobytes(), centre)
        side = self._target_memo.get(key)
        if side is None:
            if len(self._target_memo) > 64:
                self._target_memo.clear()
            side = self._target_memo[key] = face_side(A_target, face, self._a_inf, centre)
        return side

    def _inputs(self, context):
        """(A, valid, A_target, valid_target, q, t_capture) of the input ports."""
        A, valid, t_cap = unpack_points(self._pts.Eval(context), self._N)
        # The target's points, memoized on the port's content (constant over a run).
        x = self._target.Eval(context)
        key = x.tobytes()
        if key != self._target_key:
            At, valid_t, _ = unpack_points(np.array(x, dtype=float), self._N)
            At.flags.writeable = valid_t.flags.writeable = False
            self._target_points, self._target_key = (At, valid_t), key
        At, valid_t = self._target_points
        return A, valid, At, valid_t, np.asarray(self._q.Eval(context), float), t_cap

    def _calc_object(self, context, value):
        A, valid, At, valid_t, q, t_cap = self._inputs(context)
        if t_cap < 0:
            g = Guidance(ControllerStatus.NO_OBSERVATION, t_capture=t_cap)
            value.set_value(
                self.add_finish(g, context.get_discrete_state(self._finish).get_value())
            )
            return
        g = self.compute(A, valid, At, valid_t, q)
        g.t_capture = t_cap
        self.add_guard(g)
        self.add_finish(g, context.get_discrete_state(self._finish).get_value())
        latch = context.get_discrete_state(self._latch).get_value()
        if g.status == ControllerStatus.OK and latch[0] > 0.5 and self._cfg.feed_forward:
            e0 = latch[2:6]
            prof = self._profiles(latch[6:9])
            sigma = context.get_time() - latch[1]
            mu, dmu = prof(sigma), prof.rates(sigma)
            # The fused rotation follows the hinge's profile.
            mu4, dmu4 = np.append(mu, mu[1]), np.append(dmu, dmu[1])
            g.reference = Reference((1.0 - mu4) * e0, -dmu4 * e0)
        value.set_value(g)

    def _guidance_vector(self, context, g) -> list:
        """The logged ``guidance`` vector of g (GuidanceLayout's order) as one list of floats."""
        n = self._n
        p = g.partition
        if p is not None and g.status == ControllerStatus.OK:
            th = g.thresholds
            y = [float(g.status), p.tau, p.theta_r, p.theta_p, g.theta_s]
            y += p.translation.q_hat.tolist()
            y += p.hinge.q_hat.tolist()
            y += p.planar.q_hat.tolist()
            y += g.q_s.tolist()
            y += (_clip9(th.tau0), _clip9(th.theta0_minus), _clip9(th.theta0_plus))
        else:
            y = [float(g.status)] + [0.0] * (4 + 4 * n + 3)
        if g.reference is not None:
            y += g.reference.e_ref.tolist()
            y += g.reference.de_ref.tolist()
        else:
            y += _ZEROS8
        y += (g.t_capture, g.compute_us)
        if g.guard is not None:
            f = g.guard.fused
            y += (float(g.guard.branch), _clip9(f.theta_s0), _clip9(f.theta_s0_translated))
        else:
            y += (-1.0, -1.0, -1.0)
        if g.finish is not None:
            y += (g.finish.weight, float(g.finish.engaged), min(g.near, 1e9))
        else:
            y += (-1.0, 0.0, 1e9)
        return y

    # -- the reference latch ------------------------------------------------------------
    def _update(self, context, discrete_state):
        g = self._obj.Eval(context)
        discrete_state.get_mutable_vector(self._snapshot).set_value(
            self._guidance_vector(context, g)
        )
        if g.finish is not None:
            discrete_state.get_mutable_vector(self._finish).set_value(
                [g.finish.weight, float(g.finish.engaged)]
            )
        latch = context.get_discrete_state(self._latch).get_value()
        if latch[0] > 0.5 or not self._cfg.feed_forward or g.status != ControllerStatus.OK:
            return
        p = g.partition
        chosen = self._profiles()
        if self._cfg.visibility_coupling:
            coupled = traj.couple_visibility(p, chosen, self._centres)
            chosen = coupled if coupled is not None else chosen
        plateaus = (chosen.translation.plateau, chosen.hinge.plateau, chosen.planar.plateau)
        e0 = [p.tau, p.theta_r, p.theta_p, g.theta_s]
        out = np.array([1.0, context.get_time(), *e0, *plateaus])
        discrete_state.get_mutable_vector(self._latch).set_value(out)


_ZEROS8 = (0.0,) * 8
#: The guidance vector's fields in the order _guidance_vector builds them (GuidanceLayout's).
_GUIDANCE_FIELDS = ("status", "errors", "q_t", "q_r", "q_p", "q_s", "thresholds", "e_ref",
                    "de_ref", "t_capture", "compute_us", "guard", "finish")  # fmt: skip


def _clip9(x: float) -> float:
    """np.clip(x, -1e9, 1e9) of one float (NaN stays NaN), without numpy's cost per call."""
    return min(max(x, -1e9), 1e9)
