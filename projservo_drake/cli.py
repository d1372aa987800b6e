"""The ``projservo`` command: wiring only, the logic lives in the library.

Exit codes: 0 when the command ran (whatever the simulated outcome), 2 on a
user error (one line on stderr naming the field, file or value), 1 on an
internal error; ``compare`` and ``sweep --baseline``: 3 on a regression.
Argument errors are one line too, and every output place (``--out``,
``--html``, ``--save-images``, ``--docs``) is checked before any work. A
``SystemExit`` raised by pydrake (a C++ assertion on a value Drake refused) is
reported in one line with exit 2: Drake only sees values that come from the
scenario, which is checked first, so what remains is a value the checks missed.
"""

import argparse
import json
import os
import sys
from pathlib import Path

from projservo_drake.errors import UserError, drake_failure
from projservo_drake.interrupts import (
    Terminated,
    as_interruption,
    command_line_handlers,
    signals_received,
)
from projservo_drake.sweep.compare import FAIL_ON_HELP, cmd_compare
from projservo_drake.sweep.runner import MAX_TASKS


def _overrides(args) -> list[str]:
    """``--set`` items, then ``--duration`` as ``duration_s``."""
    overrides = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        overrides.append(f"duration_s={args.duration!r}")
    return overrides


def _load(args):
    from projservo_drake.scenario import load_scenario

    overrides = _overrides(args)
    controller = getattr(args, "controller", None)
    if controller is not None:
        if not controller.strip():
            raise UserError("--controller: empty law name")
        # Quoted, so that YAML reads any name as a string ("mylaw:" is not a mapping).
        overrides.append(f"controller.name={json.dumps(controller.strip())}")
    return load_scenario(args.scenario, overrides=overrides)


def cmd_run(args) -> int:
    from projservo_drake.simulate import run_scenario

    scenario = _load(args)
    out = Path(args.out) if args.out else Path("results") / Path(args.scenario).stem
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    result = run_scenario(
        scenario,
        out_dir=out,
        meshcat=meshcat,
        html=args.html,
        realtime_rate=1.0 if args.meshcat else 0.0,
        progress=sys.stderr.isatty() and not args.quiet,
        save_images=args.save_images,
    )
    keys = (
        "status",
        "time_to_converge_s",
        "final_marker_error_mm",
        "final_image_error_px",
        "min_visibility_cosine",
        "occluded_frames",
        "realtime_factor",
    )
    print(json.dumps({k: result.metrics[k] for k in keys}))
    print(f"results: {out}", file=sys.stderr)
    if args.meshcat and not args.no_wait:
        if not sys.stdin.isatty():
            print("Simulation done (stdin is not a terminal: not waiting).", file=sys.stderr)
            return 0
        try:
            input("Simulation done; press Enter to close Meshcat.")
        except EOFError:
            pass
    return 0


def cmd_scenario(args) -> int:
    from projservo_drake.scenario import describe_schema, dump_scenario

    if args.defaults:
        if args.scenario or args.set:
            raise UserError("--defaults: prints the schema; give no scenario and no --set with it")
        print(describe_schema(), end="")
        return 0
    if not args.scenario:
        raise UserError("scenario: give a scenario file (or --defaults for the schema)")
    print(dump_scenario(_load(args)), end="")
    return 0


def cmd_identify(args) -> int:
    from projservo_drake.analysis.ground_truth import evaluate_model
    from projservo_drake.identify import identify

    scenario = _load(args)
    model = identify(scenario, progress=not args.quiet)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    s = model.summary
    print(f"identified model written to {out}")
    print(f"  markers {s.get('n_markers')}, trial views {s.get('n_trials')}")
    print(
        f"  reprojection RMS {s.get('rms_px', float('nan')):.3f} px "
        f"(noise estimate {s.get('noise_estimate_px', float('nan')):.3f} px)"
    )
    if not args.no_check:
        gt = evaluate_model(model, scenario)
        print("  ground-truth check (simulation only):")
        print(
            f"    predicted-pixel RMS at 50 held-out configurations: "
            f"{gt['prediction_rms_px']:.3f} px"
        )
        errs = ", ".join(f"{e:.3f}" for e in gt["operator_errors"])
        print(f"    relative operator error: mean {gt['operator_error']:.4f} ({errs})")
    return 0


def cmd_trajectories(args) -> int:
    from projservo_drake.analysis.trajectories import draw_trajectory

    scenario = _load(args)
    try:
        summary = draw_trajectory(scenario, args.out)
    except ValueError as e:
        raise UserError(f"trajectories: {e}") from None
    for name, r in summary.items():
        if name == "partition":
            continue
        state = "held" if r["visible"] else "LOST"
        print(
            f"{name}: visibility {state} (left {r['visible_per_camera'][0]}, "
            f"right {r['visible_per_camera'][1]})"
        )
    print(f"figures: {args.out}/trajectory_*.png")
    return 0


def cmd_diagram(args) -> int:
    from projservo_drake.diagram import build_closed_loop, controller_needs_model
    from projservo_drake.identify import projective_model_for

    scenario = _load(args)
    model = None
    if controller_needs_model(scenario.controller.name):
        model, _ = projective_model_for(scenario, progress=sys.stderr.isatty() and not args.quiet)
    loop = build_closed_loop(scenario, projective_model=model)
    from projservo_drake.visualization import loop_graphviz

    dot = loop_graphviz(loop.diagram, full=args.full)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    dot_path = out.with_suffix(".dot")
    dot_path.write_text(dot)
    written = [dot_path]
    if out.suffix in (".svg", ".png"):
        import shutil
        import subprocess

        if shutil.which("dot") is None:
            print(
                "warning: graphviz 'dot' not installed; wrote only the .dot file", file=sys.stderr
            )
        else:
            subprocess.run(
                ["dot", f"-T{out.suffix[1:]}", str(dot_path), "-o", str(out)], check=True
            )
            written.append(out)
    print(" ".join(map(str, written)))
    return 0


def cmd_sweep(args) -> int:
    from projservo_drake.sweep.compare import report_comparison, sweep_request
    from projservo_drake.sweep.runner import SweepRequest, run_sweep
    from projservo_drake.sweep.summary import markdown_table

    req = SweepRequest(
        scenario=args.scenario,
        family=args.tasks,
        n=args.n,
        controllers=[c.strip() for c in (args.controllers or "").split(",") if c.strip()],
        out=args.out,
        seed=args.seed,
        workers=args.workers,
        dask=args.dask or "",
        dask_local=args.dask_local or 0,
        overrides=_overrides(args),
        resume=args.resume,
        timeout_s=args.timeout,
        persistent=not args.process_per_run,
        progress=not args.quiet,
    )
    stats = run_sweep(sweep_request(req, baseline=args.baseline, fail_on=args.fail_on))
    print(markdown_table(stats))
    out = Path(args.out)
    print(f"results: {out / 'runs.csv'}, {out / 'summary.md'}", file=sys.stderr)
    runs = sum(v["n"] for v in stats.values())
    failed = sum(v["error"] for v in stats.values())
    if runs and failed == runs:
        print(
            f"projservo: error: every run of the sweep failed ({failed} of {runs}); "
            f"see the error column of {out / 'runs.csv'}",
            file=sys.stderr,
        )
        return 1
    if args.baseline:
        return report_comparison(args.baseline, out, out=out / "compare", fail_on=args.fail_on)
    return 0


def cmd_benchmark(args) -> int:
    from projservo_drake.analysis.benchmark import run_benchmark, summary_table

    controllers = None
    if args.controllers:
        controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    out = Path(args.out) if args.out else Path("results") / f"benchmark_{Path(args.scenario).stem}"
    rows = run_benchmark(
        args.scenario,
        out,
        controllers=controllers,
        overrides=_overrides(args),
        workers=args.workers,
        variants=not args.no_variants,
        make_figs=not args.no_figures,
        progress=not args.quiet,
        docs_dir=args.docs,
    )
    print(summary_table(rows))
    written = [out / "summary.md"] + ([] if args.no_figures else [out / "figures"])
    print(f"results: {', '.join(map(str, written))}", file=sys.stderr)
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``projservo: error: ...``, exit 2)."""

    def error(self, message):
        print(f"projservo: error: {_one_line(message)} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _positive_int(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {k}")
    return k


#: simulations at a time for benchmark and sweep (this machine class has 2 cores)
DEFAULT_WORKERS = 2


def _laws_help() -> str:
    from projservo_drake import laws

    return "one of " + ", ".join(laws.builtin_names()) + ", or a plugin as package.module:Class"


def _epilog(*lines) -> str:
    return "examples:\n" + "\n".join(f"  {ln}" for ln in lines)


def build_parser() -> argparse.ArgumentParser:
    from projservo_drake import __version__

    p = _Parser(
        prog="projservo",
        description="Stereo visual servoing in projective space (Ruf & Horaud 2000) on Drake.",
        epilog=_epilog(
            "projservo run diagrams/roll180.yaml --out results/roll180",
            "projservo scenario --defaults",
            "projservo sweep diagrams/roll180.yaml --tasks random --n 20 "
            "--controllers direct_two,stacked_pinv --out results/sweep",
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"projservo {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    def add(name, help, examples):
        return sub.add_parser(
            name,
            help=help,
            description=help[0].upper() + help[1:] + ".",
            epilog=_epilog(*examples),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )

    def set_arg(sp, what="override a scenario field, e.g. --set sensor.noise_px=0.5"):
        sp.add_argument("--set", action="append", metavar="KEY=VALUE", help=what)

    def scenario_args(sp, *, controller=True):
        sp.add_argument("scenario", help="scenario YAML (see diagrams/)")
        set_arg(sp)
        if controller:
            sp.add_argument("--controller", metavar="NAME", help=f"the law: {_laws_help()}")

    def quiet(sp):
        sp.add_argument("--quiet", action="store_true", help="no progress bars")

    def duration(sp):
        sp.add_argument(
            "--duration", type=float, metavar="S", help="simulated duration (s) of every run"
        )

    def workers(sp, parent=None):
        (parent or sp).add_argument(
            "--workers",
            type=_positive_int,
            default=DEFAULT_WORKERS,
            help=f"simulations at a time (default {DEFAULT_WORKERS})",
        )

    r = add(
        "run",
        "simulate a scenario and write its results folder",
        [
            "projservo run diagrams/roll180.yaml --out results/roll180",
            "projservo run diagrams/roll180.yaml --controller stacked_pinv --html replay.html",
            "PYTHONPATH=examples projservo run diagrams/roll180.yaml "
            "--controller my_laws:DampedStereoIBVS",
            "projservo run diagrams/roll180.yaml --set arm_interface.kind=kinematic --duration 10",
        ],
    )
    scenario_args(r)
    duration(r)
    quiet(r)
    r.add_argument("--out", metavar="DIR", help="results folder (default results/<scenario>)")
    r.add_argument("--meshcat", action="store_true", help="serve a live Meshcat view")
    r.add_argument("--no-wait", action="store_true", help="with --meshcat: do not wait for Enter")
    r.add_argument("--html", metavar="FILE", help="write a self-contained Meshcat replay")
    r.add_argument(
        "--save-images",
        metavar="DIR",
        help="write the stereo frames as PNG (sensor.kind: rendered)",
    )
    r.set_defaults(func=cmd_run, outputs=(("out", "dir"), ("html", "file"), ("save_images", "dir")))

    i = add(
        "identify",
        "identify the projective arm model by trial motions",
        ["projservo identify diagrams/roll180.yaml --out models/roll180_model.npz"],
    )
    scenario_args(i, controller=False)
    quiet(i)
    i.add_argument("--out", required=True, metavar="MODEL", help="model file (.npz)")
    i.add_argument("--no-check", action="store_true", help="skip the ground-truth check")
    i.set_defaults(func=cmd_identify, outputs=(("out", "file"),))

    t = add(
        "trajectories",
        "draw the generated trajectories (Figs 6-7)",
        ["projservo trajectories diagrams/roll180.yaml --out results/trajectories"],
    )
    scenario_args(t, controller=False)
    t.add_argument("--out", required=True, metavar="DIR", help="folder for the PNGs")
    t.set_defaults(func=cmd_trajectories, outputs=(("out", "dir"),))

    d = add(
        "diagram",
        "draw the closed-loop diagram (Graphviz)",
        [
            "projservo diagram diagrams/roll180.yaml --out loop.svg",
            "projservo diagram diagrams/roll180.yaml --controller pbvs --full --out full.png",
        ],
    )
    scenario_args(d)
    quiet(d)
    d.add_argument("--out", required=True, metavar="FILE", help=".dot, .svg or .png")
    d.add_argument(
        "--full", action="store_true", help="every system and port at every depth, loggers too"
    )
    d.set_defaults(func=cmd_diagram, outputs=(("out", "file"),))
    b = add(
        "benchmark",
        "every law on one scenario: summary table and Figs 5, 8-13",
        [
            "projservo benchmark diagrams/roll180.yaml --out results/benchmark_roll180",
            "projservo benchmark diagrams/roll180.yaml --controllers direct_two,pbvs --no-variants",
        ],
    )
    b.add_argument("scenario", help="scenario YAML (see diagrams/)")
    set_arg(b, "override a scenario field for every run")
    b.add_argument(
        "--controllers",
        metavar="A,B,...",
        help=f"laws to run (default: every built-in law), each {_laws_help()}",
    )
    workers(b)
    duration(b)
    b.add_argument(
        "--out", metavar="DIR", help="results folder (default results/benchmark_<scenario>)"
    )
    b.add_argument(
        "--no-variants",
        action="store_true",
        help="skip the directTWO gain and speed-limit runs of Figs 9 and 13",
    )
    b.add_argument("--no-figures", action="store_true", help="write no figures")
    b.add_argument(
        "--docs", metavar="DIR", help="also copy the README's figures and summary.md to DIR"
    )
    quiet(b)
    b.set_defaults(func=cmd_benchmark, outputs=(("out", "dir"), ("docs", "dir")))
    w = add(
        "sweep",
        "Monte Carlo sweep over tasks and laws, on persistent worker processes",
        [
            "projservo sweep diagrams/roll180.yaml --tasks random --n 200 "
            "--controllers direct_two,stacked_pinv --out results/sweep",
            "projservo sweep diagrams/roll180.yaml --tasks random --n 200 --controllers "
            "direct_two --set arm_interface.kind=kinematic --out results/fast",
            "projservo sweep --baseline results/sweep --out results/sweep_new",
            "projservo sweep diagrams/roll180.yaml --tasks random --n 400 "
            "--controllers direct_two,stacked_pinv --out results/sweep --resume",
        ],
    )
    w.add_argument("scenario", nargs="?", help="scenario YAML (default: the baseline's)")
    w.add_argument(
        "--tasks",
        metavar="FAMILY",
        help="task family: random, roll, canonical, translation_z, rotation_z, general, "
        "rotation_perp",
    )
    w.add_argument("--n", type=int, help=f"number of tasks (1 to {MAX_TASKS})")
    w.add_argument(
        "--controllers", metavar="A,B,...", help=f"laws to run on every task, each {_laws_help()}"
    )
    w.add_argument("--seed", type=int, help="task seed (default 0)")
    backend = w.add_mutually_exclusive_group()
    workers(w, backend)
    backend.add_argument("--dask", metavar="ADDRESS", help="a dask.distributed scheduler")
    backend.add_argument(
        "--dask-local", type=int, metavar="K", help="a Dask LocalCluster of K worker processes"
    )
    set_arg(w, "override a scenario field for every run, e.g. --set faults.drop_prob=0.1")
    duration(w)
    w.add_argument("--out", required=True, metavar="DIR", help="results folder (runs.csv, ...)")
    w.add_argument(
        "--resume",
        action="store_true",
        help="continue the sweep in DIR: skip the runs done, redo the failed ones",
    )
    w.add_argument(
        "--timeout", type=float, default=900.0, metavar="S", help="wall-clock limit of one run"
    )
    w.add_argument(
        "--process-per-run",
        action="store_true",
        help="start a fresh process for every run (default: persistent workers, each "
        "replaced after 25 runs)",
    )
    quiet(w)
    w.add_argument(
        "--baseline",
        metavar="DIR",
        help="run the tasks, seeds and overrides of the sweep in DIR, then compare with it",
    )
    w.add_argument("--fail-on", metavar="RULES", help=f"with --baseline: {FAIL_ON_HELP}")
    w.set_defaults(func=cmd_sweep, outputs=(("out", "dir"),))
    c = add(
        "compare",
        "paired comparison of two sweeps: did it get worse?",
        [
            "projservo compare results/sweep_v1 results/sweep_v2",
            "projservo compare results/sweep results/sweep --law direct_two:direct_three",
            "projservo compare BASE NEW --fail-on success_drop:0.05,lost:1",
        ],
    )
    c.add_argument("base_dir", metavar="BASE_DIR", help="the reference sweep folder")
    c.add_argument("new_dir", metavar="NEW_DIR", help="the sweep folder to judge")
    c.add_argument("--out", metavar="DIR", help="results folder (default NEW_DIR/compare)")
    c.add_argument(
        "--law", metavar="NAME", help="laws to compare: NAME or BASE_LAW:NEW_LAW, comma-separated"
    )
    c.add_argument("--fail-on", metavar="RULES", help=FAIL_ON_HELP)
    c.set_defaults(func=cmd_compare, outputs=(("out", "dir"),))
    pl = add(
        "plot",
        "the standard figures of finished run folders (overlaid)",
        [
            "projservo plot results/roll180 --out results/roll180/plots",
            "projservo plot results/a results/b --labels direct_two,stacked_pinv --out figs",
        ],
    )
    pl.add_argument("runs", nargs="+", metavar="RUN_DIR", help="folders written by projservo run")
    pl.add_argument("--out", metavar="DIR", help="folder for the PNGs (default RUN_DIR/plots)")
    pl.add_argument("--labels", metavar="A,B,...", help="one legend label per run folder")
    pl.set_defaults(func=_cmd_plot, outputs=(("out", "dir"),))
    sc = add(
        "scenario",
        "print a scenario resolved (every field), or the schema with defaults and ranges",
        [
            "projservo scenario --defaults",
            "projservo scenario diagrams/roll180.yaml --set sensor.noise_px=1",
        ],
    )
    sc.add_argument("scenario", nargs="?", help="scenario YAML (see diagrams/)")
    set_arg(sc)
    sc.add_argument("--controller", metavar="NAME", help=f"the law: {_laws_help()}")
    sc.add_argument(
        "--defaults",
        action="store_true",
        help="print every field with its default, meaning and accepted values",
    )
    sc.set_defaults(func=cmd_scenario)
    return p


def _cmd_plot(args) -> int:
    from projservo_drake.analysis.plots import cmd_plot

    return cmd_plot(args)


def _check_outputs(args) -> None:
    from projservo_drake.paths import check_output_dir, check_output_file

    for name, kind in getattr(args, "outputs", ()):
        value = getattr(args, name, None)
        if value is None:
            continue
        flag = "--" + name.replace("_", "-")
        if not str(value).strip():
            raise UserError(f"{flag}: empty path")
        (check_output_dir if kind == "dir" else check_output_file)(value, flag)


def _check_arguments(args) -> None:
    """Flag combinations argparse cannot express."""
    if getattr(args, "func", None) is cmd_diagram:
        suffix = Path(args.out).suffix
        if suffix not in (".svg", ".png", ".dot"):
            raise UserError(
                f"--out: {args.out}: the drawing is written as .svg, .png or .dot "
                f"(not {suffix or 'a name without a suffix'})"
            )
    duration = getattr(args, "duration", None)
    if duration is not None:
        for item in args.set or []:
            if item.split("=", 1)[0].strip() == "duration_s":
                raise UserError(f"--duration: also given as --set {item}; give the duration once")


def _one_line(text) -> str:
    """``text`` on one line: newlines and other control characters escaped."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in str(text))


def main(argv=None) -> int:
    with command_line_handlers():  # SIGTERM is handled as Ctrl-C is (exit 143 against 130)
        return _main(argv)


def _main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a one-line argument error (2)
        return e.code if isinstance(e.code, int) else 2
    try:
        _check_arguments(args)
        _check_outputs(args)
        return args.func(args)
    except UserError as e:
        print(f"projservo: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        terminated = isinstance(e, Terminated)
        print(f"projservo: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return 143 if terminated else 130
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            raise
        print(
            "projservo: error: scenario: Drake refused a value: "
            + _one_line(drake_failure(e.code)),
            file=sys.stderr,
        )
        return 2
    except Exception as e:  # internal error: short message, traceback on demand
        if signals_received():  # a signal garbled into another error (interrupts.py)
            terminated = isinstance(as_interruption(e, 0), Terminated)
            print(f"projservo: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
            return 143 if terminated else 130
        if os.environ.get("PROJSERVO_DEBUG"):
            raise
        print(f"projservo: internal error: {type(e).__name__}: {_one_line(e)}", file=sys.stderr)
        print("(set PROJSERVO_DEBUG=1 for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
