"""Coloured-sphere marker detection in one RGB image (pure numpy/OpenCV).

Each marker is a sphere of its own hue. :func:`detect_markers` segments the
image by hue (HSV), splits the segments into connected blobs, rejects blobs of
the wrong size or shape, and returns the sub-pixel centroid (image moments) of
the one blob of each marker's hue. Identity comes from the colour alone, never
from the order of detection. A marker whose blob is missing, ambiguous,
truncated by the image border or cut by an occluder (not round any more) is
reported missing.

Pixel convention: (u, v) with the centre of the top-left pixel at (0, 0), the
convention of :class:`projservo_drake.rig.PinholeCamera` and OpenCV.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np


def _hue_deg(rgb) -> float:
    r, g, b = (float(c) for c in rgb)
    hsv = cv2.cvtColor(np.array([[[r, g, b]]], np.float32), cv2.COLOR_RGB2HSV)
    return float(hsv[0, 0, 0])


@dataclass(frozen=True)
class MarkerPalette:
    """The markers' colours and the detector's acceptance limits.

    hues_deg: (N,) hue of marker k (deg, [0, 360)); marker k is the blob of
    that hue. A pixel belongs to marker k when its hue is within
    ``hue_tol_deg`` of it (and of no other), its saturation is at least
    ``min_saturation`` and its value at least ``min_value`` (0..255).
    A blob is accepted when its equivalent radius sqrt(area / pi) lies in
    [``min_radius_px``, ``max_radius_px``], the ratio of its principal axes is at
    most ``max_aspect``, and its nearest boundary pixel is at least
    ``min_roundness`` times as far from the centroid as its farthest one (a
    sphere partly hidden is no longer round).
    """

    hues_deg: np.ndarray
    hue_tol_deg: float = 15.0
    min_saturation: int = 110
    min_value: int = 35
    min_radius_px: float = 2.0
    max_radius_px: float = 60.0
    max_aspect: float = 1.25
    min_roundness: float = 0.75
    _lut: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        hues = np.asarray(self.hues_deg, float) % 360.0
        object.__setattr__(self, "hues_deg", hues)
        if len(hues) > 254:
            raise ValueError("at most 254 marker colours")
        # OpenCV's 8-bit hue is in [0, 180): degrees / 2.
        h = np.arange(256) * 2.0
        d = np.abs((h[:, None] - hues[None, :] + 180.0) % 360.0 - 180.0)
        lut = np.full(256, 255, np.uint8)
        near = d <= self.hue_tol_deg
        unique = near.sum(axis=1) == 1
        lut[unique] = np.argmax(near[unique], axis=1)
        lut[180:] = 255
        object.__setattr__(self, "_lut", lut)

    @classmethod
    def from_rgb(cls, colors, **limits) -> "MarkerPalette":
        """Palette from (N, 3) RGB colours in [0, 1] (the markers' diffuse colours)."""
        return cls(np.array([_hue_deg(c) for c in np.asarray(colors, float)]), **limits)

    @property
    def n_markers(self) -> int:
        return len(self.hues_deg)

    def labels(self, image_rgb: np.ndarray) -> np.ndarray:
        """(H, W) uint8: the marker index of each pixel, 255 where none."""
        img = np.asarray(image_rgb)
        if img.shape[2] == 4:
            rgb = cv2.cvtColor(img, cv2.COLOR_RGBA2RGB)
        else:
            rgb = np.ascontiguousarray(img)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        lab = cv2.LUT(hsv[..., 0], self._lut)
        strong = cv2.inRange(hsv, (0, self.min_saturation, self.min_value), (255, 255, 255))
        # 255 | label = 255: weak pixels belong to no marker.
        return cv2.bitwise_or(lab, cv2.bitwise_not(strong))


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def _blob_centroid(mask: np.ndarray, palette: MarkerPalette):
    """(cx, cy, area) of a blob mask in its crop, or None when rejected by shape."""
    m = cv2.moments(mask, binaryImage=True)
    area = m["m00"]
    if area <= 0:
        return None
    r_eq = np.sqrt(area / np.pi)
    if not palette.min_radius_px <= r_eq <= palette.max_radius_px:
        return None
    cx, cy = m["m10"] / area, m["m01"] / area
    mu20, mu02, mu11 = m["mu20"] / area, m["mu02"] / area, m["mu11"] / area
    root = np.sqrt(((mu20 - mu02) / 2.0) ** 2 + mu11**2)
    lam1, lam2 = (mu20 + mu02) / 2.0 + root, (mu20 + mu02) / 2.0 - root
    if lam2 <= 0 or np.sqrt(lam1 / lam2) > palette.max_aspect:
        return None
    # Boundary pixels (mask minus its erosion) of a whole disc all lie at about
    # its radius from the centroid; a cut by an occluder comes much closer.
    edge = mask - cv2.erode(mask, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    ys, xs = np.nonzero(edge)
    dist = np.hypot(xs - cx, ys - cy)
    if dist.min() + 0.5 < palette.min_roundness * (dist.max() + 0.5):
        return None
    return cx, cy, area


def detect_markers(image_rgb: np.ndarray, palette: MarkerPalette, *, K=None):
    """Marker centres in one image.

    image_rgb: (H, W, 3) or (H, W, 4) uint8, RGB(A). palette: the markers.
    K: optional (3, 3) intrinsics; when given, each centroid is corrected for
    the perspective offset of a sphere's image (:func:`sphere_centre_from_blob`).
    Returns (uv (2, N) float, NaN where missing; valid (N,) bool).
    """
    img = np.asarray(image_rgb)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3|4) uint8 image, got {img.shape} {img.dtype}")
    height, width = img.shape[:2]
    n = palette.n_markers
    uv = np.full((2, n), np.nan)
    areas = np.zeros(n)
    lab = palette.labels(img)
    coloured = (lab != 255).astype(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(coloured, connectivity=8)
    found = [[] for _ in range(n)]
    min_area = np.pi * palette.min_radius_px**2
    for c in range(1, count):
        x, y, w, h, a = stats[c]
        if a < min_area:
            continue
        crop = lab[y : y + h, x : x + w]
        touches_border = x == 0 or y == 0 or x + w == width or y + h == height
        for k in np.unique(crop):
            if k == 255:
                continue
            mask = (crop == k).astype(np.uint8)
            pieces, pl, pstats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
            for p in range(1, pieces):
                px, py, pw, ph, pa = pstats[p]
                if pa < min_area:
                    continue
                on_border = touches_border and (
                    x + px == 0 or y + py == 0 or x + px + pw == width or y + py + ph == height
                )
                piece = (pl[py : py + ph, px : px + pw] == p).astype(np.uint8)
                blob = None if on_border else _blob_centroid(piece, palette)
                # A rejected blob of this colour still counts: it makes the marker
                # ambiguous unless it is much smaller than the accepted one.
                found[k].append((pa, blob, x + px, y + py))
    for k in range(n):
        if not found[k]:
            continue
        found[k].sort(key=lambda f: -f[0])
        area, blob, ox, oy = found[k][0]
        if blob is None or (len(found[k]) > 1 and found[k][1][0] > 0.25 * area):
            continue
        uv[:, k] = (ox + blob[0], oy + blob[1])
        areas[k] = blob[2]
    valid = np.isfinite(uv[0])
    if K is not None and valid.any():
        uv[:, valid] = sphere_centre_from_blob(uv[:, valid], areas[valid], K)
    return uv, valid


def sphere_centre_from_blob(uv_blob, area_px, K) -> np.ndarray:
    """Projection of a sphere's centre from the centroid and area of its image.

    Under perspective a sphere images to an ellipse whose centre lies farther
    from the principal point than the projection of the sphere's centre: with
    tan(theta) the normalized distance of the centre's projection and alpha the
    half-angle of the cone tangent to the sphere, the ellipse spans
    tan(theta -+ alpha) radially, so its centre is at
    rho = tan(theta) (1 + t^2) / (1 - tan(theta)^2 t^2), t = tan(alpha).
    t comes from the area (pi t^2 / cos(theta)^3 in normalized units, to first
    order), and the relation is inverted exactly for tan(theta).
    uv_blob: (2, M) centroids (px); area_px: (M,) blob areas; K: (3, 3).
    Returns (2, M) corrected pixels.
    """
    uv_blob = np.asarray(uv_blob, float)
    K = np.asarray(K, float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x = np.array([(uv_blob[0] - cx) / fx, (uv_blob[1] - cy) / fy])
    rho = np.hypot(x[0], x[1])
    cos3 = (1.0 + rho**2) ** -1.5
    t2 = np.asarray(area_px, float) / (fx * fy) * cos3 / np.pi
    a = 1.0 + t2
    mag = 2.0 * rho / (a + np.sqrt(a**2 + 4.0 * rho**2 * t2))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(rho > 0, mag / np.where(rho > 0, rho, 1.0), 1.0 / a)
    x = x * scale
    return np.array([fx * x[0] + cx, fy * x[1] + cy])
