"""Marker detector on synthetic images with known sub-pixel centres."""

import colorsys

import cv2
import numpy as np
import pytest

from projservo_drake.vision.detector import MarkerPalette, detect_markers, sphere_centre_from_blob

HUES = np.array([0.0, 60, 100, 150, 190, 230, 270, 310])
PALETTE = MarkerPalette(HUES)
BACKGROUND = (77, 77, 77)
SS = 8  # supersampling factor of the synthetic images


def _rgb(hue_deg, value=1.0):
    return tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(hue_deg / 360.0, 1.0, value))


def draw(size, discs, *, background=BACKGROUND):
    """RGB image (H, W, 3) of discs (u, v, radius px, rgb), drawn 8x supersampled.

    Centres are in the pixel-centre convention; the image is the box-filtered
    average of the supersampled one (anti-aliased edges).
    """
    w, h = size
    big = np.empty((h * SS, w * SS, 3), np.uint8)
    big[:] = background
    for u, v, r, rgb in discs:
        # Pixel centre (u, v) -> supersampled coordinates of that point.
        centre = (int(round(((u + 0.5) * SS - 0.5) * 16)), int(round(((v + 0.5) * SS - 0.5) * 16)))
        cv2.circle(big, centre, int(round(r * SS * 16)), rgb, -1, cv2.LINE_8, shift=4)
    return cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)


def _layout(rng, n=8, size=(320, 240), r=6.0):
    """Well separated sub-pixel centres."""
    pts = []
    while len(pts) < n:
        p = rng.uniform([20, 20], [size[0] - 20, size[1] - 20])
        if all(np.hypot(*(p - q)) > 4 * r for q in pts):
            pts.append(p)
    return np.array(pts).T


def test_subpixel_centres_of_all_markers():
    rng = np.random.default_rng(0)
    errs = []
    for _ in range(10):
        uv = _layout(rng)
        r = rng.uniform(4.0, 9.0)
        img = draw((320, 240), [(u, v, r, _rgb(h)) for (u, v), h in zip(uv.T, HUES)])
        found, valid = detect_markers(img, PALETTE)
        assert valid.all()
        errs.append(found - uv)
    errs = np.hstack(errs)
    assert np.sqrt(np.mean(np.sum(errs**2, axis=0))) < 0.1
    assert np.abs(errs).max() < 0.25


def test_identity_comes_from_colour_not_order():
    rng = np.random.default_rng(1)
    uv = _layout(rng)
    perm = rng.permutation(8)
    # Marker k drawn with the colour of marker perm[k]: the detector must put
    # each centre at the index of its colour.
    img = draw((320, 240), [(u, v, 6.0, _rgb(HUES[perm[k]])) for k, (u, v) in enumerate(uv.T)])
    found, valid = detect_markers(img, PALETTE)
    assert valid.all()
    np.testing.assert_allclose(found[:, perm], uv, atol=0.25)
    # RGBA input and darker shades of the same hues give the same answer.
    rgba = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
    np.testing.assert_allclose(detect_markers(rgba, PALETTE)[0], found)
    dark = draw(
        (320, 240), [(u, v, 6.0, _rgb(HUES[perm[k]], 0.5)) for k, (u, v) in enumerate(uv.T)]
    )
    np.testing.assert_allclose(detect_markers(dark, PALETTE)[0][:, perm], uv, atol=0.25)


def test_occluded_and_out_of_image_markers_are_missing():
    discs = [
        (60.0, 60.0, 7.0, _rgb(HUES[0])),  # whole
        (150.0, 60.0, 7.0, _rgb(HUES[1])),  # a third hidden by a grey bar, below
        (3.0, 120.0, 7.0, _rgb(HUES[2])),  # cut by the left border
        (340.0, 120.0, 7.0, _rgb(HUES[3])),  # centre outside the image
        (200.0, 180.0, 7.0, _rgb(HUES[4])),  # hidden behind the marker drawn next
        (202.0, 180.0, 8.0, _rgb(HUES[5])),
    ]
    img = draw((320, 240), discs)
    img[48:56, 140:160] = (200, 200, 200)  # occluder across the top of marker 1
    found, valid = detect_markers(img, PALETTE)
    np.testing.assert_array_equal(valid, [True, False, False, False, False, True, False, False])
    assert np.isnan(found[:, ~valid]).all()
    np.testing.assert_allclose(found[:, 0], [60, 60], atol=0.15)


def test_blobs_of_wrong_size_or_shape_are_rejected():
    img = draw(
        (320, 240),
        [(60.0, 60.0, 1.0, _rgb(HUES[0])), (160.0, 120.0, 80.0, _rgb(HUES[1]))],
    )
    cv2.rectangle(img, (200, 30), (260, 42), _rgb(HUES[2]), -1)  # a long bar
    # A marker and a stray blob of its colour as large: ambiguous, reported missing.
    img2 = draw((320, 240), [(60.0, 60.0, 6.0, _rgb(HUES[3])), (200.0, 60.0, 6.0, _rgb(HUES[3]))])
    _, valid = detect_markers(img, PALETTE)
    assert not valid.any()
    _, valid2 = detect_markers(img2, PALETTE)
    assert not valid2.any()


def test_colours_between_palette_hues_and_grey_are_ignored():
    # Orange (the arm's 34 deg) and unsaturated colours match no marker.
    img = draw((320, 240), [(60.0, 60.0, 7.0, _rgb(34.0)), (160.0, 60.0, 7.0, (150, 130, 130))])
    _, valid = detect_markers(img, PALETTE)
    assert not valid.any()
    with pytest.raises(ValueError):
        detect_markers(np.zeros((10, 10)), PALETTE)


def test_palette_from_rgb_matches_hues():
    rgb = [colorsys.hsv_to_rgb(h / 360.0, 1, 1) for h in HUES]
    np.testing.assert_allclose(MarkerPalette.from_rgb(rgb).hues_deg, HUES, atol=0.05)


def test_sphere_centre_correction_inverts_the_perspective_offset():
    # A sphere of radius R at distance d along direction theta: its image spans
    # tan(theta -+ alpha); the correction maps the ellipse centre back to tan(theta).
    f, c = 800.0, 320.0
    K = np.array([[f, 0, c], [0, f, c], [0, 0, 1.0]])
    for theta in (0.05, 0.2, 0.35):
        for R_over_d in (0.005, 0.02):
            alpha = np.arcsin(R_over_d)
            centre = 0.5 * (np.tan(theta + alpha) + np.tan(theta - alpha))
            half_major = 0.5 * (np.tan(theta + alpha) - np.tan(theta - alpha))
            # Minor semi-axis of the ellipse (normalized): tan(alpha) / cos(theta) to
            # first order... use the exact conic: b = sin(alpha) / sqrt(cos^2 th - sin^2 a).
            half_minor = np.sin(alpha) / np.sqrt(np.cos(theta) ** 2 - np.sin(alpha) ** 2)
            area = np.pi * half_major * half_minor * f * f
            uv = np.array([[c + f * centre], [c]])
            fixed = sphere_centre_from_blob(uv, [area], K)
            before = abs(uv[0, 0] - (c + f * np.tan(theta)))
            after = abs(fixed[0, 0] - (c + f * np.tan(theta)))
            assert after < 0.05 * before + 1e-6, (theta, R_over_d, before, after)
