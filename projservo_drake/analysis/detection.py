"""Accuracy of the rendered sensor's detections against ground truth.

Reads a run's ``log.npz`` (observations with their capture times, and the
monitor's true marker projections and joint positions at the frame times),
re-renders depth at each captured configuration to know which markers were
really visible, and scores the detector: pixel error of what it reports,
identity swaps, markers missed while fully visible, markers reported while
hidden or outside the image.
"""

import numpy as np

from projservo_drake.observations import unpack_observation
from projservo_drake.vision.truth import sphere_visibility
from projservo_drake.world import marker_positions

# Visible fraction (sphere image pixels seen, see vision.truth) above which a
# marker must be detected, and below which it must be reported missing. The
# tessellated sphere leaves a few limb pixels of the exact sphere unseen, so a
# fully visible marker scores 0.97..1; an off-face marker whose own post hides
# a notch of its top scores about 0.98, and the detector may reject it as not
# round.
FULLY_VISIBLE = 0.985
HIDDEN = 0.5
# A detection farther than this from its marker's true projection counts as a
# wrong identity (or a gross error).
SWAP_PX = 2.0


def perspective_offset_px(camera, p_W, radius: float) -> np.ndarray:
    """(N,) distance (px) between a sphere's image centre and its centre's projection.

    The image of a sphere is an ellipse spanning tan(theta -+ alpha) radially
    (theta: angle of the centre off the optical axis, alpha = asin(r / d)).
    """
    c = camera.to_camera(p_W)
    d = np.linalg.norm(c, axis=0)
    theta = np.arccos(np.clip(c[2] / d, -1, 1))
    alpha = np.arcsin(np.clip(radius / d, 0, 1))
    centre = 0.5 * (np.tan(theta + alpha) + np.tan(theta - alpha))
    return camera.K[0, 0] * (centre - np.tan(theta))


def evaluate_detection(log, renderer, *, radius: float, stride: int = 1) -> dict:
    """Scores the detections of a run.

    log: the mapping of a run's ``log.npz``; renderer: an
    :class:`~projservo_drake.systems.rendered.OfflineStereoRenderer` of the same
    scenario (for the depth images); radius: marker radius (m); stride: score
    every ``stride``-th capture.
    """
    world = renderer.world
    n = world.tool.n_markers
    t_mon = np.asarray(log["t"])
    true_px = np.asarray(log["monitor_true_px"])
    q_log = np.asarray(log["monitor_q"])
    seen = {}
    for x in np.asarray(log["observations"]).T:
        obs = unpack_observation(x, n)
        if obs.t_capture >= 0:
            seen[round(obs.t_capture, 9)] = obs
    captures = sorted(seen)[::stride]
    errors, offsets = [], []
    counts = dict(
        frames=0,
        detections=0,
        swaps=0,
        missed_visible=0,
        reported_hidden=0,
        partial_detected=0,
        partial_missing=0,
        ideal_disagreements=0,
    )
    worst = worst_full = 0.0
    for tc in captures:
        i = int(np.argmin(np.abs(t_mon - tc)))
        if abs(t_mon[i] - tc) > 1e-6:
            continue
        obs = seen[tc]
        X_WT = renderer.tool_pose(q_log[:, i])
        p_W = marker_positions(X_WT, world.tool)
        depth = renderer.render_depth(q_log[:, i])
        counts["frames"] += 1
        for k, cam in enumerate(world.cameras):
            truth = true_px[2 * n * k : 2 * n * (k + 1)].reshape(2, n, -1)[:, :, i]
            uv = obs.m1 if k == 0 else obs.m2
            valid = obs.valid1 if k == 0 else obs.valid2
            vis = sphere_visibility(depth[k], cam, p_W, radius)
            err = np.linalg.norm(uv - truth, axis=0)
            full, hidden = vis >= FULLY_VISIBLE, vis < HIDDEN
            counts["detections"] += int(valid.sum())
            counts["swaps"] += int(np.sum(valid & (err > SWAP_PX)))
            counts["missed_visible"] += int(np.sum(full & ~valid))
            counts["reported_hidden"] += int(np.sum(hidden & valid))
            partial = ~full & ~hidden
            counts["partial_detected"] += int(np.sum(partial & valid))
            counts["partial_missing"] += int(np.sum(partial & ~valid))
            ideal_valid = cam.in_image(*cam.project(p_W)) & ~(
                world.tool.on_face & (_face_away(X_WT, world.tool, cam))
            )
            counts["ideal_disagreements"] += int(np.sum(ideal_valid != valid))
            ok = valid & (err <= SWAP_PX)
            errors.append(uv[:, ok] - truth[:, ok])
            if ok.any():
                worst = max(worst, float(err[ok].max()))
            if (ok & full).any():
                worst_full = max(worst_full, float(err[ok & full].max()))
            offsets.append(perspective_offset_px(cam, p_W[:, full], radius))
    e = np.hstack(errors) if errors else np.zeros((2, 0))
    off = np.hstack(offsets) if offsets else np.zeros(0)
    return dict(
        detection_rms_px=float(np.sqrt(np.mean(np.sum(e**2, axis=0)))) if e.size else float("nan"),
        detection_max_px=worst,
        detection_max_fully_visible_px=worst_full,
        detection_mean_px=[float(m) for m in e.mean(axis=1)] if e.size else [np.nan, np.nan],
        perspective_offset_mean_px=float(off.mean()) if off.size else float("nan"),
        perspective_offset_max_px=float(off.max()) if off.size else float("nan"),
        **counts,
    )


def _face_away(X_WT, tool, cam) -> bool:
    X_WF = X_WT @ tool.X_TF
    return bool(X_WF[:3, 2] @ (cam.p_WC - X_WF[:3, 3]) <= 0)
