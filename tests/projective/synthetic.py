"""Numpy-only ground-truth world for the projective tests.

A 6R anthropomorphic arm with a spherical wrist, defined by Euclidean unit twists
(product of exponentials, the geometry of ``models/arm``: shoulder 0.45 m high,
upper arm 0.45 m, forearm 0.45 m, flange 0.08 m past the wrist centre), the tool
of ``models/tool`` (6 face markers in an asymmetric pattern, 2 on posts off the
face), and two pinhole cameras (f = 800 px, 640x480, baseline 0.3 m, about
1.5 m from the tool, toe-in onto it).

Frames: world W (z up); tool frame = flange frame, z along the flange axis, face
plane z = 0.06 m with outward normal +z. Euclidean points are (3, N) metres.
``H_PE`` maps the projective frame of a stereo object to W: ``X_E ~ H_PE M_P``.

Nothing here imports the package under test, so it can check it.
"""

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

FACE_Z = 0.06
MARKERS_TOOL = np.array(
    [
        [0.055, 0.040, FACE_Z],
        [-0.055, 0.040, FACE_Z],
        [-0.055, -0.040, FACE_Z],
        [0.030, -0.040, FACE_Z],
        [0.000, 0.010, FACE_Z],
        [0.055, -0.015, FACE_Z],
        [0.035, 0.000, FACE_Z + 0.050],
        [-0.030, -0.015, FACE_Z + 0.040],
    ]
).T  # (3, 8)
N_FACE_MARKERS = 6

# (axis, point on axis) at q = 0, arm straight up.
JOINT_AXES = [
    ((0, 0, 1), (0, 0, 0.30)),
    ((0, 1, 0), (0, 0, 0.45)),
    ((0, 1, 0), (0, 0, 0.90)),
    ((0, 0, 1), (0, 0, 1.10)),
    ((0, 1, 0), (0, 0, 1.35)),
    ((0, 0, 1), (0, 0, 1.35)),
]
FLANGE_AT_ZERO = np.array([0.0, 0.0, 1.43])
# Leaning forward, wrist bent (q5 != 0 keeps the wrist off its singularity).
Q_HOME = np.array([0.2, 0.3, 1.0, 0.3, 0.5, 0.2])


def skew(w) -> np.ndarray:
    """(3, 3) cross-product matrix of w (3,)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def revolute_twist(axis, point) -> np.ndarray:
    """(4, 4) unit twist matrix of a rotation about the line (point, axis)."""
    w = np.asarray(axis, float)
    w = w / np.linalg.norm(w)
    T = np.zeros((4, 4))
    T[:3, :3] = skew(w)
    T[:3, 3] = -skew(w) @ np.asarray(point, float)
    return T


def homogeneous(X) -> np.ndarray:
    """(4, N) from (3, N)."""
    return np.vstack([X, np.ones((1, X.shape[1]))])


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: K (3, 3), world-to-camera R (3, 3) and t (3,), image size."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int = 640
    height: int = 480

    @property
    def P(self) -> np.ndarray:
        """(3, 4) K [R | t]."""
        return self.K @ np.hstack([self.R, self.t[:, None]])

    @property
    def centre(self) -> np.ndarray:
        """(3,) optical centre in W."""
        return -self.R.T @ self.t

    def project(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (2, N) and depths (N,) of points X (3, N) in W."""
        Xc = self.R @ X + self.t[:, None]
        uv = (self.K @ (Xc / Xc[2]))[:2]
        return uv, Xc[2]


def look_at_camera(eye, target, *, f=800.0, width=640, height=480) -> Camera:
    """Camera at eye (3,) whose optical axis passes through target (3,), image y down."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(np.array([0.0, 0.0, -1.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])  # rows: camera axes in W
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    return Camera(K=K, R=R, t=-R @ eye, width=width, height=height)


@dataclass(frozen=True)
class World:
    """Arm + tool + stereo rig. See the module docstring for frames."""

    twists: np.ndarray  # (6, 4, 4) Euclidean unit twists at q = 0
    tool_at_zero: np.ndarray  # (4, 4) tool (flange) pose in W at q = 0
    markers_tool: np.ndarray  # (3, 8) markers in the tool frame
    cameras: tuple  # (Camera, Camera)
    q_home: np.ndarray  # (6,)

    def chain(self, q) -> np.ndarray:
        """(7, 4, 4) partial products G_j = exp(q_1 T_1) ... exp(q_j T_j), G_0 = I."""
        G = [np.eye(4)]
        for qj, T in zip(q, self.twists):
            G.append(G[-1] @ expm(qj * T))
        return np.array(G)

    def tool_pose(self, q) -> np.ndarray:
        """(4, 4) tool pose in W."""
        return self.chain(q)[-1] @ self.tool_at_zero

    def marker_points(self, q) -> np.ndarray:
        """(3, 8) marker positions in W at q."""
        return (self.tool_pose(q) @ homogeneous(self.markers_tool))[:3]

    def face_normal(self, q) -> np.ndarray:
        """(3,) outward unit normal of the face in W."""
        return self.tool_pose(q)[:3, 2]

    def pixels(self, q, noise_px=0.0, rng=None) -> tuple[np.ndarray, np.ndarray]:
        """Marker pixels (m1, m2), each (2, 8), with optional N(0, noise_px²) noise."""
        return self.pixels_of(self.marker_points(q), noise_px, rng)

    def pixels_of(self, X, noise_px=0.0, rng=None) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (m1, m2) of points X (3, N) in W, optional Gaussian noise."""
        out = []
        for cam in self.cameras:
            uv = cam.project(X)[0]
            if noise_px > 0:
                uv = uv + rng.normal(scale=noise_px, size=uv.shape)
            out.append(uv)
        return out[0], out[1]

    def euclidean_operators_at(self, q) -> np.ndarray:
        """(6, 4, 4) joint twists at configuration q: G_{j-1}(q) T_j G_{j-1}(q)^-1."""
        G = self.chain(q)
        return np.array([G[j] @ T @ np.linalg.inv(G[j]) for j, T in enumerate(self.twists)])


def make_world(*, distance=1.5, baseline=0.3) -> World:
    """The default world: cameras `distance` m from the tool at home, oblique to the face."""
    twists = np.array([revolute_twist(w, p) for w, p in JOINT_AXES])
    tool0 = np.eye(4)
    tool0[:3, 3] = FLANGE_AT_ZERO
    world = World(twists, tool0, MARKERS_TOOL, (), Q_HOME.copy())
    target = world.marker_points(Q_HOME).mean(axis=1)
    # Rig in front of the face, off to the side and above, so the face is oblique.
    d = np.array([1.0, 0.35, 0.25])
    d /= np.linalg.norm(d)
    mid = target + distance * d
    side = np.cross(np.array([0.0, 0.0, 1.0]), d)
    side /= np.linalg.norm(side)
    cams = (
        look_at_camera(mid - 0.5 * baseline * side, target),
        look_at_camera(mid + 0.5 * baseline * side, target),
    )
    return World(twists, tool0, MARKERS_TOOL, cams, Q_HOME.copy())


def configurations_around_home(world, n, spread, rng) -> np.ndarray:
    """(n, 6) joint configurations q_home + U(-spread, spread) per joint."""
    return world.q_home + rng.uniform(-spread, spread, size=(n, world.q_home.size))


def identification_pixels(world, qs, noise_px=0.0, rng=None) -> tuple[np.ndarray, np.ndarray]:
    """Marker pixels over configurations qs (K, 6), stacked: (m1, m2), each (2, 8K)."""
    pix = [world.pixels(q, noise_px, rng) for q in qs]
    return np.hstack([p[0] for p in pix]), np.hstack([p[1] for p in pix])


def h_pe_from_cameras(stereo, world) -> np.ndarray:
    """True H_PE (4, 4) of a stereo object (attributes P1, P2), from the cameras.

    Solves mu_k P_k = P_k^E H (k = 1, 2) for H and mu_k in least squares. The sign
    makes mu_1 > 0, so oriented points (zeta1 > 0) in front of camera 1 map to
    positive multiples of (X, 1). Unit Frobenius norm.
    """
    rows = []
    for Pp, cam in zip((stereo.P1, stereo.P2), world.cameras):
        Pe = cam.P / np.linalg.norm(cam.P)
        Pp = np.asarray(Pp) / np.linalg.norm(Pp)
        # (Pe H)_{ab} = sum_c Pe[a, c] H[c, b]; unknown x = [H.ravel() (16), mu1, mu2].
        A = np.zeros((12, 18))
        for a in range(3):
            for b in range(4):
                A[4 * a + b, b:16:4] = Pe[a]
                A[4 * a + b, 16 + len(rows)] = -Pp[a, b]
        rows.append(A)
    x = np.linalg.svd(np.vstack(rows))[2][-1]
    if x[16] < 0:
        x = -x
    H = x[:16].reshape(4, 4)
    return H / np.linalg.norm(H)


def h_pe_from_points(M_P, X_E) -> np.ndarray:
    """H (4, 4) with X_E ~ H M_P by a normalized 4D DLT; M_P (4, N), X_E (3, N), N >= 5.

    The sign makes the scales positive on average (sum over points of the
    projection of H M_P on (X, 1)).
    """
    Y = homogeneous(X_E)

    def normalizer(Z):
        # Points to centroid 0, mean distance sqrt(3) in their own affine chart.
        z = Z[:3] / Z[3]
        c = z.mean(axis=1)
        s = np.sqrt(3.0) / np.linalg.norm(z - c[:, None], axis=0).mean()
        T = np.eye(4)
        T[:3, :3] *= s
        T[:3, 3] = -s * c
        return T

    TM, TY = normalizer(M_P), normalizer(Y)
    A_, B_ = TM @ M_P, TY @ Y
    A_ = A_ / np.linalg.norm(A_, axis=0)
    rows = []
    # B_i x (H A_i) = 0: for each pair (r, s), B_r (H A)_s - B_s (H A)_r = 0.
    for r in range(4):
        for s in range(r + 1, 4):
            R = np.zeros((M_P.shape[1], 16))
            R[:, 4 * s : 4 * s + 4] = (B_[r] * A_).T
            R[:, 4 * r : 4 * r + 4] -= (B_[s] * A_).T
            rows.append(R)
    h = np.linalg.svd(np.vstack(rows))[2][-1]
    H = np.linalg.solve(TY, h.reshape(4, 4) @ TM)
    scales = np.einsum("in,in->n", H @ M_P, Y) / np.einsum("in,in->n", Y, Y)
    if scales.sum() < 0:
        H = -H
    return H / np.linalg.norm(H)


def true_projective_operators(world, H_PE, q=None) -> np.ndarray:
    """(6, 4, 4) H_PE^-1 T_j|q H_PE: the joint operators at q (default q_home) in the frame."""
    q = world.q_home if q is None else q
    H_inv = np.linalg.inv(H_PE)
    return np.array([H_inv @ T @ H_PE for T in world.euclidean_operators_at(q)])
