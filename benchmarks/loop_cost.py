"""Where a closed-loop run's time goes: the dynamic loop, the kinematic loop, the plant alone.

Runs, in this process and over the same simulated time (``--duration``, default the
scenario's, no stop at convergence):

- the dynamic loop of the scenario (1 kHz MultibodyPlant, inverse-dynamics tracking,
  every Python block): ``realtime_factor_dynamic``;
- the same loop on the kinematic arm interface: ``realtime_factor_kinematic``;
- the plant and its tracking alone, under a constant joint-velocity command, with no
  Python block: ``plant_only_realtime_factor``;

and reports ``python_share``, the Python blocks' part of the dynamic run's wall time,
``1 - wall(plant only) / wall(dynamic)``, the median over the repeats of that ratio of two runs
made back to back (so that a change of the machine's speed between repeats, on a shared
machine, cancels). Each other figure is the median of ``--repeat`` runs (after one warm-up
run that also fills the model cache). Prints a table; with ``--json``
the last line is one JSON object with those four keys, the absolute wall times, the same per
sensor frame (``us_per_frame_kinematic``, ``python_us_per_frame_dynamic``: the dynamic run's
wall time beyond the plant's) and the machine's load average before and after
(``load_avg``: timings on a shared machine are only comparable at a similar load).

With ``--profile``, one more kinematic run with every Python callback of the loop's blocks
timed (each output calculation and event handler their systems declare, the time they spend
in the callbacks they evaluate left out): a table of microseconds a frame by system and
callback, the rest of the wall time being Drake's own (events, C++ systems, the timers' own
cost, about a microsecond a callback); the JSON object then also has
``profile_us_per_frame_kinematic`` (``"system/callback"`` -> us a frame, and ``"drake"``).

    python benchmarks/loop_cost.py [--scenario diagrams/roll180.yaml] [--repeat 3] [--json]
                                   [--profile]
"""

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Time the compiled kernels: PROJSERVO_JIT=auto (the default) runs the reference on a cold
# numba cache; "1" compiles them in-process when needed.
os.environ.setdefault("PROJSERVO_JIT", "1")


def _loop_wall(scenario, model) -> float:
    from pydrake.systems.analysis import Simulator

    from projservo_drake.diagram import build_closed_loop

    loop = build_closed_loop(scenario, projective_model=model)
    sim = Simulator(loop.diagram)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(scenario.duration_s)
    return time.perf_counter() - t0


#: LeafSystem's declarations of a per-step callback: (argument position, keyword) of it
_CALLBACKS = {
    "DeclareVectorOutputPort": (2, "calc"),
    "DeclareAbstractOutputPort": (2, "calc"),
    "DeclarePeriodicDiscreteUpdateEvent": (2, "update"),
    "DeclarePeriodicUnrestrictedUpdateEvent": (2, "update"),
    "DeclarePeriodicPublishEvent": (2, "publish"),
    "DeclarePerStepDiscreteUpdateEvent": (0, "update"),
    "DeclarePerStepUnrestrictedUpdateEvent": (0, "update"),
    "DeclarePerStepPublishEvent": (0, "publish"),
}


def _profiled_loop(scenario, model):
    """(wall s, {(system, callback name): exclusive s}) of one loop whose Python callbacks are
    timed: LeafSystem's declarations wrap them while the diagram is built."""
    from collections import defaultdict

    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import LeafSystem

    from projservo_drake.diagram import build_closed_loop

    exclusive = defaultdict(float)
    stack = []  # the time of the callbacks evaluated inside each running one

    def timed(system, fn):
        name = getattr(fn, "__name__", "callback")
        if name == "<lambda>":
            name = "lambda"

        def callback(*args):
            t0 = time.perf_counter()
            stack.append(0.0)
            try:
                return fn(*args)
            finally:
                dt = time.perf_counter() - t0
                exclusive[(system, name)] += dt - stack.pop()
                if stack:
                    stack[-1] += dt

        return callback

    def wrapping(declare, position, keyword):
        def declare_timed(self, *args, **kwargs):
            if keyword in kwargs:
                kwargs[keyword] = timed(self, kwargs[keyword])
            elif len(args) > position and callable(args[position]):
                args = (*args[:position], timed(self, args[position]), *args[position + 1 :])
            return declare(self, *args, **kwargs)

        return declare_timed

    originals = {name: getattr(LeafSystem, name) for name in _CALLBACKS}
    try:
        for name, (position, keyword) in _CALLBACKS.items():
            setattr(LeafSystem, name, wrapping(originals[name], position, keyword))
        loop = build_closed_loop(scenario, projective_model=model)
    finally:
        for name, declare in originals.items():
            setattr(LeafSystem, name, declare)
    sim = Simulator(loop.diagram)
    sim.Initialize()
    exclusive.clear()  # (initialization's calls)
    t0 = time.perf_counter()
    sim.AdvanceTo(scenario.duration_s)
    return time.perf_counter() - t0, dict(exclusive)


def _plant_only_wall(scenario) -> float:
    """The dynamic arm interface under a constant command: plant, tracking, integrator."""
    import numpy as np
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from projservo_drake.systems.arm import add_arm_interface
    from projservo_drake.world import build_world

    builder = DiagramBuilder()
    world = build_world(builder, scenario)
    q0 = np.radians(scenario.task.start_q_deg)
    arm = add_arm_interface(builder, world, scenario, q_start=q0)
    src = builder.AddSystem(ConstantVectorSource(np.radians([2.0, -1.0, 1.5, 3.0, -2.0, 2.5])))
    builder.Connect(src.get_output_port(), arm.command)
    sim = Simulator(builder.Build())
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(scenario.duration_s)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(ROOT / "diagrams" / "roll180.yaml"))
    p.add_argument("--duration", type=float, default=None, help="simulated time (s)")
    p.add_argument("--repeat", type=int, default=3, help="runs per figure (median)")
    p.add_argument("--smoke", action="store_true", help="a short, small version (tests)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--profile", action="store_true", help="time each block's callbacks too")
    args = p.parse_args(argv)
    from projservo_drake.identify import projective_model_for
    from projservo_drake.scenario import load_scenario

    if args.smoke:
        args.duration, args.repeat = args.duration or 1.0, 1
    overrides = ["convergence.stop_when_converged=false"]
    if args.duration:
        overrides.append(f"duration_s={args.duration}")
    dynamic = load_scenario(args.scenario, overrides=overrides)
    kinematic = load_scenario(args.scenario, overrides=[*overrides, "arm_interface.kind=kinematic"])
    model, _ = projective_model_for(dynamic)
    load_before = os.getloadavg()[0]
    _loop_wall(kinematic, model)  # warm-up: imports, caches
    walls = {"dynamic": [], "kinematic": [], "plant_only": []}
    for _ in range(max(1, args.repeat)):
        walls["dynamic"].append(_loop_wall(dynamic, model))
        walls["plant_only"].append(_plant_only_wall(dynamic))  # right after its pair
        walls["kinematic"].append(_loop_wall(kinematic, model))
    med = {k: statistics.median(v) for k, v in walls.items()}
    T = dynamic.duration_s
    frames = round(T * dynamic.sensor.rate_hz)
    result = {
        "realtime_factor_dynamic": T / med["dynamic"],
        "realtime_factor_kinematic": T / med["kinematic"],
        "plant_only_realtime_factor": T / med["plant_only"],
        "python_share": statistics.median(
            1.0 - p / d for p, d in zip(walls["plant_only"], walls["dynamic"])
        ),
        "wall_s_dynamic": med["dynamic"],
        "wall_s_kinematic": med["kinematic"],
        "wall_s_plant_only": med["plant_only"],
        "sim_time_s": T,
        "frames": frames,
        "us_per_frame_kinematic": med["kinematic"] / frames * 1e6,
        "python_us_per_frame_dynamic": (med["dynamic"] - med["plant_only"]) / frames * 1e6,
        "load_avg": [load_before, os.getloadavg()[0]],
        "law": dynamic.controller.name,
    }
    print(f"{'loop':<22} {'wall (s)':>9} {'realtime factor':>16}")
    for key, label in (
        ("dynamic", "dynamic (1 kHz plant)"),
        ("kinematic", "kinematic arm"),
        ("plant_only", "plant + tracking only"),
    ):
        print(f"{label:<22} {med[key]:>9.3f} {T / med[key]:>16.1f}")
    print(f"python share of the dynamic run: {result['python_share']:.2f}")
    print(
        f"per frame ({frames} frames): kinematic {result['us_per_frame_kinematic']:.0f} us, "
        f"dynamic beyond the plant {result['python_us_per_frame_dynamic']:.0f} us"
    )
    print(f"law {result['law']}, {T:g} s simulated, median of {max(1, args.repeat)} runs")
    print(f"load average {result['load_avg'][0]:.2f} before, {result['load_avg'][1]:.2f} after")
    if args.profile:
        wall, exclusive = _profiled_loop(kinematic, model)
        per_frame = {}
        for (system, name), seconds in sorted(exclusive.items(), key=lambda kv: -kv[1]):
            key = f"{system.get_name()}/{name}"
            per_frame[key] = per_frame.get(key, 0.0) + seconds / frames * 1e6
        per_frame["drake"] = (wall - sum(exclusive.values())) / frames * 1e6
        result["profile_us_per_frame_kinematic"] = per_frame
        print(f"kinematic loop, profiled: {wall / frames * 1e6:.0f} us a frame (timers included)")
        for key, us in per_frame.items():
            print(f"  {key:<52} {us:>7.1f} us/frame")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
