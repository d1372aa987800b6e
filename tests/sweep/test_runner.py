"""Sweeps end to end: a small direct_two sweep, resume, failed rows, Dask, bad requests.

Each run is a subprocess (projservo_drake.batch); the model is identified once
per module in a temporary cache.
"""

import csv

import numpy as np
import pytest

from projservo_drake.batch import Job, run_job
from projservo_drake.cli import main
from projservo_drake.logs import load_log
from projservo_drake.sweep.runner import COLUMNS, SweepRequest, read_rows, run_sweep
from tests.paths import ROLL180

SCENARIO = ROLL180
NOISE = ["sensor.noise_px=0.5"]


@pytest.fixture(scope="module", autouse=True)
def cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PROJSERVO_CACHE", str(tmp_path_factory.mktemp("cache")))
        mp.setenv("DRAKE_ALLOW_NETWORK", "meshcat")
        yield


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    req = SweepRequest(
        scenario=SCENARIO,
        family="random",
        n=10,
        controllers=["direct_two"],
        out=str(out),
        workers=2,
        overrides=[*NOISE, "duration_s=16"],
        progress=False,
    )
    return req, run_sweep(req), out


def test_direct_two_succeeds_on_random_tasks_without_occlusion(small_sweep):
    req, stats, out = small_sweep
    rows = read_rows(out / "runs.csv")
    assert len(rows) == 10
    assert {r["law"] for r in rows} == {"direct_two"}
    assert all(r["status"] != "error" for r in rows), [r["error"] for r in rows]
    converged = sum(r["status"] == "converged" for r in rows)
    assert converged >= 9, [(r["task_id"], r["status"]) for r in rows]
    assert all(int(r["occluded_frames"]) == 0 for r in rows)
    assert all(int(r["nan_commands"]) == 0 for r in rows)
    # directTWO's guard ran at every frame with a partition, and guarded_frames counts the
    # frames of the run's own guidance log in which it left the fused rotation.
    for r in rows:
        g = load_log(r["out_dir"])
        branch = g.series("guidance", "branch")[g.series("guidance", "status") == 0]
        assert branch.size > 0 and np.all(branch >= 0), r["task_id"]
        assert int(r["guarded_frames"]) == np.count_nonzero(branch != 0), r["task_id"]
    # One model, identified by the sweep, served every run from the cache.
    assert {r["projective_model_source"] for r in rows} == {"cache"}
    assert stats["direct_two"]["n"] == 10 and stats["direct_two"]["converged"] == converged
    lo, hi = stats["direct_two"]["wilson_low"], stats["direct_two"]["wilson_high"]
    assert lo < converged / 10 <= hi
    with open(out / "runs.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == COLUMNS
    summary = (out / "summary.md").read_text()
    assert "| direct_two | 10 |" in summary
    for png in ("success_rate", "success_vs_angle", "final_error", "occlusion"):
        assert (out / f"{png}.png").stat().st_size > 1000


OTHER_LAWS = [
    "direct_three",
    "stacked_pinv",
    "blockwise_pinv",
    "stacked_pinv_calibrated",
    "mono_ibvs",
    "euclidean_points",
    "pbvs",
]


def test_every_law_beside_direct_two_on_the_same_tasks(small_sweep, tmp_path):
    """The regression table in small: the other laws on the first 3 tasks of the sweep above.

    The full figures (200 tasks) are in the issue's closing note; here every law must run to a
    finished state, never emit NaN, and directTHREE, the paper's other law, must converge
    without occlusion as directTWO does.
    """
    req = SweepRequest(
        scenario=SCENARIO,
        family="random",
        n=3,
        controllers=OTHER_LAWS,
        out=str(tmp_path),
        workers=2,
        overrides=[*NOISE, "duration_s=16"],
        progress=False,
    )
    stats = run_sweep(req)
    rows = read_rows(tmp_path / "runs.csv")
    assert len(rows) == 3 * len(OTHER_LAWS)
    first3 = sorted(r["task_id"] for r in read_rows(small_sweep[2] / "runs.csv"))[:3]
    for law in OTHER_LAWS:
        assert sorted(r["task_id"] for r in rows if r["law"] == law) == first3
    finished = ("converged", "not_converged", "diverged", "stopped_unsafe")
    assert all(r["status"] in finished for r in rows), [
        (r["law"], r["status"], r["error"]) for r in rows
    ]
    assert all(int(r["nan_commands"]) == 0 for r in rows)
    assert all(r["guarded_frames"] == "" for r in rows)  # directTWO's guard only
    three = [r for r in rows if r["law"] == "direct_three"]
    assert all(r["status"] == "converged" for r in three), [r["status"] for r in three]
    assert all(int(r["occluded_frames"]) == 0 for r in three)
    summary = (tmp_path / "summary.md").read_text()
    for law in OTHER_LAWS:
        assert f"| {law} | 3 |" in summary
        assert stats[law]["n"] == 3


def test_the_task_whose_fused_rotation_turned_the_face_away_is_guarded(tmp_path):
    """random-s0-0128: a face barely visible at the start, which the fused rotation turned
    away from a camera (486 occluded frames, then stopped_unsafe, before the guard). The guard
    leaves the fused rotation for a few frames; the run converges with the face seen all along."""
    from projservo_drake.sweep.runner import make_jobs, prepare
    from projservo_drake.sweep.tasks import TaskSampler

    req = SweepRequest(
        scenario=SCENARIO,
        family="random",
        n=1,
        controllers=["direct_two"],
        out=str(tmp_path),
        overrides=NOISE,
        progress=False,
    )
    scenario, base, _ = prepare(req)
    task = TaskSampler(scenario).task("random", 128, 0)
    ((job, _, _),) = make_jobs(req, base, [task], tmp_path)
    row = run_job(job)
    assert row["status"] == "converged", row
    assert row["occluded_frames"] == 0 and row["nan_commands"] == 0
    assert row["guarded_frames"] > 0


def test_resume_skips_finished_runs_and_extends(small_sweep):
    req, _, out = small_sweep
    with pytest.raises(Exception, match="exists"):
        run_sweep(req)  # no silent overwrite
    before = read_rows(out / "runs.csv")
    run_sweep(SweepRequest(**{**req.__dict__, "resume": True}))
    assert read_rows(out / "runs.csv") == before
    stats = run_sweep(SweepRequest(**{**req.__dict__, "resume": True, "n": 11}))
    after = read_rows(out / "runs.csv")
    assert after[:10] == before and len(after) == 11
    assert after[10]["task_id"] == "random-s0-0010"
    assert stats["direct_two"]["n"] == 11


def test_a_run_that_fails_is_a_row_and_the_sweep_goes_on(tmp_path):
    req = SweepRequest(
        scenario=SCENARIO,
        family="canonical",
        n=2,
        controllers=["direct_two", "pbvs"],
        out=str(tmp_path),
        workers=2,
        overrides=NOISE,
        timeout_s=0.5,  # every run is killed: a failed row each
        progress=False,
    )
    stats = run_sweep(req)
    rows = read_rows(tmp_path / "runs.csv")
    assert len(rows) == 4 and all(r["status"] == "error" for r in rows)
    assert all("timeout" in r["error"] for r in rows)
    assert stats["direct_two"]["error"] == 2 and stats["pbvs"]["error"] == 2
    assert "Failed runs" in (tmp_path / "summary.md").read_text()


def test_dask_local_cluster_in_process(tmp_path):
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, processes=False, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        req = SweepRequest(
            scenario=SCENARIO,
            family="roll",
            n=2,
            controllers=["direct_two"],
            out=str(tmp_path),
            dask=cluster.scheduler_address,
            overrides=[*NOISE, "duration_s=2"],
            progress=False,
        )
        run_sweep(req)
    rows = read_rows(tmp_path / "runs.csv")
    assert sorted(r["task_id"] for r in rows) == ["roll-s0-0000", "roll-s0-0001"]
    assert all(r["returncode"] == "0" and r["status"] != "error" for r in rows)
    assert all(float(r["sim_time_s"]) == pytest.approx(2.0, abs=0.05) for r in rows)


def test_a_rig_bump_that_breaks_the_model_stops_the_run_without_a_crash(tmp_path):
    row = run_job(
        Job(
            scenario=SCENARIO,
            overrides=[
                *NOISE,
                "controller.name=direct_two",
                "duration_s=6",
                "faults.bump_translation_m=[0.0, 0.1, 0.0]",
                "faults.bump_rotation_deg=[0.0, 0.0, 90.0]",
            ],
            out_dir=str(tmp_path / "bump"),
        )
    )
    assert row["returncode"] == 0
    assert row["status"] in ("stopped_unsafe", "not_converged"), row
    assert row["nan_commands"] == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks", "spiral", "--n", "2", "--controllers", "direct_two"], "unknown family"),
        (["--tasks", "random", "--n", "0", "--controllers", "direct_two"], "--n"),
        (
            ["--tasks", "random", "--n", "100000000", "--controllers", "direct_two"],
            "--n: must be in [1, 100000], got 100000000",
        ),
        (
            ["--tasks", "random", "--n", "2", "--controllers", "direct_two,nope"],
            "unknown controller",
        ),
        (
            [
                "--tasks",
                "random",
                "--n",
                "2",
                "--controllers",
                "pbvs",
                "--dask",
                "tcp://127.0.0.1:1",
            ],
            "cannot reach the scheduler",
        ),
    ],
)
def test_malformed_sweep_requests_fail_at_once_with_one_line(args, message, tmp_path, capsys):
    rc = main(["sweep", SCENARIO, *args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


def _request(tmp_path, **kw):
    return SweepRequest(
        **{
            "scenario": SCENARIO,
            "family": "random",
            "n": 2,
            "controllers": ["direct_two"],
            "out": str(tmp_path / "out"),
            "progress": False,
            **kw,
        }
    )


def test_a_sweep_request_bounds_n(tmp_path):
    from projservo_drake.errors import UserError
    from projservo_drake.sweep.runner import MAX_TASKS, check_request

    assert MAX_TASKS == 100_000
    check_request(_request(tmp_path, n=MAX_TASKS))  # the bound itself is allowed
    cases = ((MAX_TASKS + 1, "must be in"), (10**8, "must be in"), (2.5, "must be a whole"))
    for n, message in cases:
        with pytest.raises(UserError, match=f"^--n: {message}"):
            run_sweep(_request(tmp_path, n=n))
    assert not (tmp_path / "out").exists()


def test_a_sweep_request_takes_a_law_class_by_its_import_path(tmp_path):
    import projservo_drake as ps
    from projservo_drake.errors import UserError
    from projservo_drake.sweep.runner import check_request
    from projservo_drake.systems.controllers.direct import DirectTwo

    req = _request(tmp_path, controllers=[DirectTwo, "pbvs"])
    assert req.controllers == [f"{DirectTwo.__module__}:DirectTwo", "pbvs"]
    check_request(req)
    # A class the workers could not import by its path: the clear error, not a garbled one.
    Main = type("Main", (ps.ControllerBlock,), {"__module__": "__main__"})

    class Local(ps.ControllerBlock):
        pass

    for cls, where in ((Main, "__main__"), (Local, __name__)):
        with pytest.raises(UserError, match=f"^--controllers: .*defined in {where} .*importable"):
            check_request(_request(tmp_path, controllers=[cls]))
    with pytest.raises(UserError, match="^--controllers: a law is a name.*got 3 \\(int\\)"):
        check_request(_request(tmp_path, controllers=[3]))
    with pytest.raises(UserError, match="^--controllers: a list of laws"):
        check_request(_request(tmp_path, controllers="direct_two"))
