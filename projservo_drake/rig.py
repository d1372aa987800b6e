"""Euclidean pinhole cameras of the stereo rig (ground truth; pure numpy).

Only the sensor blocks, the calibrated comparison laws and the ground-truth
monitor may use these: the projective pipeline sees pixels alone.

Frames: the rig frame R has its origin midway between the optical centres,
z along the viewing direction (the rig's *roll axis*), x along the baseline
(towards camera 2, the right one) and y = z x x (image "down"). Each camera's
optical frame C follows the same convention (x right, y down, z forward) and is
turned to look at the rig's target point (toe-in).
"""

from dataclasses import dataclass

import numpy as np

#: World direction the images' y axis follows (image "down"): world -z.
DOWN = (0.0, 0.0, -1.0)
#: A camera must look at least this far from the vertical (deg): the image's "down"
#: (the world's -z seen in the image) is undefined when it looks straight up or down, and
#: turns fast with small changes of the rig near there.
MIN_ANGLE_FROM_VERTICAL_DEG = 5.0


def look_at_rotation(eye, target, down_hint) -> np.ndarray:
    """R_WC (3, 3) whose z axis points from ``eye`` to ``target``.

    ``down_hint`` (3,) is the world direction the image y axis should follow.
    Raises ValueError when ``eye == target`` or the direction is parallel to the hint.
    """
    z = np.asarray(target, float) - np.asarray(eye, float)
    n = np.linalg.norm(z)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("the camera is at the point it looks at (no viewing direction)")
    z /= n
    x = np.cross(np.asarray(down_hint, float), z)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look-at direction is parallel to the down hint")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def rig_geometry_problem(*, position, look_at, baseline, down=DOWN) -> str | None:
    """Why a rig cannot be built as :func:`make_rig` would build it (None if it can).

    The rig and each of its two toed-in cameras must have a viewing direction at least
    :data:`MIN_ANGLE_FROM_VERTICAL_DEG` away from the ``down`` hint's line.
    """
    position = np.asarray(position, float)
    look_at = np.asarray(look_at, float)
    down = np.asarray(down, float) / np.linalg.norm(down)
    d = look_at - position
    if np.linalg.norm(d) < 1e-6:
        return "equals rig.position: the rig needs a point to look at away from itself"
    limit = np.sin(np.radians(MIN_ANGLE_FROM_VERTICAL_DEG))

    def off_vertical(v):
        v = v / np.linalg.norm(v)
        return np.linalg.norm(np.cross(down, v))

    if off_vertical(d) < limit:
        return (
            f"the rig looks (nearly) vertical, within {MIN_ANGLE_FROM_VERTICAL_DEG:g} deg of "
            "straight down or up, where the image's down direction (world -z) is undefined; "
            "tilt it (move rig.position or rig.look_at sideways)"
        )
    R_WR = look_at_rotation(position, look_at, down)
    for k, side in enumerate((-0.5, 0.5)):
        eye = position + side * baseline * R_WR[:, 0]
        if off_vertical(look_at - eye) < limit:
            return (
                f"camera {k + 1} looks (nearly) vertical, within "
                f"{MIN_ANGLE_FROM_VERTICAL_DEG:g} deg of straight down or up; tilt the rig"
            )
    return None


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated pinhole camera.

    K: (3, 3) intrinsics; R_WC: (3, 3) and p_WC: (3,) pose of the optical frame
    in the world; width, height: image size in pixels.
    """

    K: np.ndarray
    R_WC: np.ndarray
    p_WC: np.ndarray
    width: int
    height: int

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix K [R_CW | -R_CW p_WC]."""
        R_CW = self.R_WC.T
        return self.K @ np.hstack([R_CW, (-R_CW @ self.p_WC)[:, None]])

    @property
    def X_WC(self) -> np.ndarray:
        """(4, 4) homogeneous pose of the optical frame in the world."""
        X = np.eye(4)
        X[:3, :3] = self.R_WC
        X[:3, 3] = self.p_WC
        return X

    def to_camera(self, p_W) -> np.ndarray:
        """(3, N) points in the optical frame; ``p_W`` is (3, N)."""
        return self.R_WC.T @ (np.asarray(p_W, float) - self.p_WC[:, None])

    def project(self, p_W) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (2, N) and depths (N,) of world points ``p_W`` (3, N)."""
        p_C = self.to_camera(p_W)
        z = p_C[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (self.K[:2, :2] @ (p_C[:2] / z)) + self.K[:2, 2:3]
        return uv, z

    def in_image(self, uv, depth) -> np.ndarray:
        """(N,) bool: in front of the camera and inside the image bounds."""
        u, v = uv
        return (depth > 0) & (u >= 0) & (u <= self.width - 1) & (v >= 0) & (v <= self.height - 1)

    def pixel_jacobian(self, p_W) -> np.ndarray:
        """(N, 2, 3) derivative of the pixels with respect to world positions."""
        p_C = self.to_camera(p_W)
        x, y, z = p_C
        f = np.array([self.K[0, 0], self.K[1, 1]])
        n = p_C.shape[1]
        J_C = np.zeros((n, 2, 3))
        J_C[:, 0, 0] = f[0] / z
        J_C[:, 0, 2] = -f[0] * x / z**2
        J_C[:, 1, 1] = f[1] / z
        J_C[:, 1, 2] = -f[1] * y / z**2
        return J_C @ self.R_WC.T


class StackedCameras:
    """Several PinholeCameras projected together (the per-frame sensor and monitor).

    :meth:`project` and :meth:`in_image` are PinholeCamera's of every camera at once, camera
    index first: the optical frames, intrinsics and image bounds stacked once.
    """

    def __init__(self, cameras):
        self.cameras = tuple(cameras)
        self.R_CW = np.stack([cam.R_WC.T for cam in self.cameras])  # (k, 3, 3)
        self.p_WC = np.stack([cam.p_WC for cam in self.cameras])  # (k, 3)
        self._K2 = np.stack([cam.K[:2, :2] for cam in self.cameras])  # (k, 2, 2)
        self._k2 = np.stack([cam.K[:2, 2:3] for cam in self.cameras])  # (k, 2, 1)
        # (k, 2, 1): the largest pixel coordinates inside each image (width - 1, height - 1)
        self.bounds = np.array([[[c.width - 1], [c.height - 1]] for c in self.cameras], float)
        self._bounds = self.bounds

    def project(self, p_W) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (k, 2, N) and depths (k, N) of world points ``p_W`` (3, N)."""
        p_C = self.R_CW @ (p_W - self.p_WC[:, :, None])  # (k, 3, N)
        z = p_C[:, 2:3]
        if z.all():
            uv = self._K2 @ (p_C[:, :2] / z) + self._k2
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = self._K2 @ (p_C[:, :2] / z) + self._k2
        return uv, z[:, 0]

    def in_image(self, uv, depth) -> np.ndarray:
        """(k, N) bool: in front of each camera and inside its image bounds."""
        return (depth > 0) & ((uv >= 0) & (uv <= self._bounds)).all(axis=1)


class MarkerProjection:
    """Tool markers (``p_TM`` (3, N), tool frame) seen by stacked cameras, the last pose's kept.

    ``projection(X_WT)`` returns ``(p_W (3, N), uv (k, 2, N), depth (k, N))``:
    ``world.marker_positions`` and :meth:`StackedCameras.project`, as read-only arrays. The
    result of the last tool pose X_WT (4, 4) is kept, so that the blocks that look at one
    pose in a frame (the ideal sensor, the monitor) share one projection when they share
    this object.
    """

    def __init__(self, cameras, p_TM):
        self.stacked = cameras if isinstance(cameras, StackedCameras) else StackedCameras(cameras)
        self.p_TM = np.asarray(p_TM, float)
        self._last = (None, None)  # (pose bytes, result): one attribute, replaced at once

    def __call__(self, X_WT: np.ndarray):
        key = X_WT.tobytes()
        last_key, value = self._last
        if key != last_key:
            p_W = X_WT[:3, :3] @ self.p_TM + X_WT[:3, 3:4]
            uv, depth = self.stacked.project(p_W)
            p_W.setflags(write=False)
            uv.setflags(write=False)
            depth.setflags(write=False)
            value = (p_W, uv, depth)
            self._last = (key, value)
        return value


def make_rig(
    *, position, look_at, baseline, focal_px, width, height, down=DOWN
) -> tuple[PinholeCamera, PinholeCamera, np.ndarray]:
    """Two toed-in cameras and the rig frame.

    Returns (camera 1 = left, camera 2 = right, X_WR (4, 4) rig frame).
    """
    position = np.asarray(position, float)
    look_at = np.asarray(look_at, float)
    R_WR = look_at_rotation(position, look_at, down)
    K = np.array([[focal_px, 0, width / 2.0], [0, focal_px, height / 2.0], [0, 0, 1.0]])
    cams = []
    for side in (-0.5, 0.5):
        eye = position + side * baseline * R_WR[:, 0]
        cams.append(PinholeCamera(K, look_at_rotation(eye, look_at, down), eye, width, height))
    X_WR = np.eye(4)
    X_WR[:3, :3] = R_WR
    X_WR[:3, 3] = position
    return cams[0], cams[1], X_WR
