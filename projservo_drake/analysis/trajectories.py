"""Generated trajectories drawn in the image, like the paper's Figs. 6-7.

The task of a scenario is partitioned at its start (paper [17]-[22]) from the
identified projective model and the start and goal images; the trajectory
``H_d(σ) A`` [23]-[24] is sampled for a profile and drawn as the face polygon
and the markers seen from the left camera of the rig (the identified camera
``P1``: a viewpoint at the rig), with the visibility test of section 4.2 for
both cameras along the way.
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from projservo_drake.projective import trajectory as traj  # noqa: E402

PROFILES = {
    "linear": dict(order=traj.SIMULTANEOUS, kind=traj.LINEAR),
    "translation-first": dict(order=traj.TRANSLATION_FIRST, kind=traj.LINEAR),
}


def task_partition(scenario):
    """(model, generator guidance, current points, face indices) at the task's start."""
    from projservo_drake.diagram import task_observations
    from projservo_drake.identify import projective_model_for
    from projservo_drake.observations import unpack_points
    from projservo_drake.systems.generator import TrajectoryGenerator
    from projservo_drake.systems.reconstruction import reconstruct

    model, _ = projective_model_for(scenario)
    world, q, _, start, goal = task_observations(scenario, seed=[scenario.sensor.seed, 0])
    N = world.tool.n_markers
    A, valid, _ = unpack_points(reconstruct(model.stereo, start), N)
    At, valid_t, _ = unpack_points(reconstruct(model.stereo, goal), N)
    gen = TrajectoryGenerator(
        model=model, on_face=world.tool.on_face, config=scenario.trajectory, rate_hz=1, offset_s=0
    )
    g = gen.compute(A, valid, At, valid_t, q)
    face = np.flatnonzero(world.tool.on_face & valid)
    return model, g, A[:, valid], At[:, valid], face, world.tool.on_face[valid]


def _face_polygon(uv, on_face):
    """Face markers ordered around their centroid (a simple polygon)."""
    f = uv[:, on_face]
    c = f.mean(axis=1, keepdims=True)
    order = np.argsort(np.arctan2(f[1] - c[1], f[0] - c[0]))
    return f[:, order]


def draw_trajectory(scenario, out_dir, *, samples: int = 9) -> dict:
    """Writes ``trajectory_<profile>.png`` for each profile and ``trajectories.json``.

    Returns {profile: {"visible": bool, "visible_per_camera": [bool, bool]}}.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model, g, A, At, _, on_face = task_partition(scenario)
    if g.partition is None or g.status != 0:
        raise ValueError(f"the task cannot be partitioned at its start (status {g.status.name})")
    p = g.partition
    centres = model.stereo.optical_centres()
    t_star = scenario.trajectory.t_star_s
    summary = {}
    for name, kw in PROFILES.items():
        profiles = traj.ordered_profiles(kw["order"], kind=kw["kind"], t_star=t_star)
        sig = np.linspace(0.0, profiles.end(), 200)
        dense = traj.sample_trajectory(p, A, profiles, centres, sig)
        show = np.linspace(0, len(sig) - 1, samples).round().astype(int)
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        cmap = plt.get_cmap("viridis")
        for j, k in enumerate(show):
            uv = model.stereo.project(dense.points[k])[0]
            poly = _face_polygon(uv, on_face)
            color = cmap(j / max(len(show) - 1, 1))
            vis = bool(dense.visible[k].all())
            ax.fill(poly[0], poly[1], color=color, alpha=0.25 if vis else 0.05)
            ax.plot(
                np.append(poly[0], poly[0, 0]),
                np.append(poly[1], poly[1, 0]),
                "-" if vis else "--",
                color=color if vis else "red",
                lw=1.2,
            )
            ax.plot(uv[0], uv[1], ".", color=color, ms=4)
        # centre path
        cen = np.array(
            [model.stereo.project(dense.points[k])[0].mean(axis=1) for k in range(len(sig))]
        )
        ax.plot(cen[:, 0], cen[:, 1], "k-", lw=0.8, label="face-centre path")
        goal_uv = model.stereo.project(At)[0]
        ax.plot(goal_uv[0], goal_uv[1], "x", color="green", label="goal markers")
        ax.invert_yaxis()
        ax.set_aspect("equal")
        per_camera = [bool(dense.visible[:, c].all()) for c in range(dense.visible.shape[1])]
        held = all(per_camera)
        ax.set_title(
            f"{name} μ: τ={p.tau:.3f}, θr={np.degrees(p.theta_r):.1f}°, "
            f"θp={np.degrees(p.theta_p):.1f}°\nvisibility {'held' if held else 'LOST'} "
            f"(left {per_camera[0]}, right {per_camera[1]}); start dark, end light",
            fontsize=9,
        )
        ax.set_xlabel("u (px), left camera")
        ax.set_ylabel("v (px)")
        ax.legend(fontsize=7, loc="best")
        fig.savefig(out / f"trajectory_{name}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
        summary[name] = {"visible": held, "visible_per_camera": per_camera}
    summary["partition"] = {
        "tau": p.tau,
        "theta_r_deg": float(np.degrees(p.theta_r)),
        "theta_p_deg": float(np.degrees(p.theta_p)),
        "theta_s_deg": float(np.degrees(g.theta_s)),
    }
    (out / "trajectories.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
