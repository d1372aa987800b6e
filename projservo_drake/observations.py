"""Layout of the stereo observation vector that sensor blocks emit.

A stereo observation of ``N`` markers is one flat vector (so that Drake's
vector loggers record it) of size ``6 N + 1``::

    [u1 (N), v1 (N), u2 (N), v2 (N), valid1 (N), valid2 (N), t_capture]

``u, v`` are pixels of camera 1 (left) and camera 2 (right); a missing marker
has ``valid = 0`` and NaN pixels. ``t_capture`` is the simulated time at which
the images were taken (negative before the first capture). Pure numpy; used by
every layer.
"""

from dataclasses import dataclass

import numpy as np


def observation_size(n_markers: int) -> int:
    """Length of the flat observation vector for ``n_markers`` markers."""
    return 6 * n_markers + 1


@dataclass(frozen=True)
class StereoObservation:
    """Unpacked stereo observation.

    m1, m2: (2, N) pixels of each camera (NaN where missing).
    valid1, valid2: (N,) bool.
    t_capture: capture time (s); < 0 means no capture yet.
    """

    m1: np.ndarray
    m2: np.ndarray
    valid1: np.ndarray
    valid2: np.ndarray
    t_capture: float

    @property
    def n_markers(self) -> int:
        return self.m1.shape[1]

    @property
    def valid_both(self) -> np.ndarray:
        """(N,) bool: seen by both cameras."""
        return self.valid1 & self.valid2

    def pack(self) -> np.ndarray:
        return pack_observation(self.m1, self.m2, self.valid1, self.valid2, self.t_capture)


def pack_observation(m1, m2, valid1, valid2, t_capture) -> np.ndarray:
    """Flat (6 N + 1,) vector; pixels of invalid markers are set to NaN."""
    m1 = np.array(m1, dtype=float, copy=True)
    m2 = np.array(m2, dtype=float, copy=True)
    v1 = np.asarray(valid1, dtype=bool)
    v2 = np.asarray(valid2, dtype=bool)
    m1[:, ~v1] = np.nan
    m2[:, ~v2] = np.nan
    return np.concatenate([m1.ravel(), m2.ravel(), v1, v2, [t_capture]]).astype(float)


def unpack_observation(x, n_markers: int) -> StereoObservation:
    """Inverse of :func:`pack_observation`; ``x`` of shape (6 N + 1,)."""
    x = np.asarray(x, dtype=float)
    n = n_markers
    if x.shape != (observation_size(n),):
        raise ValueError(f"observation vector has shape {x.shape}, expected ({6 * n + 1},)")
    valid = x[4 * n : 6 * n] > 0.5
    obs = object.__new__(StereoObservation)  # (the frozen dataclass's __init__, half the cost)
    obs.__dict__.update(
        m1=x[0 : 2 * n].reshape(2, n),
        m2=x[2 * n : 4 * n].reshape(2, n),
        valid1=valid[:n],
        valid2=valid[n:],
        t_capture=float(x[6 * n]),
    )
    return obs


def points_size(n_markers: int) -> int:
    """Length of the flat projective-points vector: ``[M (4 N), valid (N), t]``."""
    return 5 * n_markers + 1


def pack_points(M, valid, t_capture) -> np.ndarray:
    """Flat (5 N + 1,) vector of oriented projective points M (4, N) (NaN if invalid)."""
    M = np.array(M, dtype=float, copy=True)
    valid = np.asarray(valid, dtype=bool)
    M[:, ~valid] = np.nan
    return np.concatenate([M.T.ravel(), valid, [t_capture]])


def unpack_points(x, n_markers: int):
    """Inverse of :func:`pack_points`: (M (4, N), valid (N,), t_capture)."""
    x = np.asarray(x, dtype=float)
    n = n_markers
    M = x[: 4 * n].reshape(n, 4).T
    return M, x[4 * n : 5 * n] > 0.5, float(x[5 * n])
