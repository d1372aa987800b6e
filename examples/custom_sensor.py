"""A sensor model of one's own in a run and in a two-worker sweep, by the scenario's ``extend``.

``examples/my_models.py`` hides marker 7 from the left camera (``hide_one_marker``). The
scenario names it (``extend=["my_models:hide_one_marker"]``), so every process that runs the
scenario applies it: this one, and each worker of the sweep, which imports ``my_models`` from
the folders this process imports from (here this folder, put on ``sys.path`` only).

    python examples/custom_sensor.py --out results/custom_sensor --n 2
"""

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))  # no PYTHONPATH: the sweep's workers get this folder anyway

import projservo_drake as ps  # noqa: E402
from projservo_drake.sweep.runner import SweepRequest, run_sweep  # noqa: E402
from projservo_drake.sweep.summary import markdown_table  # noqa: E402

OVERRIDES = ['extend=["my_models:hide_one_marker"]', "arm_interface.kind=kinematic"]


def hidden_in_camera_1(log_path) -> bool:
    """Whether marker 7 is missing from every logged capture of camera 1 (and only there)."""
    obs = np.load(log_path)["observations"]
    N = (obs.shape[0] - 1) // 6
    taken = obs[:, obs[-1] >= 0]
    valid1, valid2 = taken[4 * N : 5 * N], taken[5 * N : 6 * N]
    return bool((valid1[7] == 0).all() and (valid2[7] == 1).all() and (valid1[:7] == 1).all())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/custom_sensor", help="results folder")
    parser.add_argument("--n", type=int, default=2, help="tasks in the sweep")
    parser.add_argument("--workers", type=int, default=2, help="processes of the sweep")
    args = parser.parse_args(argv)
    out = Path(args.out)

    # 1. The paper's benchmark with the left camera missing marker 7.
    scenario = ps.load_scenario(REPO / "diagrams" / "roll180.yaml", overrides=OVERRIDES)
    result = ps.run_scenario(scenario, out_dir=out / "roll180")
    hidden = hidden_in_camera_1(out / "roll180" / "log.npz")
    print(f"roll180 with marker 7 hidden from camera 1: {result.status} (hidden: {hidden})")

    # 2. The same extension in every run of a sweep on two worker processes.
    stats = run_sweep(
        SweepRequest(
            scenario=str(REPO / "diagrams" / "roll180.yaml"),
            family="random",
            n=args.n,
            controllers=["direct_two"],
            out=str(out / "sweep"),
            workers=args.workers,
            overrides=[*OVERRIDES, "duration_s=10"],
            progress=False,
        )
    )
    logs = sorted((out / "sweep" / "runs").rglob("log.npz"))
    every = all(hidden_in_camera_1(p) for p in logs)
    print(f"sweep: {len(logs)} runs, marker 7 hidden from camera 1 in every run: {every}")
    print(markdown_table(stats))
    return 0 if hidden and every and len(logs) == args.n else 1


if __name__ == "__main__":
    sys.exit(main())
