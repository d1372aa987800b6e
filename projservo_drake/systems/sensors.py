"""Stereo sensor blocks.

:class:`IdealStereoSensor` projects the true marker centres through two
pinhole cameras, at a frame rate, with a latency and Gaussian pixel noise, and
holds its output between frames (zero-order hold). Everything downstream sees
only its output vector (layout in :mod:`projservo_drake.observations`).
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from projservo_drake.observations import observation_size, pack_observation
from projservo_drake.rig import PinholeCamera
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


def add_outliers(views, cameras, prob: float, rng):
    """Replaces each detected marker, with probability ``prob``, by a wrong point.

    views: [(uv (2, N), valid (N,)) per camera] as from :func:`capture`; the
    wrong point is uniform in that camera's image and stays marked valid (a
    false detection the downstream blocks must live with).
    """
    out = []
    for (uv, valid), cam in zip(views, cameras):
        hit = valid & (rng.random(valid.shape) < prob)
        if np.any(hit):
            uv = uv.copy()
            k = int(np.count_nonzero(hit))
            uv[0, hit] = rng.uniform(0.0, cam.width - 1, size=k)
            uv[1, hit] = rng.uniform(0.0, cam.height - 1, size=k)
        out.append((uv, valid))
    return out


class IdealStereoSensor(LeafSystem):
    """Two sampled pinhole cameras observing the tool markers.

    Input ``body_poses``: the plant's body poses (ground truth).
    Output ``observations``: (6 N + 1,) stereo observation; it changes only at
    frame times and shows the frame captured ``latency_frames`` frames before
    (the newest one when 0).

    State: a ring of ``latency_frames + 1`` captures, newest last. Pixel noise
    is drawn from a generator seeded by ``(seed, frame index)``, so a run is
    reproducible without a random state.

    Faults (off by default), drawn per frame from ``(fault_seed, frame index)``:
    with ``drop_prob`` a frame is dropped (no new capture: the previous one is
    delivered again, with its capture time); with ``outlier_prob`` each marker
    detected in a camera is replaced by a wrong point, uniform in the image.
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
        drop_prob: float = 0.0,
        outlier_prob: float = 0.0,
        fault_seed: int = 0,
    ):
        super().__init__()
        self._cameras = cameras
        self._drop = float(drop_prob)
        self._outlier = float(outlier_prob)
        self._fault_seed = int(fault_seed)
        self._tool = tool
        self._body_index = int(tool_body_index)
        self._period = 1.0 / rate_hz
        self._noise = float(noise_px)
        self._seed = int(seed)
        self._n = tool.n_markers
        self._size = observation_size(self._n)
        self._slots = latency_frames + 1
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        empty = pack_observation(
            np.zeros((2, self._n)), np.zeros((2, self._n)), np.zeros(self._n), np.zeros(self._n), -1
        )
        self._state = self.DeclareDiscreteState(np.tile(empty, self._slots))
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "observations",
            BasicVector(self._size),
            self._output,
            prerequisites_of_calc={self.discrete_state_ticket(self._state)},
        )

    def _update(self, context, discrete_state):
        X_WT = self._poses.Eval(context)[self._body_index].GetAsMatrix4()
        t = context.get_time()
        frame = int(round(t / self._period))
        ring = context.get_discrete_state(self._state).get_value()
        faults = None
        if self._drop > 0 or self._outlier > 0:
            # A stream of its own, so that faults leave the noise sequence unchanged.
            faults = np.random.default_rng([self._fault_seed, frame, 7])
        if faults is not None and faults.random() < self._drop and ring[-1] >= 0:
            new = ring[-self._size :].copy()  # dropped: the previous capture again
        else:
            rng = np.random.default_rng([self._seed, frame]) if self._noise > 0 else None
            views = capture(self._cameras, X_WT, self._tool, self._noise, rng)
            if faults is not None and self._outlier > 0:
                views = add_outliers(views, self._cameras, self._outlier, faults)
            (uv1, v1), (uv2, v2) = views
            new = pack_observation(uv1, uv2, v1, v2, t)
        out = np.concatenate([ring[self._size :], new])
        discrete_state.get_mutable_vector(self._state).set_value(out)

    def _output(self, context, output):
        ring = context.get_discrete_state(self._state).get_value()
        output.SetFromVector(ring[: self._size])
