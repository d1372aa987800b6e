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
from pydrake.systems.framework import LeafSystem

from projservo_drake.observations import observation_size, pack_observation
from projservo_drake.rig import MarkerProjection, PinholeCamera
from projservo_drake.systems.arm import TOOL_POSE_SIZE, tool_pose_input
from projservo_drake.world import ToolGeometry, face_normal_and_centre, marker_positions

_M32 = 0xFFFFFFFF


def _seed_words(entropy, size: int) -> np.ndarray:
    """(size, 4) uint64: ``np.random.SeedSequence(e).generate_state(4, np.uint64)`` of the
    entropy ``e = [entropy[0][i], entropy[1][i], ...]`` of each row i, all rows hashed at once.

    entropy: at most 4 columns (numpy's pool size), each a uint32 array of ``size`` or a
    scalar in [0, 2**32): every entry one 32-bit word, as numpy's SeedSequence reads such an
    int. numpy's hash (its ``mix_entropy`` and ``generate_state``) on uint32 arrays (which wrap
    modulo 2**32 as its uint32 arithmetic does).
    """
    hash_const = 0x43B0D7E5

    def hashmix(value):
        nonlocal hash_const
        value = value ^ np.uint32(hash_const)
        hash_const = (hash_const * 0x931E8875) & _M32
        value = value * np.uint32(hash_const)
        return value ^ (value >> np.uint32(16))

    def mix(x, y):
        r = np.uint32(0xCA01F9DD) * x - np.uint32(0x4973F715) * y
        return r ^ (r >> np.uint32(16))

    cols = [np.broadcast_to(np.asarray(c, np.uint32), (size,)) for c in entropy]
    zero = np.zeros(size, np.uint32)
    pool = [hashmix(cols[i] if i < len(cols) else zero) for i in range(4)]
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                pool[i_dst] = mix(pool[i_dst], hashmix(pool[i_src]))
    hash_const = 0x8B51F9DD
    out = np.empty((size, 8), np.uint32)
    for i in range(8):
        value = pool[i % 4] ^ np.uint32(hash_const)
        hash_const = (hash_const * 0x58F38DED) & _M32
        value = value * np.uint32(hash_const)
        out[:, i] = value ^ (value >> np.uint32(16))
    return out.astype("<u4").view("<u8").astype(np.uint64)


class _Words(np.random.bit_generator.ISeedSequence):
    """A seed sequence whose state is given: the PCG64 of ``generate_state(4, uint64)``."""

    __slots__ = ("_words",)

    def __init__(self, words):
        self._words = words

    def generate_state(self, n_words, dtype=np.uint32):
        return self._words


class FrameGenerators:
    """``frame -> np.random.default_rng([*head, frame, *tail])``, the same stream, cheaply.

    numpy hashes a seed list in its SeedSequence one word at a time (about 8 µs a call on an
    idle machine, 30 µs inside the closed loop); here the seed words of a block of ``block``
    consecutive frames are hashed at once (:func:`_seed_words`) and a frame's generator is
    numpy's PCG64 and Generator built on its words (under a microsecond). head, tail: ints in
    [0, 2**32), at most 3 in all; a frame outside [0, 2**32), other entropy, or a numpy whose
    hash differs (checked once here) gets ``np.random.default_rng`` itself.
    """

    def __init__(self, head=(), tail=(), block: int = 256):
        self._head = tuple(int(v) for v in head)
        self._tail = tuple(int(v) for v in tail)
        self._block = int(block)
        self._start = -self._block - 1  # the hashed block's first frame (none yet)
        self._words = None
        ok = len(self._head) + len(self._tail) <= 3 and all(
            0 <= v <= _M32 for v in self._head + self._tail
        )
        if ok:  # numpy's own hash of two frames, against ours
            probe = np.array([0, _M32], np.uint32)
            ours = _seed_words([*self._head, probe, *self._tail], 2)
            ok = all(
                np.array_equal(ours[i], self._seed_sequence(int(f)).generate_state(4, np.uint64))
                for i, f in enumerate(probe)
            )
        self._fast = ok

    def _seed_sequence(self, frame: int):
        return np.random.SeedSequence([*self._head, frame, *self._tail])

    def __call__(self, frame: int) -> np.random.Generator:
        if not (self._fast and 0 <= frame <= _M32):
            return np.random.default_rng(self._seed_sequence(frame))
        k = frame - self._start
        if not 0 <= k < self._block:
            self._start = frame
            frames = np.arange(frame, min(frame + self._block, _M32 + 1), dtype=np.uint64)
            self._words = _seed_words([*self._head, frames, *self._tail], frames.size)
            k = 0
        return np.random.Generator(np.random.PCG64(_Words(self._words[k])))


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

    State: a ring of ``latency_frames + 1`` captures, newest last, one discrete state group
    each (the output is the oldest group's value, a state output port). At each frame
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
        self._ring = [self.DeclareDiscreteState(empty) for _ in range(self._slots)]
        if unrestricted:
            self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._unrestricted)
        else:
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._push)
        self.DeclareStateOutputPort("observations", self._ring[0])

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

    def _push(self, context, discrete_state) -> None:
        # The ring shifted by one capture (group i takes group i + 1's value), then a fresh
        # capture, its t_capture stamped, in the newest group.
        ring = self._ring
        for older, newer in zip(ring[:-1], ring[1:]):
            discrete_state.get_mutable_vector(older).SetFrom(context.get_discrete_state(newer))
        newest = discrete_state.get_mutable_vector(ring[-1])
        newest.set_value(self.measure(context))
        newest.SetAtIndex(self._size - 1, context.get_time())

    def _unrestricted(self, context, state):
        self._push(context, state.get_mutable_discrete_state())
        self.on_frame(context, state)


class IdealStereoSensor(StereoSensor):
    """Two sampled pinhole cameras observing the tool markers (:func:`capture`).

    Input ``body_poses``: the plant's body poses (ground truth); or input ``tool_pose`` (the
    tool body's pose alone, :func:`~projservo_drake.systems.arm.tool_pose_input`; read
    instead when connected, as the loop does for the kinematic arm).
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
        self._rng = FrameGenerators(head=(self._seed,))
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        self._tool_pose = self.DeclareVectorInputPort("tool_pose", TOOL_POSE_SIZE)

    def measure(self, context) -> np.ndarray:
        # capture() with both cameras projected together (rig.StackedCameras) and the
        # observation packed in place (observations.pack_observation's layout): the same pixels
        # to rounding, the same noise draws (camera 1's then camera 2's) and validity.
        X_WT = tool_pose_input(context, self._tool_pose, self._poses, self._body_index)
        stacked = self._stacked
        uv, depth = self._projection(X_WT)[1:]  # (2, 2, N), (2, N), read-only
        X_WF = X_WT @ self._X_TF  # world.face_normal_and_centre
        N = self._n
        obs = np.empty(self._size)
        pixels = obs[: 4 * N].reshape(uv.shape)
        if self._noise > 0:  # the noisy pixels written in place
            rng = self._rng(self.frame_index(context.get_time()))  # default_rng([seed, k])
            np.add(uv, rng.normal(0.0, self._noise, size=uv.shape), out=pixels)
        else:
            pixels[...] = uv
        valid = stacked.in_image(pixels, depth)  # (2, N)
        away = (stacked.p_WC - X_WF[:3, 3]) @ X_WF[:3, 2] <= 0
        if True in away.tolist():
            valid[away] &= self._off_face
        if not valid.all():
            np.copyto(pixels, np.nan, where=~valid[:, None, :])
        obs[4 * N : 6 * N] = valid.ravel()
        obs[-1] = 0.0
        return obs
