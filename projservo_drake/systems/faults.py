"""Sensor faults as a block of their own: dropped frames and outliers.

:class:`FrameFaults` sits between any stereo sensor (ideal or rendered, or a
user's) and the sensor's consumers: it reads an ``observations`` vector
(layout in :mod:`projservo_drake.observations`) and delivers the same vector
with the faults applied. The faults of a frame are drawn from a generator
seeded by ``(seed, frame index of the capture, 7)``, so they depend neither on
the sensor's noise stream nor on when the block runs, and a run is reproducible
without a random state.

- dropped frame (``drop_prob``): the frame is not delivered; the block keeps
  delivering the previous delivered frame (with its capture time). The first
  capture is never dropped (there is nothing to deliver instead).
- outlier (``outlier_prob``): each marker detected in a camera is replaced by
  a wrong point, uniform in that camera's image, still marked valid (a false
  detection the downstream blocks must live with).
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.observations import observation_size, pack_observation, unpack_observation
from projservo_drake.systems.sensors import FrameGenerators

#: the third element of a frame's fault seed (keeps the stream apart from the noise's)
FAULT_STREAM = 7


def add_outliers(views, image_sizes, prob: float, rng):
    """Replaces each detected marker, with probability ``prob``, by a wrong point.

    views: [(uv (2, N), valid (N,)) per camera]; image_sizes: [(width, height)
    per camera] (px). The wrong point is uniform in ``[0, width - 1] x [0,
    height - 1]`` and stays marked valid. Draws, per camera, N uniforms and then
    two uniforms per hit from ``rng``.
    """
    out = []
    for (uv, valid), (width, height) in zip(views, image_sizes):
        hit = valid & (rng.random(valid.shape) < prob)
        if np.any(hit):
            uv = uv.copy()
            k = int(np.count_nonzero(hit))
            uv[0, hit] = rng.uniform(0.0, width - 1, size=k)
            uv[1, hit] = rng.uniform(0.0, height - 1, size=k)
        out.append((uv, valid))
    return out


def frame_faults(
    obs_vector, *, n_markers, image_sizes, rate_hz, drop_prob, outlier_prob, seed, generators=None
):
    """(dropped, faulted observation) of one delivered capture (pure; t_capture >= 0).

    The generator of the frame ``round(t_capture * rate_hz)`` first decides the
    drop (one uniform, drawn whenever a fault is on), then the outliers (drawn
    for a dropped frame too: the caller delivers them when there is no earlier
    frame to deliver instead). generators: a
    :class:`~projservo_drake.systems.sensors.FrameGenerators` of ``(seed, FAULT_STREAM)``
    to draw that generator from (the same stream, cheaper), else numpy's default_rng.
    """
    obs = unpack_observation(obs_vector, n_markers)
    frame = int(round(obs.t_capture * rate_hz))
    if generators is not None:
        rng = generators(frame)  # np.random.default_rng([seed, frame, FAULT_STREAM])
    else:
        rng = np.random.default_rng([int(seed), frame, FAULT_STREAM])
    dropped = bool(rng.random() < drop_prob)
    if outlier_prob <= 0:
        return dropped, np.asarray(obs_vector)
    views = [(obs.m1, obs.valid1), (obs.m2, obs.valid2)]
    (uv1, v1), (uv2, v2) = add_outliers(views, image_sizes, outlier_prob, rng)
    return dropped, pack_observation(uv1, uv2, v1, v2, obs.t_capture)


class FrameFaults(LeafSystem):
    """Dropped frames and outliers between a stereo sensor and its consumers.

    Input ``observations``: (6 N + 1,) from a sensor (held between frames).
    Output ``observations``: (6 N + 1,) the same with the faults applied.

    State: ``[t_capture of the last input processed, the frame delivered for
    it (6 N + 1)]``, updated at every frame time. The output is a function of
    the input and that state (a new input is processed on the fly, a dropped
    one delivers the stored frame), so it is right whether the periodic update
    runs before or after the sensor's at the same time (a discrete or an
    unrestricted sensor update), and the consumers see a frame's faults at the
    moment the sensor delivers it.
    """

    def __init__(
        self,
        *,
        n_markers: int,
        image_sizes,
        rate_hz: float,
        drop_prob: float = 0.0,
        outlier_prob: float = 0.0,
        seed: int = 0,
    ):
        super().__init__()
        self._n = int(n_markers)
        self._size = observation_size(self._n)
        self._sizes = [tuple(s) for s in image_sizes]
        self._rate = float(rate_hz)
        self._drop = float(drop_prob)
        self._outlier = float(outlier_prob)
        self._seed = int(seed)
        self._generators = FrameGenerators(head=(self._seed,), tail=(FAULT_STREAM,))
        self._in = self.DeclareVectorInputPort("observations", self._size)
        empty = np.full(self._size + 1, -1.0)
        self._state = self.DeclareDiscreteState(empty)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / self._rate, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "observations",
            BasicVector(self._size),
            self._output,
            prerequisites_of_calc={
                self.input_port_ticket(self._in.get_index()),
                self.discrete_state_ticket(self._state),
            },
        )

    def _deliver(self, context) -> np.ndarray:
        x = self._in.Eval(context)
        state = context.get_discrete_state(self._state).get_value()
        t_in = x[-1]
        if t_in < 0:
            return np.asarray(x)  # no capture yet
        if t_in == state[0]:
            return state[1:]  # processed already
        dropped, out = frame_faults(
            x,
            n_markers=self._n,
            image_sizes=self._sizes,
            rate_hz=self._rate,
            drop_prob=self._drop,
            outlier_prob=self._outlier,
            seed=self._seed,
            generators=self._generators,
        )
        if dropped and state[-1] >= 0:
            return state[1:]
        return out

    def _update(self, context, discrete_state):
        t_in = self._in.Eval(context)[-1]
        if t_in < 0:
            return
        out = self._deliver(context)
        discrete_state.get_mutable_vector(self._state).set_value(np.concatenate([[t_in], out]))

    def _output(self, context, output):
        output.SetFromVector(self._deliver(context))


def add_frame_faults(builder, observations, *, n_markers, cameras, rate_hz, faults, name=None):
    """A :class:`FrameFaults` fed by ``observations`` (an output port); returns it.

    cameras: the rig's cameras (their image sizes bound the outliers);
    faults: a :class:`~projservo_drake.scenario.FaultsConfig`.
    """
    block = builder.AddSystem(
        FrameFaults(
            n_markers=n_markers,
            image_sizes=[(c.width, c.height) for c in cameras],
            rate_hz=rate_hz,
            drop_prob=faults.drop_prob,
            outlier_prob=faults.outlier_prob,
            seed=faults.seed,
        )
    )
    block.set_name(name or "sensor_faults")
    builder.Connect(observations, block.get_input_port(0))
    return block
