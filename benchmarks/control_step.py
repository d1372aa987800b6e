"""Median time of one control step, compiled kernels against the numpy reference, same run.

On the roll180 benchmark's first frame (identified model, 0.5 px noise):

- ``direct_two``: triangulation of the markers, operators at the measured joints (generalized
  kinematics), the prediction gate, partition with visibility thresholds, fusion of the
  rotations, the fused rotation's visibility guard, joint velocity — exactly what the DirectTwo
  block and its TrajectoryGenerator do at one update (their code as it is);
- ``stacked_pinv``: image Jacobians of both cameras from the projective model and the
  pseudo-inverse law.

Both paths run in this one process, interleaved in rounds (the reference inside
``projective._jit.reference_path()``, what ``PROJSERVO_JIT=0`` runs), so that a load that
changes during the run weighs on both alike; the ratio of the two medians is the figure to
compare across machines. A breakdown by stage follows, each stage on both paths.

The first use of the kernels is measured in subprocesses: ``compile_s`` compiles every kernel
(``control.kernels_warm_up.warm_up``) with an empty ``NUMBA_CACHE_DIR``, ``cache_load_s`` loads
them from that cache in a fresh process (numba's import included); ``import_s`` is the import of
the warm-up module before it.

Prints a table; with ``--json`` the last line is one JSON object: ``direct_two_step_us``,
``direct_two_step_us_reference``, ``stacked_pinv_step_us``, ``stacked_pinv_step_us_reference``,
``compile_s``, ``cache_load_s``, ``import_s``, the CPU seconds ``compile_cpu_s``,
``cache_load_cpu_s``, and ``compile_2_processes_s`` (cold, ``warm_up(processes=2)``); the last
six null with ``--no-compile``.

    python benchmarks/control_step.py [--calls 2000] [--rounds 10] [--no-compile] [--smoke] [--json]

``--smoke``: 50 calls and no compile measurement (the test suite runs it so).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
# Time the compiled kernels: PROJSERVO_JIT=auto (the default) runs the reference on a cold
# numba cache; "1" compiles them in-process when needed.
os.environ.setdefault("PROJSERVO_JIT", "1")

_FIRST_USE = """
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
from projservo_drake.control.kernels_warm_up import warm_up
t1, c1 = time.perf_counter(), time.process_time()
warm_up(processes=int(sys.argv[1]))
t2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({"import_s": t1 - t0, "warm_up_s": t2 - t1, "warm_up_cpu_s": c2 - c1}))
"""


def _ab(f, calls: int, rounds: int):
    """Median and p90 (µs) of f on the kernels and on the reference, interleaved in rounds."""
    from projservo_drake.projective import _jit

    per = max(calls // rounds, 1)
    out = {True: [], False: []}
    for _ in range(min(50, calls)):
        f()
        with _jit.reference_path():
            f()
    for _ in range(rounds):
        for compiled in (True, False):
            t = out[compiled]
            if compiled:
                for _ in range(per):
                    t0 = time.perf_counter()
                    f()
                    t.append(time.perf_counter() - t0)
            else:
                with _jit.reference_path():
                    for _ in range(per):
                        t0 = time.perf_counter()
                        f()
                        t.append(time.perf_counter() - t0)
    stats = {}
    for compiled, t in out.items():
        t = np.asarray(t) * 1e6
        stats[compiled] = (float(np.median(t)), float(np.percentile(t, 90)))
    return stats[True], stats[False]


def _python_calls(f) -> int:
    """Python-level function calls made by one call of f (a profile hook counts them)."""
    n = [0]

    def hook(frame, event, arg):
        if event == "call":
            n[0] += 1

    sys.setprofile(hook)
    try:
        f()
    finally:
        sys.setprofile(None)
    return n[0] - 1


def _first_use() -> dict:
    """compile_s (empty numba cache), cache_load_s (that cache, a new process), import_s."""
    from projservo_drake.projective import _jit

    # The environment of the package's own compiling children: this copy first on PYTHONPATH,
    # PROJSERVO_JIT=1 (compile in the timed process: auto would fall back), no highlighting.
    env = _jit._child_env()
    runs = []
    # Cold then warm in one process, then cold with the partition's kernel compiled by a second
    # process alongside (control.kernels_warm_up.warm_up(processes=2)).
    for processes, count in ((1, 2), (2, 1)):
        with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
            env["NUMBA_CACHE_DIR"] = cache
            for _ in range(count):
                r = subprocess.run(
                    [sys.executable, "-c", _FIRST_USE, str(processes)],
                    env=env,
                    capture_output=True,
                    text=True,
                )
                if r.returncode != 0:
                    raise RuntimeError(r.stderr)
                runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {
        "compile_s": runs[0]["warm_up_s"],
        "cache_load_s": runs[1]["warm_up_s"],
        "import_s": runs[1]["import_s"],
        # CPU seconds of the same (less sensitive than wall time to other load on the machine)
        "compile_cpu_s": runs[0]["warm_up_cpu_s"],
        "cache_load_cpu_s": runs[1]["warm_up_cpu_s"],
        "compile_2_processes_s": runs[2]["warm_up_s"],
    }


def main() -> int:
    os.environ.setdefault("DRAKE_ALLOW_NETWORK", "meshcat")
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--scenario", default=str(ROOT / "diagrams" / "roll180.yaml"))
    p.add_argument("--no-compile", action="store_true", help="skip compile_s / cache_load_s")
    p.add_argument("--json", action="store_true")
    p.add_argument("--smoke", action="store_true", help="a short version: 50 calls, no compile")
    args = p.parse_args()
    if args.smoke:
        args.calls, args.rounds, args.no_compile = min(args.calls, 50), 5, True

    from projservo_drake.control.direct import fused_partition
    from projservo_drake.diagram import task_observations
    from projservo_drake.identify import projective_model_for
    from projservo_drake.observations import unpack_points
    from projservo_drake.projective import _jit
    from projservo_drake.projective.partition import partition
    from projservo_drake.projective.structure_fit import MarkerStructure
    from projservo_drake.projective.visibility import visibility_thresholds
    from projservo_drake.scenario import ControllerConfig, load_scenario
    from projservo_drake.systems.controllers import ControllerSetup
    from projservo_drake.systems.controllers.direct import DirectTwo
    from projservo_drake.systems.controllers.projective_image import StackedPinv
    from projservo_drake.systems.generator import TrajectoryGenerator
    from projservo_drake.systems.reconstruction import reconstruct, reconstruct_structure

    if not _jit.ENABLED:
        print("PROJSERVO_JIT=0: nothing compiled to compare; unset it to run this benchmark")
        return 2
    first_use = dict.fromkeys(
        (
            "compile_s",
            "cache_load_s",
            "import_s",
            "compile_cpu_s",
            "cache_load_cpu_s",
            "compile_2_processes_s",
        )
    )
    if not args.no_compile:
        first_use = _first_use()

    s = load_scenario(args.scenario)
    model, _ = projective_model_for(s)
    world, q, _, obs, goal = task_observations(s)
    N = world.tool.n_markers
    target = unpack_points(reconstruct(model.stereo, goal), N)

    setup = ControllerSetup(
        n_markers=N,
        rate_hz=s.sensor.rate_hz,
        q_lower=world.q_lower,
        q_upper=world.q_upper,
        v_limit=world.v_limit,
        on_face=world.tool.on_face,
        projective_model=model,
    )
    cfg = ControllerConfig(name="direct_two", gains=s.controller.gains)
    gen = TrajectoryGenerator(
        model=model, on_face=world.tool.on_face, config=s.trajectory, rate_hz=25, offset_s=0
    )
    d2 = DirectTwo(setup=setup, config=cfg)
    sp = StackedPinv(
        setup=setup, config=ControllerConfig(name="stacked_pinv", gains=s.controller.gains)
    )

    def direct_two_step():
        M, valid, _ = unpack_points(reconstruct(model.stereo, obs), N)
        g = gen.add_guard(gen.compute(M, valid, target[0], target[1], q))
        return d2.limit_speed(d2.law(g))

    def stacked_pinv_step():
        return sp.limit_speed(sp.compute(obs, goal, q))

    qdot = direct_two_step()
    assert np.all(np.isfinite(qdot)) and np.linalg.norm(qdot) > 0
    with _jit.reference_path():
        np.testing.assert_allclose(direct_two_step(), qdot, rtol=1e-6, atol=1e-9)
    rows = [
        ("direct_two", *_ab(direct_two_step, args.calls, args.rounds)),
        ("stacked_pinv", *_ab(stacked_pinv_step, args.calls, args.rounds)),
    ]
    M, valid, _ = unpack_points(reconstruct(model.stereo, obs), N)
    g = gen.add_guard(gen.compute(M, valid, target[0], target[1], q))
    face = np.flatnonzero(valid & world.tool.on_face)
    ops_q = g.ops_q
    side = gen._target_side(target[0], face, None)
    kw = dict(face=face, ops_q=ops_q, P1=model.stereo.P1, P2=model.stereo.P2, a_inf=gen._a_inf)
    kw.update(target=side, positive_angles=True)
    structure = MarkerStructure.from_model(model)
    parts = {
        "triangulation + outlier test": lambda: reconstruct(model.stereo, obs),
        "structure fit (trajectory.reconstruction: structure)": lambda: reconstruct_structure(
            structure, model.stereo, obs, s.sensor.noise_px
        ),
        "forward kinematics + operators at Q": lambda: model.kinematics.forward_and_operators(q),
        "generator (gate, partition, fusion, visibility)": lambda: gen.compute(
            M, valid, target[0], target[1], q
        ),
        "  partition alone": lambda: partition(M, target[0], **kw),
        "  visibility thresholds alone": lambda: visibility_thresholds(g.partition, gen._centres),
        "  fused_partition (the generator's stages in one call)": lambda: fused_partition(
            M, target[0], optical_centres=gen._centres, guard_margin=0.2, **kw
        ),
        "directTWO's visibility guard": lambda: gen.add_guard(
            type(g)(g.status, g.partition, g.ops_q, g.q_s, g.theta_s, g.thresholds)
        ),
        "law (joint velocity) + speed limit": lambda: d2.limit_speed(d2.law(g)),
        "finishing stage's image law (when engaged)": lambda: d2.image_law(obs, goal, q),
    }
    for name, f in parts.items():
        rows.append((f"  {name}", *_ab(f, args.calls // 2, args.rounds)))
    # The floor of this design: CPython + numpy pay a fixed cost per call, whatever the size.
    a4 = np.random.default_rng(0).random((4, 4))
    rows.append(("  (one 4x4 numpy matmul, for scale)", *_ab(lambda: a4 @ a4, 1000, 5)))
    calls = _python_calls(direct_two_step)
    with _jit.reference_path():
        calls_ref = _python_calls(direct_two_step)
    w = 62
    print(f"{'median us (p90)':<{w}} {'kernels':>16} {'reference':>16} {'ratio':>6}")
    print("-" * (w + 42))
    for name, (km, kp), (rm, rp) in rows:
        print(f"{name:<{w}} {km:>7.1f} ({kp:>6.1f}) {rm:>7.1f} ({rp:>6.1f}) {rm / km:>6.1f}")
    print(f"python function calls in one direct_two step: {calls} (reference {calls_ref})")
    if first_use["compile_s"] is not None:
        print(
            "first use: compile every kernel (empty cache) {compile_s:.1f} s "
            "({compile_cpu_s:.1f} s CPU), load them from the cache {cache_load_s:.2f} s "
            "({cache_load_cpu_s:.2f} s CPU), after importing the modules {import_s:.2f} s; "
            "compile with two processes {compile_2_processes_s:.1f} s".format(**first_use)
        )
    print("targets: direct_two <= 50 us and reference / kernels >= 8; stacked_pinv <= 30 us")
    print(f"load average (1, 5, 15 min): {os.getloadavg()}")
    if args.json:
        out = {
            "direct_two_step_us": rows[0][1][0],
            "direct_two_step_us_reference": rows[0][2][0],
            "stacked_pinv_step_us": rows[1][1][0],
            "stacked_pinv_step_us_reference": rows[1][2][0],
            **first_use,
        }
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
