"""Figures of the paper's section 6 (Figs 5, 8-13), from results folders.

Each function takes one or more results folders written by ``projservo run``
(``log.npz``, ``metrics.json``) and writes one PNG. Matplotlib with the Agg
backend: no display needed.
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

CAMERA_NAMES = ("left camera", "right camera")


class Run:
    """A results folder: its log arrays and metrics."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.log = dict(np.load(self.folder / "log.npz"))
        self.metrics = json.loads((self.folder / "metrics.json").read_text())
        self.label = self.metrics.get("controller", self.folder.name)

    @property
    def t(self):
        return self.log["t"]

    def true_px(self, camera: int):
        """(2, N, T) true pixel trajectories of every marker in one camera."""
        px = self.log["monitor_true_px"]
        n = px.shape[0] // 4
        u = px[(2 * camera) * n : (2 * camera + 1) * n]
        v = px[(2 * camera + 1) * n : (2 * camera + 2) * n]
        return np.stack([u, v])

    def goal_px(self, camera: int):
        g = self.log["goal_observation"]
        n = (len(g) - 1) // 6
        return g[(2 * camera) * n : (2 * camera + 1) * n], g[
            (2 * camera + 1) * n : (2 * camera + 2) * n
        ]

    @property
    def occluded(self):
        """(2, T) bool: face turned away from each camera."""
        return self.log["monitor_visibility_cosine"] <= 0


def _save(fig, out):
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def image_trajectories(folders, out, *, title="Marker image trajectories"):
    """Figs 5/8: markers' image paths in both cameras, per law (rows).

    Samples where the face is turned away from that camera are drawn red.
    """
    runs = [Run(f) for f in folders]
    fig, axes = plt.subplots(len(runs), 2, figsize=(10, 4.2 * len(runs)), squeeze=False)
    for r, run in enumerate(runs):
        w, h = run.log.get("image_size", np.array([640, 480]))
        for c in range(2):
            ax = axes[r, c]
            uv = run.true_px(c)
            occ = run.occluded[c]
            for i in range(uv.shape[1]):
                ax.plot(uv[0, i], uv[1, i], "-", lw=0.8, color="tab:blue", alpha=0.7)
                ax.plot(uv[0, i, occ], uv[1, i, occ], ".", ms=2, color="red")
            ax.plot(uv[0, :, 0], uv[1, :, 0], "o", mfc="none", color="k", label="start")
            gu, gv = run.goal_px(c)
            ax.plot(gu, gv, "x", color="green", label="goal")
            gu, gv = gu[np.isfinite(gu)], gv[np.isfinite(gv)]
            # Zoom on the markers (inside the image), keep the image's orientation.
            inside = (uv[0] >= 0) & (uv[0] <= w) & (uv[1] >= 0) & (uv[1] <= h)
            us = np.concatenate([uv[0][inside], gu])
            vs = np.concatenate([uv[1][inside], gv])
            pad = 20.0
            ax.set_xlim(max(0, us.min() - pad), min(w, us.max() + pad))
            ax.set_ylim(min(h, vs.max() + pad), max(0, vs.min() - pad))
            ax.set_aspect("equal")
            status = run.metrics.get("status")
            ax.set_title(
                f"{run.label}, {CAMERA_NAMES[c]}\n{status}, face turned away in {occ.sum()} frames",
                fontsize=9,
            )
            if r == 0 and c == 0:
                ax.plot([], [], ".", color="red", label="face turned away")
                ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(title)
    return _save(fig, out)


def centre_paths(folders, out, *, labels=None, title="Face-centre path"):
    """Fig 9: the face centre's deviation from the straight start-goal line over time
    and its path seen along the rig's roll axis."""
    runs = [Run(f) for f in folders]
    labels = labels or [r.label for r in runs]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for run, lab in zip(runs, labels):
        dev = run.log["monitor_centre_deviation_m"][0] * 1e3
        a1.plot(run.t, dev, label=f"{lab} (max {dev.max():.1f} mm)")
        c = run.log["monitor_centre"]
        a2.plot((c[0] - c[0, 0]) * 1e3, (c[2] - c[2, 0]) * 1e3, label=lab)
    a1.set_xlabel("time (s)")
    a1.set_ylabel("distance from the straight line (mm)")
    a1.legend(fontsize=7)
    a2.set_xlabel("x - x0 (mm)")
    a2.set_ylabel("z - z0 (mm)")
    a2.set_aspect("equal", adjustable="datalim")
    a2.set_title("centre path (world x-z)")
    fig.suptitle(title)
    return _save(fig, out)


def euclidean_task_angles(run: Run):
    """Ground truth (T, 4): centre distance (m), hinge, planar and total angles (rad)."""
    R = run.log["monitor_tool_rotation"].T.reshape(-1, 3, 3)
    X_TF = run.log["X_TF"]
    Rg = run.log["X_WT_goal"][:3, :3] @ X_TF[:3, :3]
    n_goal = Rg[:, 2]
    c_goal = (run.log["X_WT_goal"] @ X_TF)[:3, 3]
    out = []
    for k in range(len(R)):
        RF = R[k] @ X_TF[:3, :3]
        n = RF[:, 2]
        hinge = float(np.arccos(np.clip(n @ n_goal, -1, 1)))
        D = Rg @ RF.T  # remaining rotation
        total = float(np.arccos(np.clip((np.trace(D) - 1) / 2, -1, 1)))
        # in-plane angle: after the hinge, the rotation about the normal
        axis = np.cross(n, n_goal)
        if np.linalg.norm(axis) > 1e-9:
            axis /= np.linalg.norm(axis)
            Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            Rh = np.eye(3) + np.sin(hinge) * Kx + (1 - np.cos(hinge)) * Kx @ Kx
        else:
            Rh = np.eye(3)
        Rp = Rg @ (Rh @ RF).T
        planar = float(np.arccos(np.clip((np.trace(Rp) - 1) / 2, -1, 1)))
        c = run.log["monitor_centre"][:, k]
        out.append([np.linalg.norm(c - c_goal), hinge, planar, total])
    return np.array(out)


def control_errors(folder, out, *, title=None):
    """Figs 10/11: the controller's errors over time (log scale), Euclidean truth overlaid.

    Uses the generator's logged errors when the run has them (direct laws); the
    Euclidean ground-truth hinge, planar and total angles are always drawn.
    """
    run = Run(folder)
    gt = euclidean_task_angles(run)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    a1.semilogy(run.t, np.maximum(gt[:, 0] * 1e3, 1e-3), "k-", label="|centre - goal| (mm, truth)")
    names = {1: "hinge θr", 2: "planar θp", 3: "fused θs"}
    for k, style in ((1, "--"), (2, ":"), (3, "-")):
        a2.semilogy(
            run.t, np.maximum(np.degrees(gt[:, k]), 1e-3), "k" + style, label=f"{names[k]} (truth)"
        )
    if "guidance_t" in run.log:
        g = run.log["guidance"]
        tg = run.log["guidance_t"]
        ok = g[0] == 0
        a1.semilogy(tg[ok], np.abs(g[1, ok]), "C0-", label="τ (projective, unknown scale)")
        for k, (row, col) in enumerate(((2, "C1"), (3, "C2"), (4, "C3"))):
            a2.semilogy(
                tg[ok],
                np.maximum(np.degrees(np.abs(g[row, ok])), 1e-3),
                col,
                label=f"{names[k + 1]} (projective)",
            )
    a1.set_xlabel("time (s)")
    a1.set_title("translation error")
    a2.set_xlabel("time (s)")
    a2.set_ylabel("deg")
    a2.set_title("rotation errors")
    for a in (a1, a2):
        a.legend(fontsize=7)
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle(title or f"Control errors — {run.label}")
    return _save(fig, out)


def image_errors(folders, out, *, title="Marker image errors"):
    """Fig 12: max marker image error (px) of each camera over time."""
    runs = [Run(f) for f in folders]
    fig, ax = plt.subplots(figsize=(8, 4))
    for run in runs:
        e = run.log["monitor_image_error_px"]
        n = e.shape[0] // 2
        ax.semilogy(run.t, e[:n].max(axis=0), label=f"{run.label} left")
        ax.semilogy(run.t, e[n:].max(axis=0), "--", label=f"{run.label} right")
    ax.axhline(1.0, color="gray", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("max marker image error (px)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    return _save(fig, out)


def joint_trajectories(folders, out, *, labels=None, title="Joint trajectories"):
    """Fig 13: joint angles over time, one panel per run."""
    runs = [Run(f) for f in folders]
    labels = labels or [r.label for r in runs]
    fig, axes = plt.subplots(1, len(runs), figsize=(5.5 * len(runs), 3.8), squeeze=False)
    for ax, run, lab in zip(axes[0], runs, labels):
        q = np.degrees(run.log["monitor_q"])
        for j in range(q.shape[0]):
            ax.plot(run.t, q[j], label=f"q{j + 1}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("deg")
        ax.set_title(lab)
        ax.legend(fontsize=7, ncol=3)
    fig.suptitle(title)
    return _save(fig, out)
