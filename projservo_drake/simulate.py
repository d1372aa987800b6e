"""Runs one closed-loop simulation and writes its results folder.

``results/`` layout: ``metrics.json`` (always, even when the run fails or is
interrupted; written first), ``log.npz`` (self-describing time series,
:mod:`projservo_drake.logs`), ``scenario.yaml`` (the resolved scenario),
``projective_model.npz`` (the model the projective laws used) and, after a
failure, ``error.txt``. Every file is written atomically (a temporary file
renamed into place), so a killed process never leaves a torn one.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from projservo_drake.analysis.metrics import (
    compute_metrics,
    empty_metrics,
    guarded_frames,
    handover_metrics,
)
from projservo_drake.errors import ScenarioError, UserError
from projservo_drake.interrupts import as_interruption, deferred_signals, signals_received
from projservo_drake.logs import LogSchema, RunLog, atomic_write_bytes, save_log, write_json
from projservo_drake.scenario import Scenario, dump_scenario, validate


@dataclass
class RunResult:
    """What :func:`run_scenario` returns.

    metrics: the ``metrics.json`` dict (README: "metrics.json keys");
    log: the run's :class:`~projservo_drake.logs.RunLog` (named arrays with units);
    out_dir: the results folder, or None when nothing was written.
    """

    metrics: dict
    log: RunLog
    out_dir: Path | None = None

    @property
    def status(self) -> str:
        return self.metrics["status"]

    @property
    def converged(self) -> bool:
        return bool(self.metrics["converged"])


#: A run's own files besides scenario.yaml and metrics.json (written first): removed when the
#: run starts, so that a failed run in a reused folder leaves none of an earlier run's beside
#: its record.
_STALE_RESULTS = ("log.npz", "projective_model.npz", "error.txt")


def prepare_out_dir(out) -> Path:
    """Creates the results folder; UserError when it cannot be a writable folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write_test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise UserError(f"--out: cannot write to {out}: {e.strerror or e}") from None
    return out


def _law_names(scenario: Scenario, controller) -> tuple:
    """(the law's name in the run's records, the scenario as its results folder records it:
    ``controller.name`` the law that runs, when ``controller`` is a name or a block class)."""
    from dataclasses import replace

    from projservo_drake import laws

    if controller is None:
        return scenario.controller.name, scenario
    if isinstance(controller, str):
        label = name = controller
    elif isinstance(controller, type):
        label, name = laws.label_of(controller), laws.scenario_name_of(controller)
    else:  # a factory: nothing in the scenario names it
        return getattr(controller, "__qualname__", type(controller).__name__), scenario
    return label, replace(scenario, controller=replace(scenario.controller, name=name))


def _law_class(scenario: Scenario, controller):
    from projservo_drake import laws

    if controller is None:
        return laws.load_class(scenario.controller.name)
    if isinstance(controller, str):
        return laws.load_class(controller)
    return controller if isinstance(controller, type) else None


def _compile_kernels_for_later_runs() -> None:
    """PROJSERVO_JIT=auto on a cold numba cache: this process runs the numpy reference (same
    results); one detached process compiles the kernels for the runs after it (projective/_jit.py).
    """
    import sys

    from projservo_drake.projective import _jit

    if _jit.compile_in_background() is not None:
        print(
            "projservo: note: the compiled kernels are not in numba's cache yet; this run uses "
            "the numpy reference (same results, slower control step) while a background process "
            "compiles them for the next runs (about 15 s; PROJSERVO_JIT=1 compiles in-process)",
            file=sys.stderr,
        )


def run_scenario(
    scenario: Scenario,
    *,
    out_dir=None,
    controller=None,
    projective_model=None,
    extend=None,
    meshcat=None,
    html=None,
    realtime_rate: float = 0.0,
    progress: bool = False,
    save_images=None,
) -> RunResult:
    """Builds and simulates ``scenario``; returns its :class:`RunResult`.

    controller, extend: as for :func:`projservo_drake.diagram.build_closed_loop`
    (default: the scenario's law). projective_model: the identified model (default:
    loaded, cached or identified now when the law needs it,
    :func:`projservo_drake.identify.projective_model_for`). out_dir: the results
    folder (nothing is written without it). html: write a Meshcat replay there.
    save_images: a folder for the stereo frames as PNG (rendered sensor only).

    A user error (ScenarioError) raises before the simulation; with ``out_dir``
    it is recorded first (``metrics.json`` with status ``error``, ``error.txt``).
    Once the simulation has started, a failure still writes ``metrics.json``
    (status ``error``; ``interrupted`` after Ctrl-C) and the log up to that time,
    then re-raises.
    """
    from pydrake.systems.analysis import Simulator

    from projservo_drake.diagram import build_closed_loop
    from projservo_drake.identify import projective_model_for

    if not isinstance(scenario, Scenario):
        validate(scenario)  # (its one-line error, before a results folder names it)
    signals_before = signals_received()
    if html is not None:  # (checked before any work, as --html is)
        from projservo_drake.paths import check_output_file

        check_output_file(html, "html")
    _compile_kernels_for_later_runs()
    out = prepare_out_dir(out_dir) if out_dir is not None else None
    law, recorded = _law_names(scenario, controller)
    if out is not None:
        atomic_write_bytes(out / "scenario.yaml", dump_scenario(recorded).encode())
        write_json(out / "metrics.json", empty_metrics(scenario.name, law))
        for name in _STALE_RESULTS:  # a previous run's, which this run may not write again
            (out / name).unlink(missing_ok=True)
    model_source = "given" if projective_model is not None else None
    try:
        validate(scenario)  # a Scenario changed in Python (dataclasses.replace) is checked again
        if projective_model is not None:
            from projservo_drake.projective.identification import ProjectiveArmModel

            if not isinstance(projective_model, ProjectiveArmModel):
                raise ScenarioError(
                    "projective_model: expected a ProjectiveArmModel (identify.identify, "
                    f"ProjectiveArmModel.load), got {type(projective_model).__name__}"
                )
        cls = _law_class(scenario, controller)
        if projective_model is None and getattr(cls, "needs_projective_model", False):
            projective_model, model_source = projective_model_for(scenario, progress=progress)
        if meshcat is None and html is not None:
            from projservo_drake.visualization import quiet_meshcat

            meshcat = quiet_meshcat()
        loop = build_closed_loop(
            scenario,
            controller=controller,
            projective_model=projective_model,
            extend=extend,
            meshcat=meshcat,
            save_images=save_images,
        )
    except BaseException as e:
        failed = as_interruption(e, signals_before)
        if out is not None:
            _record_failure(out, scenario.name, law, failed)
        if failed is e:
            raise
        raise failed from e
    law = loop.law_name
    view = None
    if meshcat is not None:
        from projservo_drake.visualization import ExperimentView

        view = ExperimentView(meshcat, loop)
        view.draw_scene()
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    simulator.set_target_realtime_rate(realtime_rate)
    if loop.visualizer is not None and html is not None:
        loop.visualizer.StartRecording()
    failed = None
    t_wall = time.perf_counter()
    try:
        with deferred_signals(simulator):  # Ctrl-C, SIGTERM: at the end of a step
            simulator.Initialize()
            _advance(simulator, scenario.duration_s, progress)
    except BaseException as e:  # keep the log, report, re-raise below (Ctrl-C too)
        failed = as_interruption(_explained(e), signals_before)
    wall = time.perf_counter() - t_wall
    metrics, log = collect(loop, context, wall_time_s=wall, failed=failed)
    if projective_model is not None:
        metrics["projective_model"] = {"source": model_source, **_model_summary(projective_model)}
    if out is not None:
        # Written whole: a signal now is taken once the folder is complete. The log first, so
        # that a metrics.json with a final status always has its log beside it.
        with deferred_signals():
            save_log(out / "log.npz", log)
            if projective_model is not None:
                projective_model.save(out / "projective_model.npz")
            if failed is not None:
                atomic_write_bytes(out / "error.txt", _error_text(failed).encode())
            write_json(out / "metrics.json", metrics)
    if view is not None:
        view.draw_run(log, recording=loop.visualizer is not None and html is not None)
    if loop.visualizer is not None and html is not None:
        loop.visualizer.StopRecording()
        loop.visualizer.PublishRecording()
        Path(html).absolute().parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(Path(html), meshcat.StaticHtml().encode())
    if failed is not None:
        raise failed
    return RunResult(metrics=metrics, log=log, out_dir=out)


#: Drake's words when the arm receives a non-finite command (kinematic, dynamic arm).
_NONFINITE_ARM_INPUT = ("condition 'AllFinite(q)' failed", "contains NaN")


class ArmInputNotFinite(UserError):
    """The arm interface received a NaN or infinite command. The controller blocks never send
    one (their latch stops the arm), so it came from a system between the controller and the
    arm: an ``extend`` callback's."""


def _explained(e: BaseException) -> BaseException:
    """Drake's error for a non-finite arm input, said in the loop's terms (the original is the
    cause, its traceback in error.txt); any other exception as it is."""
    # (a failed DRAKE_DEMAND comes as a SystemExit whose code is the message)
    drake = isinstance(e, RuntimeError) or (isinstance(e, SystemExit) and isinstance(e.code, str))
    text = e.code if isinstance(e, SystemExit) else str(e)
    if drake and any(w in text for w in _NONFINITE_ARM_INPUT):
        new = ArmInputNotFinite(
            "the arm received a non-finite joint command (a controller block never sends one: "
            "a system an extension put between the controller and the arm produced it); "
            f"Drake: {[ln for ln in text.splitlines() if ln.strip()][-1]}"
        )
        new.__cause__ = e
        return new
    return e


def _error_text(e: BaseException) -> str:
    if isinstance(e, KeyboardInterrupt):  # Ctrl-C, or SIGTERM (the command's Terminated)
        return f"interrupted ({type(e).__name__})\n"
    return "".join(traceback.format_exception(e))


def _record_failure(out: Path, scenario_name: str, law, e: BaseException) -> None:
    metrics = empty_metrics(scenario_name, law)
    if isinstance(e, KeyboardInterrupt):
        metrics["status"] = "interrupted"
    metrics["error"] = str(e).splitlines()[0] if str(e) else type(e).__name__
    try:
        write_json(out / "metrics.json", metrics)
        atomic_write_bytes(out / "error.txt", _error_text(e).encode())
    except OSError:
        pass  # the original error is the one to report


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


def _all_systems(diagram):
    """Every system of ``diagram``, those of its sub-diagrams too (depth first)."""
    for system in diagram.GetSystems():
        yield system
        if hasattr(system, "GetSystems"):
            yield from _all_systems(system)


def joint_names(plant) -> list[str]:
    """The arm's joint names, in position order."""
    from pydrake.multibody.tree import JointIndex

    names = [""] * plant.num_positions()
    for k in range(plant.num_joints()):
        j = plant.get_joint(JointIndex(k))
        for i in range(j.num_positions()):
            one = j.num_positions() == 1
            names[j.position_start() + i] = j.name() if one else f"{j.name()}_{i}"
    return names


def collect(loop, context, *, wall_time_s: float, failed=None) -> tuple[dict, RunLog]:
    """(metrics, log) of a loop's simulation so far (``context``: the root context)."""
    from projservo_drake.systems.log_channels import (
        add_guidance_channels,
        add_monitor_channels,
        observation_row_units,
        observation_rows,
    )

    scenario = loop.scenario
    mon_log = loop.monitor_log.FindLog(context)
    obs_log = loop.observation_log.FindLog(context)
    t = mon_log.sample_times()
    cols = loop.monitor.layout.split(mon_log.data())
    cv = scenario.convergence
    metrics = compute_metrics(
        scenario_name=scenario.name,
        controller=loop.law_name,
        t=t,
        columns=cols,
        image_tol_px=cv.image_tol_px,
        marker_tol_mm=cv.marker_tol_mm,
        hold_s=cv.hold_s,
        wall_time_s=wall_time_s,
        q_lower=loop.world.q_lower,
        q_upper=loop.world.q_upper,
        failed=failed is not None,
        converged_at=loop.monitor.converged_at(loop.monitor.GetMyContextFromRoot(context)),
    )
    if isinstance(failed, KeyboardInterrupt):
        metrics["status"] = "interrupted"
    if failed is not None:
        metrics["error"] = str(failed).splitlines()[0] if str(failed) else type(failed).__name__
    else:  # a law that stopped the arm: the line it printed (a sweep keeps no worker stderr)
        from projservo_drake.systems.controllers.base import STOP_MESSAGE

        for system in _all_systems(loop.diagram):
            line = getattr(system, STOP_MESSAGE, None)
            if line:
                metrics["error"] = line
                break
    joints = joint_names(loop.world.plant)
    N = loop.world.tool.n_markers
    schema = LogSchema()
    schema.add("t", "s", doc="sample times of the monitor_* series (the sensor frames)")
    arrays = {"t": t}
    add_monitor_channels(schema, loop.monitor.layout, joints)
    arrays.update({f"monitor_{k}": v for k, v in cols.items()})
    schema.add(
        "observations",
        "mixed",
        observation_rows(N),
        "observation_t",
        "the sensor's output (pixels NaN where a marker is missing)",
        row_units=observation_row_units(N),
    )
    schema.add("observation_t", "s", doc="sample times of observations")
    arrays.update(observations=obs_log.data(), observation_t=obs_log.sample_times())
    if loop.guidance_log is not None:
        glog = loop.guidance_log.FindLog(context)
        add_guidance_channels(schema, loop.generator.layout, joints)
        schema.add("guidance_t", "s", doc="sample times of guidance (the controller's updates)")
        arrays.update(guidance=glog.data(), guidance_t=glog.sample_times())
        if getattr(loop.controller, "uses_fused_guard", False):
            row = loop.generator.layout.slices["guard"].start
            metrics["guarded_frames"] = guarded_frames(glog.data()[row])
        if getattr(loop.controller, "finishes", False) and scenario.controller.finish != "none":
            f = glog.data()[loop.generator.layout.slices["finish"]]
            metrics.update(handover_metrics(glog.sample_times(), f[0], f[1], t, cols))
    constants = {
        "goal_observation": ("mixed", "the goal images (an observation vector)"),
        "q_start": ("rad", "start joint configuration"),
        "q_goal": ("rad", "goal joint configuration (Drake IK, ground truth)"),
        "on_face": ("flag", "which markers lie on the face"),
        "p_TM": ("m", "marker centres in the tool frame (3, N)"),
        "X_WT_start": ("m", "tool pose at the start (4, 4)"),
        "X_WT_goal": ("m", "tool pose at the goal (4, 4)"),
        "X_TF": ("m", "face frame in the tool frame (4, 4)"),
        "image_size": ("px", "image width and height"),
    }
    world = loop.world
    arrays.update(
        goal_observation=loop.goal_observation,
        q_start=loop.q_start,
        q_goal=loop.q_goal,
        on_face=world.tool.on_face,
        p_TM=world.tool.p_TM,
        X_WT_start=loop.X_WT_start,
        X_WT_goal=loop.X_WT_goal,
        X_TF=world.tool.X_TF,
        image_size=np.array([scenario.rig.width, scenario.rig.height]),
    )
    for key, (unit, doc) in constants.items():
        schema.add(key, unit, doc=doc)
    schema.add(
        "goal_observation",
        "mixed",
        observation_rows(N),
        doc=constants["goal_observation"][1],
        row_units=observation_row_units(N),
    )
    return metrics, RunLog(arrays, schema)
