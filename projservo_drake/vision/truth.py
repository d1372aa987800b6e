"""Ground truth for the detector: how much of each marker sphere a camera sees.

Only tests, benchmarks and analysis use this (it needs the true poses and a
depth image). Pure numpy.
"""

import numpy as np


def sphere_visibility(depth, camera, centres_W, radius: float, *, tol_m: float = 2e-3):
    """(N,) fraction of each sphere's image that is visible in ``depth``.

    depth: (H, W) z-depth image (m) rendered by ``camera`` (a
    :class:`~projservo_drake.rig.PinholeCamera`); centres_W: (3, N) sphere
    centres (world); radius (m). A pixel of a sphere's image (its ray meets the
    sphere) is visible when it lies in the image and the rendered depth equals
    the depth of the sphere's front surface there (within ``tol_m``). 0 for a
    sphere behind the camera.
    """
    depth = np.asarray(depth, float)
    H, W = depth.shape
    K = camera.K
    Kinv = np.linalg.inv(K)
    c_C = camera.to_camera(centres_W)
    out = np.zeros(c_C.shape[1])
    for k in range(c_C.shape[1]):
        c = c_C[:, k]
        if c[2] <= radius:
            continue
        uv = (K @ (c / c[2]))[:2]
        r_px = K[0, 0] * radius / (c[2] - radius) * 1.5 + 2.0
        u0, u1 = int(np.floor(uv[0] - r_px)), int(np.ceil(uv[0] + r_px))
        v0, v1 = int(np.floor(uv[1] - r_px)), int(np.ceil(uv[1] + r_px))
        us, vs = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        rays = Kinv @ np.vstack([us.ravel(), vs.ravel(), np.ones(us.size)])
        rays /= np.linalg.norm(rays, axis=0)
        b = rays.T @ c
        disc = b**2 - (c @ c - radius**2)
        hit = disc > 0
        if not hit.any():
            continue
        t = b[hit] - np.sqrt(disc[hit])
        z = t * rays[2, hit]
        u, v = us.ravel()[hit], vs.ravel()[hit]
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        seen = np.zeros(u.shape, bool)
        seen[inside] = np.abs(depth[v[inside], u[inside]] - z[inside]) <= tol_m
        out[k] = seen.mean()
    return out
