"""On-site projective identification of the arm ("self-calibration").

The paper's identification (section 2, [7]-[9]), run in the simulated world:
from the home configuration Q0 the arm moves one joint at a time through the
trial angles (both signs), settles, and the stereo sensor captures the markers;
:func:`projservo_drake.projective.identification.identify_arm` then estimates
the cameras' projective frame and the six joint operators from those pixels
alone. The trial angles given to the estimator are the joint encoders' readings
at capture time (what a real arm reports), not the commanded angles.

Models are cached, keyed by the rig, the model files, the tool, the home
configuration and the identification settings.
"""

import hashlib
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from projservo_drake.errors import ScenarioError
from projservo_drake.interrupts import deferred_signals
from projservo_drake.projective.identification import (
    MIN_MARKERS,
    HomeObservation,
    ProjectiveArmModel,
    TrialObservation,
    identify_arm,
)
from projservo_drake.projective.stereo import ProjectiveError
from projservo_drake.scenario import Scenario, resolve_model_path


def home_configuration(scenario: Scenario) -> np.ndarray:
    i = scenario.identification
    return np.radians(i.home_q_deg if i.home_q_deg else scenario.task.start_q_deg)


def identification_noise(scenario: Scenario) -> float:
    n = scenario.identification.noise_px
    return scenario.sensor.noise_px if n < 0 else n


def trial_schedule(scenario: Scenario):
    """[(joint, target angle offset rad)] in the order they are visited."""
    angles = np.radians(scenario.identification.trial_angles_deg)
    return [(j, float(a)) for j in range(6) for a in angles]


def collect_trials(scenario: Scenario, *, progress: bool = False):
    """Simulates the trial motions; returns (home, trials, q_home).

    The arm follows a smooth joint trajectory (cubic, zero end velocities)
    through home -> each trial pose of joint 1 -> home -> joint 2 ..., holding
    each pose ``settle_s`` before the capture; the sensor has no latency here.
    """
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from projservo_drake.observations import unpack_observation
    from projservo_drake.systems.arm import add_joint_tracking
    from projservo_drake.systems.sensors import IdealStereoSensor
    from projservo_drake.world import build_world

    i = scenario.identification
    period = 1.0 / scenario.sensor.rate_hz
    if period > i.move_s + i.settle_s:
        raise ScenarioError(
            f"sensor.rate_hz: one frame every {period:g} s is longer than an identification "
            f"trial's move and hold (identification.move_s + settle_s = "
            f"{i.move_s + i.settle_s:g} s), so captures miss the trial poses: raise the rate or "
            "lengthen the trials"
        )
    q_home = home_configuration(scenario)
    builder = DiagramBuilder()
    # The rig as it is at identification time: a faults.rig bump comes after.
    world = build_world(builder, scenario, bumped=False)
    check_home(scenario, world, q_home)
    plant = world.plant
    rate = scenario.sensor.rate_hz
    period = 1.0 / rate

    # Waypoints: (time, q) with a hold at each; capture times at hold ends.
    times, qs, captures = [0.0], [q_home], []
    t = i.settle_s + period
    times.append(t)
    qs.append(q_home)
    captures.append((t, None, 0.0))
    schedule = trial_schedule(scenario)
    for k, (j, a) in enumerate(schedule):
        q = q_home.copy()
        q[j] += a
        t += i.move_s
        times.append(t)
        qs.append(q)
        t += i.settle_s + period
        times.append(t)
        qs.append(q)
        captures.append((t, j, a))
        last_of_joint = k + 1 == len(schedule) or schedule[k + 1][0] != j
        if last_of_joint:
            t += i.move_s
            times.append(t)
            qs.append(q_home)
    lower, upper = world.q_lower, world.q_upper
    Q = np.array(qs).T
    outside = (Q < lower[:, None]) | (Q > upper[:, None])
    if np.any(outside):
        j, k = (int(x[0]) for x in np.nonzero(outside))
        raise ScenarioError(
            f"identification.trial_angles_deg: a trial pose puts joint {j + 1} at "
            f"{np.degrees(Q[j, k]):.2f} deg, outside its limits "
            f"[{np.degrees(lower[j]):.2f}, {np.degrees(upper[j]):.2f}] deg"
        )
    traj = PiecewisePolynomial.CubicShapePreserving(times, Q, zero_end_point_derivatives=True)
    src = builder.AddSystem(TrajectorySource(traj, output_derivative_order=1))
    n = plant.num_positions()
    add_joint_tracking(builder, world, scenario.arm_interface, src.get_output_port())
    sensor = builder.AddSystem(
        IdealStereoSensor(
            cameras=world.cameras,
            tool=world.tool,
            tool_body_index=world.tool_body.index(),
            rate_hz=rate,
            latency_frames=0,
            noise_px=identification_noise(scenario),
            seed=i.seed,
        )
    )
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(0))
    obs_log = LogVectorOutput(sensor.get_output_port(0), builder, period)
    q_log = LogVectorOutput(plant.get_state_output_port(world.arm), builder, period)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.SetPositions(plant.GetMyMutableContextFromRoot(ctx), q_home)
    end = times[-1] + period
    with deferred_signals(sim):
        sim.Initialize()
        if progress:
            from tqdm import tqdm

            with tqdm(total=len(captures), desc="trial motions", unit="pose") as bar:
                for tc, _, _ in captures:
                    sim.AdvanceTo(tc + 0.5 * period)
                    bar.update(1)
                sim.AdvanceTo(end)
        else:
            sim.AdvanceTo(end)
    olog = obs_log.FindLog(ctx)
    qlog = q_log.FindLog(ctx)
    N = world.tool.n_markers
    obs_t = olog.sample_times()
    obs_data = olog.data()
    renderer = None
    if scenario.sensor.kind == "rendered":
        # The rendered sensor's own images and detector at each capture (the arm holds
        # still there), so that the model carries the same detection bias as the loop.
        from projservo_drake.systems.rendered import OfflineStereoRenderer

        renderer = OfflineStereoRenderer(scenario, bumped=False)
    home, trials = None, []
    loop = captures
    if renderer is not None and progress:
        from tqdm import tqdm

        loop = tqdm(captures, desc="rendered trials", unit="pose")
    for tc, j, _ in loop:
        # The newest frame captured at or before the end of the hold.
        k = int(np.searchsorted(obs_t, tc + 1e-9)) - 1
        o = unpack_observation(obs_data[:, k], N)
        kq = int(np.argmin(np.abs(qlog.sample_times() - o.t_capture)))
        q_meas = qlog.data()[:n, kq]
        if renderer is not None:
            o = unpack_observation(renderer.observe(q_meas), N)
        if j is None:
            home = HomeObservation(o.m1, o.m2, o.valid1, o.valid2)
        else:
            angle = float(q_meas[j] - q_home[j])
            trials.append(TrialObservation(j, angle, o.m1, o.m2, o.valid1, o.valid2))
    return home, trials, q_home


def home_field(scenario: Scenario) -> str:
    """The scenario field the identification home comes from."""
    return "identification.home_q_deg" if scenario.identification.home_q_deg else "task.start_q_deg"


def check_home(scenario: Scenario, world, q_home) -> None:
    """Before any trial motion: the home inside the joint limits, and seen by the rig.

    ScenarioError naming the home's field, or ``rig`` when fewer than
    ``MIN_MARKERS`` markers are inside both images at home.
    """
    from projservo_drake.world import check_joint_limits, marker_positions

    field_name = home_field(scenario)
    check_joint_limits(q_home, world.q_lower, world.q_upper, field_name)
    plant = world.plant
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q_home)
    X_WT = plant.EvalBodyPoseInWorld(ctx, world.tool_body).GetAsMatrix4()
    p = marker_positions(X_WT, world.tool)
    seen = np.ones(p.shape[1], dtype=bool)
    for cam in world.cameras:
        uv, depth = cam.project(p)
        seen &= cam.in_image(uv, depth)
    if seen.sum() < MIN_MARKERS:
        raise ScenarioError(
            f"rig: only {int(seen.sum())} of {p.shape[1]} markers are inside both images at the "
            f"identification home ({field_name}); the identification needs {MIN_MARKERS} "
            "(point rig.look_at at the tool, or move the home)"
        )


def _file_digest(uri: str) -> str:
    return hashlib.sha256(resolve_model_path(uri).read_bytes()).hexdigest()


def cache_key(scenario: Scenario) -> str:
    """Hash of everything the identified model depends on."""
    i = scenario.identification
    data = {
        "rig": asdict(scenario.rig),
        "arm": _file_digest(scenario.models.arm),
        "tool": _file_digest(scenario.models.tool),
        "models": asdict(scenario.models),
        "home_q": np.round(home_configuration(scenario), 12).tolist(),
        "trial_angles_deg": list(i.trial_angles_deg),
        "noise_px": identification_noise(scenario),
        "seed": i.seed,
        "move_s": i.move_s,
        "settle_s": i.settle_s,
        "rate_hz": scenario.sensor.rate_hz,
        # The trial motions always run on the dynamic interface: its kind is not a key.
        "arm_interface": {k: v for k, v in asdict(scenario.arm_interface).items() if k != "kind"},
        "plant_step_s": scenario.plant_step_s,
        "version": 1,
    }
    if scenario.sensor.kind != "ideal":
        # Trials observed by the rendered cameras and detector (the ideal sensor's noise
        # is then not used).
        data["sensor_kind"] = scenario.sensor.kind
        del data["noise_px"]
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:20]


def cache_dir() -> Path:
    root = os.environ.get("PROJSERVO_CACHE") or Path.home() / ".cache" / "projservo_drake"
    return Path(root) / "models"


def identify(scenario: Scenario, *, progress: bool = False) -> ProjectiveArmModel:
    """Runs the trial motions and the estimation; raises ScenarioError on failure."""
    home, trials, q_home = collect_trials(scenario, progress=progress)
    try:
        return identify_arm(home=home, trials=trials, q_home=q_home)
    except ProjectiveError as e:
        hint = ""
        if scenario.sensor.kind == "rendered" and "too few markers" in str(e):
            # the geometry check passed (the markers are in both images): the detector did not
            # find them, e.g. blobs of a few pixels on a small image or a short focal length
            r = scenario.rig
            hint = (
                f" (the rendered sensor's detector found them too small or too few at "
                f"{r.width}x{r.height} px, focal {r.focal_px:g} px: try a larger image or focal)"
            )
        raise ScenarioError(f"identification: {e}{hint}") from None


def _warn(message: str) -> None:
    print(f"projservo: warning: {message}", file=sys.stderr)


def projective_model_for(scenario: Scenario, *, progress: bool = False):
    """The scenario's projective arm model: loaded, cached or identified now.

    Returns (model, source) with source one of "file", "cache", "identified".
    A model file given by the user that cannot be read is a ScenarioError naming the
    file and what is wrong. A cache entry that cannot be read (truncated, empty, wrong
    shape, NaN, not a model at all) is a cache miss: the model is identified again and
    the entry replaced (atomically), with one warning line on stderr.
    """
    if not isinstance(scenario, Scenario):
        from projservo_drake.scenario import validate

        validate(scenario)  # a one-line error naming what was passed
    model, source = _projective_model(scenario, progress)
    warn_if_poor(model)
    return model, source


#: A model whose reprojection RMS exceeds POOR_FIT_RATIO x its noise estimate + POOR_FIT_PX
#: did not see the trial motions it planned (an arm that did not track them, a rig moved
#: during identification): good models have an RMS close to the noise (0.5 px: 0.47-0.50).
POOR_FIT_RATIO = 5.0
POOR_FIT_PX = 1.0


def warn_if_poor(model) -> bool:
    """One warning line on stderr when the model's reprojection RMS is far above its noise
    estimate (the projective laws' prediction gate may then reject every marker: the run stops
    ``markers_missing``). Returns whether it warned."""
    s = getattr(model, "summary", None) or {}
    rms, noise = s.get("rms_px"), s.get("noise_estimate_px")
    if rms is None or noise is None or not (rms == rms and noise == noise):
        return False
    if rms <= POOR_FIT_RATIO * noise + POOR_FIT_PX:
        return False
    _warn(
        f"identification: the projective model's reprojection RMS is {rms:.3g} px against a "
        f"noise of {noise:.3g} px: the trial motions were not observed as planned (check "
        "arm_interface's gains, plant_step_s, faults); the projective laws may reject every "
        "marker"
    )
    return True


def _projective_model(scenario: Scenario, progress: bool):
    i = scenario.identification
    if i.model:
        try:
            return ProjectiveArmModel.load(i.model), "file"
        except (OSError, ValueError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            raise ScenarioError(f"identification.model: {i.model}: {why}") from None
    path = cache_dir() / f"{cache_key(scenario)}.npz"
    if i.cache and path.exists() and not path.is_dir():
        try:
            return ProjectiveArmModel.load(path), "cache"
        except (OSError, ValueError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            _warn(f"cached model {path} is unreadable ({why}); identifying again")
    model = identify(scenario, progress=progress)
    if i.cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.is_dir():
                raise IsADirectoryError(21, "a folder is in the way", str(path))
            model.save(path)  # atomic: a reader sees the old entry or the new one
        except OSError as e:
            _warn(f"could not cache the model in {path} ({e.strerror or e}); continuing")
    return model, "identified"
