"""Runs one closed-loop simulation and writes its results folder.

``results/`` layout: ``metrics.json`` (always, even when the run fails),
``log.npz`` (time series: the monitor's columns and the observations) and
``scenario.yaml`` (the resolved scenario).
"""

import json
import time
import traceback
from pathlib import Path

import numpy as np

from projservo_drake.analysis.metrics import compute_metrics, empty_metrics, guarded_frames
from projservo_drake.scenario import Scenario, dump_scenario


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def run_scenario(
    scenario: Scenario,
    *,
    out_dir=None,
    meshcat=None,
    html=None,
    realtime_rate: float = 0.0,
    progress: bool = False,
    save_images=None,
) -> dict:
    """Builds and simulates ``scenario``; returns the metrics dict.

    save_images: a folder for the stereo frames as PNG (rendered sensor only).

    Build errors (ScenarioError) propagate before anything is written. Once the
    simulation has started, a failure still writes ``metrics.json`` with status
    ``error`` and the logs up to that time, then re-raises.
    """
    from pydrake.systems.analysis import Simulator

    from projservo_drake.diagram import build_closed_loop, initialize_context
    from projservo_drake.identify import projective_model_for
    from projservo_drake.systems.controllers import CONTROLLERS

    out = Path(out_dir) if out_dir is not None else None
    name = scenario.controller.name
    if meshcat is None and html is not None:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    model, model_source = None, None
    if CONTROLLERS[name].needs_projective_model:
        model, model_source = projective_model_for(scenario, progress=progress)
    loop = build_closed_loop(
        scenario, meshcat=meshcat, projective_model=model, save_images=save_images
    )
    diagram = loop.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    initialize_context(loop, context)
    simulator.set_target_realtime_rate(realtime_rate)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "scenario.yaml").write_text(dump_scenario(scenario))
        _write_json(out / "metrics.json", empty_metrics(scenario.name, name))
    if loop.visualizer is not None and html is not None:
        loop.visualizer.StartRecording()
    failed = None
    t_wall = time.perf_counter()
    try:
        simulator.Initialize()
        _advance(simulator, scenario.duration_s, progress)
    except Exception as e:  # keep the log, report, re-raise below
        failed = e
    wall = time.perf_counter() - t_wall
    metrics = _collect(loop, context, scenario, wall, failed is not None, out)
    if model is not None:
        metrics["projective_model"] = {"source": model_source, **_model_summary(model)}
        if out is not None:
            model.save(out / "projective_model.npz")
            _write_json(out / "metrics.json", metrics)
    if loop.visualizer is not None and html is not None:
        loop.visualizer.StopRecording()
        loop.visualizer.PublishRecording()
        Path(html).write_text(meshcat.StaticHtml())
    if failed is not None:
        if out is not None:
            (out / "error.txt").write_text("".join(traceback.format_exception(failed)))
        raise failed
    return metrics


def _model_summary(model) -> dict:
    keys = ("rms_px", "noise_estimate_px", "n_trials")
    return {k: model.summary.get(k) for k in keys if k in model.summary}


def _advance(simulator, duration: float, progress: bool) -> None:
    if not progress:
        simulator.AdvanceTo(duration)
        return
    from tqdm import tqdm

    steps = max(1, int(duration))
    with tqdm(total=steps, unit="sim s", leave=False) as bar:
        for k in range(1, steps + 1):
            status = simulator.AdvanceTo(duration * k / steps)
            bar.update(1)
            if status.reason() != status.ReturnReason.kReachedBoundaryTime:
                break


def _collect(loop, context, scenario, wall, failed, out) -> dict:
    mon_log = loop.monitor_log.FindLog(context)
    obs_log = loop.observation_log.FindLog(context)
    t = mon_log.sample_times()
    cols = loop.monitor.layout.split(mon_log.data())
    cv = scenario.convergence
    metrics = compute_metrics(
        scenario_name=scenario.name,
        controller=scenario.controller.name,
        t=t,
        columns=cols,
        image_tol_px=cv.image_tol_px,
        marker_tol_mm=cv.marker_tol_mm,
        hold_s=cv.hold_s,
        wall_time_s=wall,
        q_lower=loop.world.q_lower,
        q_upper=loop.world.q_upper,
        failed=failed,
        converged_at=loop.monitor.converged_at(loop.monitor.GetMyContextFromRoot(context)),
    )
    extra = {}
    if loop.guidance_log is not None:
        glog = loop.guidance_log.FindLog(context)
        extra = {"guidance": glog.data(), "guidance_t": glog.sample_times()}
        if scenario.controller.name == "direct_two":
            row = loop.generator.layout.slices["guard"].start
            metrics["guarded_frames"] = guarded_frames(glog.data()[row])
    if out is not None:
        np.savez_compressed(
            out / "log.npz",
            t=t,
            observations=obs_log.data(),
            observation_t=obs_log.sample_times(),
            goal_observation=loop.goal_observation,
            q_start=loop.q_start,
            q_goal=loop.q_goal,
            on_face=loop.world.tool.on_face,
            p_TM=loop.world.tool.p_TM,
            X_WT_start=loop.X_WT_start,
            X_WT_goal=loop.X_WT_goal,
            X_TF=loop.world.tool.X_TF,
            image_size=np.array([scenario.rig.width, scenario.rig.height]),
            **{f"monitor_{k}": v for k, v in cols.items()},
            **extra,
        )
        _write_json(out / "metrics.json", metrics)
    return metrics
