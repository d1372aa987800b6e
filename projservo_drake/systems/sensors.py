"""Stereo sensor blocks.

:class:`StereoSensor` is the base of every stereo sensor: a frame clock, the
latency ring and the ``observations`` output (layout in
:mod:`projservo_drake.observations`), held between frames (zero-order hold).
A sensor fills in :meth:`StereoSensor.measure` (one fresh capture).
:class:`IdealStereoSensor` projects the true marker centres through two
pinhole cameras with Gaussian pixel noise; the rendered sensor's
:class:`~projservo_drake.systems.rendered.MarkerDetector` detects them in two
rendered images. Dropped frames and outliers are a block of their own after
any sensor (:mod:`projservo_drake.systems.faults`).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.observations import observation_size, pack_observation
from projservo_drake.rig import MarkerProjection, PinholeCamera
from projservo_drake.world import ToolGeometry, face_normal_and_centre, marker_positions


def capture(cameras, X_WT, tool: ToolGeometry, noise_px=0.0, rng=None):
    """One noisy stereo capture of the markers for tool pose X_WT (4, 4).

    A marker is missing in a camera when it is behind it or outside the image
    (after noise), or when it lies on the face and the face is turned away from
    that camera (normal . (camera centre - face centre) <= 0).
    Returns [(uv (2, N), valid (N,)) for each camera].
    """
    p_W = marker_positions(X_WT, tool)
    normal, centre = face_normal_and_centre(X_WT, tool)
    out = []
    for cam in cameras:
        uv, depth = cam.project(p_W)
        if noise_px > 0:
            uv = uv + rng.normal(0.0, noise_px, size=uv.shape)
        valid = cam.in_image(uv, depth)
        if normal @ (cam.p_WC - centre) <= 0:
            valid &= ~tool.on_face
        out.append((uv, valid))
    return out


def markers_seen(cameras, X_WT, tool: ToolGeometry, margin_px: float = 0.0):
    """[(N,) bool for each camera]: the markers a noise-free capture of tool pose X_WT sees at
    least ``margin_px`` inside the image (in front of the camera, the face turned towards it for
    a face marker: :func:`capture`'s rule). The sweep's task filter and the goal check use it.
    """
    out = []
    for (uv, valid), cam in zip(capture(cameras, X_WT, tool), cameras):
        u, v = uv
        m = float(margin_px)
        inside = (u >= m) & (u <= cam.width - 1 - m) & (v >= m) & (v <= cam.height - 1 - m)
        out.append(valid & inside)
    return out


class StereoSensor(LeafSystem):
    """Base of the stereo sensors: frame clock, latency ring, ``observations`` output.

    Output ``observations``: (6 N + 1,) stereo observation; it changes only at
    frame times ``k / rate_hz`` and shows the frame captured ``latency_frames``
    frames before (the newest one when 0; ``t_capture`` < 0 before the first).

    State: a ring of ``latency_frames + 1`` captures, newest last. At each frame
    time the periodic update calls :meth:`measure` for a fresh capture, stamps
    its ``t_capture`` and pushes it into the ring. A sensor that keeps other
    state (e.g. the images it detected in) asks for an unrestricted update
    (``unrestricted=True``) and writes that state in :meth:`on_frame`.
    """

    def __init__(
        self, *, n_markers: int, rate_hz: float, latency_frames: int = 1, unrestricted=False
    ):
        super().__init__()
        self._n = int(n_markers)
        self._size = observation_size(self._n)
        self._period = 1.0 / rate_hz
        self._slots = int(latency_frames) + 1
        empty = pack_observation(
            np.zeros((2, self._n)), np.zeros((2, self._n)), np.zeros(self._n), np.zeros(self._n), -1
        )
        self._ring = self.DeclareDiscreteState(np.tile(empty, self._slots))
        if unrestricted:
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._unrestricted)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._discrete)
        self.DeclareVectorOutputPort(
            "observations",
            BasicVector(self._size),
            self._output,
            prerequisites_of_calc={self.discrete_state_ticket(self._ring)},
        )

    @property
    def n_markers(self) -> int:
        return self._n

    def frame_index(self, t: float) -> int:
        """Index of the frame taken at time ``t``."""
        return int(round(t / self._period))

    def measure(self, context) -> np.ndarray:
        """(6 N + 1,) a fresh capture at ``context.get_time()`` (its t_capture is set after)."""
        raise NotImplementedError

    def on_frame(self, context, state) -> None:
        """With ``unrestricted``: writes the sensor's other state after a capture."""

    def _push(self, context, new) -> np.ndarray:
        # The ring shifted by one capture, ``new`` (t_capture stamped) last: one array.
        ring = context.get_discrete_state(self._ring).get_value()
        size = self._size
        out = np.empty(ring.shape[0])
        out[:-size] = ring[size:]
        out[-size:] = new
        out[-1] = context.get_time()
        return out

    def _discrete(self, context, discrete_state):
        ring = self._push(context, self.measure(context))
        discrete_state.get_mutable_vector(self._ring).set_value(ring)

    def _unrestricted(self, context, state):
        ring = self._push(context, self.measure(context))
        state.get_mutable_discrete_state(self._ring).set_value(ring)
        self.on_frame(context, state)

    def _output(self, context, output):
        ring = context.get_discrete_state(self._ring).get_value()
        output.SetFromVector(ring[: self._size])


class IdealStereoSensor(StereoSensor):
    """Two sampled pinhole cameras observing the tool markers (:func:`capture`).

    Input ``body_poses``: the plant's body poses (ground truth).
    Output ``observations``: see :class:`StereoSensor`.

    Pixel noise is drawn from a generator seeded by ``(seed, frame index)``, so
    a run is reproducible without a random state. projection: a
    :class:`~projservo_drake.rig.MarkerProjection` of these cameras and markers to share
    (with the monitor), else its own.
    """

    def __init__(
        self,
        *,
        cameras: tuple[PinholeCamera, PinholeCamera],
        tool: ToolGeometry,
        tool_body_index,
        rate_hz: float,
        latency_frames: int = 1,
        noise_px: float = 0.0,
        seed: int = 0,
        projection: MarkerProjection | None = None,
    ):
        super().__init__(n_markers=tool.n_markers, rate_hz=rate_hz, latency_frames=latency_frames)
        self._cameras = cameras
        # The noise-free projection of the markers; shared with the monitor by the loop.
        self._projection = projection or MarkerProjection(cameras, tool.p_TM)
        self._stacked = self._projection.stacked
        self._tool = tool
        self._X_TF = tool.X_TF
        self._off_face = ~np.asarray(tool.on_face, bool)
        self._body_index = int(tool_body_index)
        self._noise = float(noise_px)
        self._seed = int(seed)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )

    def measure(self, context) -> np.ndarray:
        # capture() with both cameras projected together (rig.StackedCameras) and the
        # observation packed in place (observations.pack_observation's layout): the same pixels
        # to rounding, the same noise draws (camera 1's then camera 2's) and validity.
        X_WT = self._poses.Eval(context)[self._body_index].GetAsMatrix4()
        stacked = self._stacked
        uv, depth = self._projection(X_WT)[1:]  # (2, 2, N), (2, N), read-only
        X_WF = X_WT @ self._X_TF  # world.face_normal_and_centre
        if self._noise > 0:
            rng = np.random.default_rng([self._seed, self.frame_index(context.get_time())])
            uv = uv + rng.normal(0.0, self._noise, size=uv.shape)
        valid = stacked.in_image(uv, depth)  # (2, N)
        away = (stacked.p_WC - X_WF[:3, 3]) @ X_WF[:3, 2] <= 0
        if away.any():
            valid[away] &= self._off_face
        N = self._n
        obs = np.empty(self._size)
        pixels = obs[: 4 * N].reshape(uv.shape)
        pixels[...] = uv
        if not valid.all():
            np.copyto(pixels, np.nan, where=~valid[:, None, :])
        obs[4 * N : 6 * N] = valid.ravel()
        obs[-1] = 0.0
        return obs
