"""Monte Carlo sweeps: tasks x laws, each run in its own process.

:func:`run_sweep` draws the tasks (:mod:`projservo_drake.sweep.tasks`),
identifies the projective model once in this process (so that every run hits
the model cache), then runs one :class:`~projservo_drake.batch.Job` per task
and law on a local pool of processes or on a Dask cluster, and stores one
record per finished run. A run that crashes is a record with status ``error``;
the sweep goes on. At the end it writes ``DIR/summary.md`` and the figures
(:mod:`projservo_drake.sweep.summary`).

The store (:mod:`projservo_drake.sweep.store`): ``DIR/runs.sqlite`` is the
source of truth, one SQLite transaction per finished run, one record per
(task_id, law); ``DIR/runs.csv`` is re-exported from it atomically after every
run. A killed sweep (even ``kill -9``, even while it writes) keeps every
record it had committed and nothing half-written.

One live sweep per ``DIR``: the sweep holds the store's lease (PID, host,
heartbeat) from before the identification until the summary is written; a
second sweep or a ``--resume`` while it runs is refused (UserError, exit 2,
naming it). A lease whose process is gone (this host) or whose heartbeat is
older than ``store.LEASE_TIMEOUT_S`` is taken over with a one-line warning.

``resume``: the runs with a valid record are skipped, the ``error`` (and
``interrupted``) ones and those whose record fails validation are run again,
and a larger ``n`` extends the sweep. A folder of an older version that has a
``runs.csv`` and no ``runs.sqlite`` is imported on ``--resume`` (valid rows
kept, a torn or glued row dropped and its run redone; the file is kept as
``runs.legacy.csv``); without ``--resume`` it is refused like any sweep.

Reading a sweep (for summaries, comparisons, notebooks)::

    from projservo_drake.sweep.store import read_records
    rows = read_records("results/sweep")   # the folder, its runs.sqlite or runs.csv

gives a list of dicts, one per (task_id, law), in task then law order, with
the :data:`COLUMNS` as keys and typed values (int, float, bool, str, None for
a value that could not be computed); every record is validated, one that fails
is left out with a warning line. ``store.read_store(DIR)`` also returns the
records that failed (``.invalid``). ``read_rows(DIR)`` (also importable from
here) gives the same rows as strings, as runs.csv shows them; that is what
``sweep.compare.load_sweep`` reads.

Layout of ``DIR``: ``sweep.json`` (the request), ``runs.sqlite`` (+ its
``-wal``/``-shm`` files while a sweep runs), ``runs.csv``, ``summary.md``,
``*.png``, and ``runs/<task_id>/<law>/`` (each run's results folder).
"""

import json
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

from projservo_drake.errors import UserError
from projservo_drake.sweep.store import (  # noqa: F401  (COLUMNS, read_rows: public here too)
    COLUMNS,
    CSV_NAME,
    DB_NAME,
    FAULT_COLUMNS,
    REDO_STATUSES,
    RUN_COLUMNS,
    TASK_COLUMNS,
    SweepStore,
    atomic_write_text,
    read_rows,
)

#: the largest ``--n`` (tasks of one sweep): far above any sweep that can finish (a run
#: takes seconds), low enough that a typo is refused at once instead of generating tasks
MAX_TASKS = 100_000


@dataclass
class SweepRequest:
    """What ``projservo sweep`` asks for (paths may be relative to the cwd)."""

    scenario: str
    family: str
    n: int
    # Law names or import paths; a class (as run_scenario accepts) is swept by its
    # ``package.module:Class`` path (one defined in __main__ is refused: workers import laws).
    controllers: list[str]
    out: str
    seed: int = 0
    # Backend: a local pool of `workers` processes, or a Dask scheduler address,
    # or a Dask LocalCluster of `dask_local` worker processes.
    workers: int = 1
    dask: str = ""
    dask_local: int = 0
    # Scenario overrides for every run ("dotted.key=value").
    overrides: list[str] = field(default_factory=list)
    resume: bool = False
    # Wall-clock limit of one run (s); a run over it is an error row.
    timeout_s: float = 900.0
    progress: bool = True
    # Persistent worker processes (batch.WorkerPool), each running `jobs_per_worker` runs
    # before it is replaced; False: one fresh process per run (batch.run_job).
    persistent: bool = True
    jobs_per_worker: int = 25

    def __post_init__(self):
        if isinstance(self.controllers, (list, tuple)):
            self.controllers = [_law_name(law) for law in self.controllers]


def _law_name(law):
    """A law class defined in an importable module as its ``module:Class`` path (the
    processes of a sweep import it by that path); anything else as given."""
    import inspect

    from projservo_drake import laws

    if inspect.isclass(law) and law.__module__ != "__main__" and "<locals>" not in law.__qualname__:
        return laws.target_of(law)
    return law


def fault_columns(scenario) -> dict:
    """The fault settings of a resolved scenario, as runs.csv columns."""
    from projservo_drake.identify import identification_noise

    f = scenario.faults

    def vec(v):
        return " ".join(f"{float(x):.6g}" for x in v)

    return {
        "noise_px": scenario.sensor.noise_px,
        "latency_frames": scenario.sensor.latency_frames,
        "drop_prob": f.drop_prob,
        "outlier_prob": f.outlier_prob,
        "identification_noise_px": identification_noise(scenario),
        "bump_camera": f.bump_camera,
        "bump_translation_m": vec(f.bump_translation_m),
        "bump_rotation_deg": vec(f.bump_rotation_deg),
        "joint_lag_s": f.joint_lag_s,
    }


def check_request(req: SweepRequest) -> None:
    """Fails at once (UserError, one line) on a malformed request."""
    from projservo_drake import laws
    from projservo_drake.sweep.tasks import FAMILIES

    if req.family not in FAMILIES:
        raise UserError(f"--tasks: unknown family '{req.family}' (known: {', '.join(FAMILIES)})")
    if isinstance(req.n, bool) or not isinstance(req.n, int):
        raise UserError(f"--n: must be a whole number of tasks, got {req.n!r}")
    if not 0 < req.n <= MAX_TASKS:
        raise UserError(f"--n: must be in [1, {MAX_TASKS}], got {req.n}")
    if isinstance(req.controllers, str):
        raise UserError(f"--controllers: a list of laws, got the string {req.controllers!r}")
    if not req.controllers:
        raise UserError("--controllers: needs at least one law")
    for law in req.controllers:
        if isinstance(law, type):  # what __post_init__ left: not importable by its path
            target = laws.target_of(law)
            raise UserError(
                f"--controllers: {law.__qualname__} is defined in {law.__module__} ({target}); "
                "the processes a sweep starts import laws by module: move it to an importable "
                "module"
            )
        if not isinstance(law, str):
            raise UserError(
                "--controllers: a law is a name, a package.module:Class path or a controller "
                f"class, got {law!r} ({type(law).__name__})"
            )
        try:
            laws.load_class(law, field_name="--controllers")
            laws.check_importable(law)
        except UserError as e:
            raise UserError(str(e)) from None
    if len(set(req.controllers)) != len(req.controllers):
        raise UserError("--controllers: a law is listed twice")
    if req.workers < 1:
        raise UserError(f"--workers: must be >= 1, got {req.workers}")
    if req.jobs_per_worker < 1:
        raise UserError(f"jobs_per_worker: must be >= 1, got {req.jobs_per_worker}")
    if req.dask and req.dask_local:
        raise UserError("--dask and --dask-local: choose one")
    if req.dask_local < 0:
        raise UserError(f"--dask-local: must be >= 1, got {req.dask_local}")
    if req.timeout_s is not None and not (0 < req.timeout_s < float("inf")):
        raise UserError(f"--timeout: must be a finite number of seconds > 0, got {req.timeout_s}")
    if not 0 <= req.seed < 2**63:
        raise UserError(f"--seed: must be in [0, 2^63), got {req.seed}")


def connect_dask(address: str, *, timeout_s: float = 10.0):
    """A dask.distributed Client of ``address``; UserError when unreachable."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise UserError(
            "--dask: dask.distributed is not installed (pip install 'projservo_drake[sweep]')"
        ) from None
    _probe(address)
    try:
        return Client(address, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"--dask: cannot reach the scheduler at {address}: {msg}") from None


def _probe(address: str, timeout_s: float = 3.0) -> None:
    """Refuses a tcp:// scheduler that does not accept a connection (no Dask retries)."""
    import socket
    from urllib.parse import urlsplit

    if "://" not in address:
        address = f"tcp://{address}"
    u = urlsplit(address)
    if u.scheme != "tcp" or not u.hostname:
        return
    try:
        port = u.port or 8786
        socket.create_connection((u.hostname, port), timeout=timeout_s).close()
    except (OSError, ValueError) as e:
        raise UserError(f"--dask: cannot reach the scheduler at {address}: {e}") from None


def local_dask_cluster(workers: int):
    """(cluster, client): a LocalCluster of ``workers`` processes, one thread each."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise UserError(
            "--dask-local: dask.distributed is not installed (pip install 'projservo_drake[sweep]')"
        ) from None
    cluster = LocalCluster(
        n_workers=workers, processes=True, threads_per_worker=1, dashboard_address=None
    )
    return cluster, Client(cluster)


def _request_record(req: SweepRequest) -> dict:
    d = asdict(req)
    for k in ("workers", "dask", "dask_local", "resume", "progress", "timeout_s", "n"):
        d.pop(k)
    d["scenario"] = str(Path(req.scenario).resolve())
    return d


def prepare(req: SweepRequest):
    """Scenario, tasks and the identified model; returns (scenario, base_overrides, tasks).

    The identification home is fixed to the scenario's start (unless the
    scenario sets one), so that one model, identified here, serves every task.
    """
    from projservo_drake.diagram import check_controllers, controller_needs_model
    from projservo_drake.identify import projective_model_for
    from projservo_drake.scenario import load_scenario
    from projservo_drake.sweep.tasks import generate_tasks

    overrides = list(req.overrides)
    scenario = load_scenario(req.scenario, overrides=overrides)
    if not scenario.identification.home_q_deg:
        home = ", ".join(f"{float(x):.10g}" for x in scenario.task.start_q_deg)
        overrides.append(f"identification.home_q_deg=[{home}]")
        scenario = load_scenario(req.scenario, overrides=overrides)
    tasks = generate_tasks(scenario, req.family, req.n, seed=req.seed, progress=req.progress)
    model = None
    if any(controller_needs_model(law) for law in req.controllers):
        model, source = projective_model_for(scenario, progress=req.progress)
        if req.progress:
            rms = model.summary.get("rms_px", float("nan"))
            print(f"projective model: {source} (reprojection RMS {rms:.3f} px)", file=sys.stderr)
    check_controllers(scenario, req.controllers, model)
    return scenario, overrides, tasks


def make_jobs(req: SweepRequest, base_overrides, tasks, out: Path):
    """[(Job, task, law)] for every task and law, in task-major order."""
    from projservo_drake import laws
    from projservo_drake.batch import Job

    scenario = str(Path(req.scenario).resolve())
    env = laws.plugin_environment(req.controllers)
    jobs = []
    for task in tasks:
        for law in req.controllers:
            jobs.append(
                (
                    Job(
                        scenario=scenario,
                        overrides=[
                            *task.seed_overrides(),
                            *base_overrides,
                            *task.overrides(),
                            f"controller.name={law}",
                        ],
                        out_dir=str(out / "runs" / task.task_id / laws.folder_name(law)),
                        label=f"{task.task_id}:{law}",
                        env=env,
                    ),
                    task,
                    law,
                )
            )
    return jobs


def _error_line(result: dict) -> str:
    """The run's one-line error (the CLI's ``projservo: ...`` line, not its debug hint)."""
    error = str(result.get("error") or "")
    if error.startswith("(set PROJSERVO_DEBUG"):
        try:
            lines = (Path(result["out_dir"]) / "stderr.txt").read_text().splitlines()
            error = next(ln for ln in reversed(lines) if ln.startswith("projservo:"))
        except (KeyError, OSError, StopIteration):
            pass
    return error


def _row(job, task, law, result: dict, faults: dict, user_overrides) -> dict:
    row = {**task.row(), **faults, **result}
    row["error"] = _error_line(result)
    model = result.get("projective_model")
    row["projective_model_source"] = model.get("source") if isinstance(model, dict) else None
    row["law"] = law
    row["label"] = job.label
    row["overrides"] = "; ".join(user_overrides)
    row.setdefault("controller", law)
    return row


def _warn(message: str) -> None:
    print(f"projservo: warning: {message}", file=sys.stderr)


def _check_resume(req: SweepRequest, out: Path, record: dict, has_runs: bool = False) -> int:
    """The ``n`` of the sweep already in ``out`` (0 if none); UserError if it differs: its
    scenario path, tasks, seed, overrides, or the scenario's resolved content (a file edited
    in place), or when its sweep.json is missing beside runs (nothing to check them by)."""
    path = out / "sweep.json"
    if not path.is_file():
        if has_runs:
            raise UserError(
                f"--resume: {path} is missing, so the sweep's settings cannot be checked against "
                "this one's; move the folder away or restore the file"
            )
        return 0
    try:
        old = json.loads(path.read_text())
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as e:
        raise UserError(f"--resume: {path} is unreadable ({e}); move it away") from None
    for k in ("scenario", "family", "seed", "overrides"):
        if old.get(k) != record.get(k):
            raise UserError(f"--resume: {k} differs from the sweep in {out} ({old.get(k)!r} there)")
    if "scenario_sha256" in old and old["scenario_sha256"] != record.get("scenario_sha256"):
        raise UserError(
            f"--resume: the scenario {record.get('scenario')} changed since the sweep in {out} "
            "started (its resolved content differs); resume with the same file, or use another "
            "--out"
        )
    n = old.get("n", 0)
    return n if isinstance(n, int) else 0


def _scenario_digest(scenario) -> str:
    """sha256 of the resolved scenario (every field, the overrides applied), as YAML."""
    import hashlib

    from projservo_drake.scenario import dump_scenario

    return hashlib.sha256(dump_scenario(scenario).encode()).hexdigest()


def _csv_rows(path: Path) -> int:
    """How many data lines a runs.csv has (0 when there is none or it cannot be read)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            return max(0, sum(1 for line in f if line.strip()) - 1)
    except OSError:
        return 0


def run_sweep(req: SweepRequest) -> dict:
    """Runs the sweep; returns the per-law summary (see summary.summarize)."""
    from projservo_drake.batch import run_job
    from projservo_drake.paths import check_output_dir
    from projservo_drake.scenario import load_scenario
    from projservo_drake.sweep.summary import write_summary

    check_request(req)
    out = Path(req.out).resolve()
    check_output_dir(out, "--out")
    loaded = load_scenario(req.scenario, overrides=list(req.overrides))  # fail at once
    record = _request_record(req)
    record["scenario_sha256"] = _scenario_digest(loaded)
    client = cluster = None
    if req.dask:
        client = connect_dask(req.dask)  # before any long work: fail at once
    exists = UserError(f"--out: a sweep exists in {out} (use --resume, or another --out)")
    db = out / DB_NAME
    if db.is_file() and db.stat().st_size == 0 and _csv_rows(out / CSV_NAME):
        db.unlink()  # an empty file holds no store: the runs.csv beside it is the record
    legacy = not db.exists() and (out / CSV_NAME).is_file()
    if legacy and not req.resume:
        raise exists  # an older version's folder: refused before a database is made in it
    store = None
    try:
        store = SweepStore(out)
        warning = store.acquire_lease()  # LeaseHeld: another sweep writes here
        if warning:
            _warn(warning)
        if store.count() > 0 and not req.resume:
            raise exists
        has_runs = store.count() > 0 or _csv_rows(out / CSV_NAME) > 0
        old_n = _check_resume(req, out, record, has_runs) if req.resume else 0
        if req.resume:
            store.check_integrity()
        if legacy:
            imported = store.import_legacy_csv()
            _warn(
                f"imported {len(imported.rows)} runs from {out / 'runs.csv'} of an older "
                f"version ({len(imported.invalid)} unreadable rows left out, their runs "
                "redone); kept the old file as runs.legacy.csv"
            )
        contents = store.read()
        if contents.invalid:
            _warn(contents.warning())
        unknown = 0 if contents.rows or contents.invalid else _csv_rows(store.csv_path)
        if unknown:
            raise UserError(
                f"--out: {store.csv_path} holds {unknown} runs that the store "
                f"{store.path} does not know; move one of them away (nothing was changed)"
            )
        if contents.rows or store.csv_path.exists():
            store.export_csv()  # runs.csv may lag the store (a kill between commit and export)
        scenario, base_overrides, tasks = prepare(req)
        atomic_write_text(
            out / "sweep.json", json.dumps({**record, "n": max(req.n, old_n)}, indent=2) + "\n"
        )
        done = {(r["task_id"], r["law"]) for r in contents.rows if r["status"] not in REDO_STATUSES}
        jobs = [
            j
            for j in make_jobs(req, base_overrides, tasks, out)
            if (j[1].task_id, j[2]) not in done
        ]
        if req.progress and done:
            redo = len(contents.rows) - len(done) + len(contents.invalid)
            print(
                f"resume: {len(done)} runs already done in {store.path}"
                + (f", {redo} failed or unreadable ones run again" if redo else ""),
                file=sys.stderr,
            )
        for job, _, _ in jobs:
            # What a killed attempt left in the run's folder (an error.txt...) goes.
            shutil.rmtree(job.out_dir, ignore_errors=True)
        faults = fault_columns(scenario)
        if jobs:
            ensure_compiled_kernels(progress=req.progress)
        if jobs and req.dask_local:
            cluster, client = local_dask_cluster(req.dask_local)
        sink = _Sink(store, req)
        if client is not None:
            _run_dask(client, jobs, sink, faults, req)
        elif req.persistent and jobs:
            from projservo_drake.batch import WorkerPool

            size = min(req.workers, len(jobs))
            with WorkerPool(size, jobs_per_worker=req.jobs_per_worker) as pool:
                _run_local(pool.run, jobs, sink, faults, req)
        else:
            _run_local(run_job, jobs, sink, faults, req)
        return write_summary(out, store.read().rows)
    finally:
        if store is not None:
            store.close()  # releases the lease
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def ensure_compiled_kernels(*, progress: bool) -> None:
    """Fill numba's cache with the control loop's kernels before workers start, so that they
    all load it (none compiles, none falls back to the numpy reference); nothing to do when
    it is ready or with PROJSERVO_JIT=0."""
    from projservo_drake.projective import _jit

    if _jit.SETTING == "0" or _jit.cache_ready():
        return
    if progress:
        print(
            "compiling the control loop's kernels into numba's cache (once; about 20 s)",
            file=sys.stderr,
        )
    if not _jit.compile_now():
        _warn("the kernels could not be compiled; the runs use the numpy reference")


class _Sink:
    """Stores each finished run (one transaction) and re-exports runs.csv."""

    def __init__(self, store: SweepStore, req: SweepRequest):
        self.store = store
        self.rank = {law: k for k, law in enumerate(req.controllers)}

    def write(self, row: dict, task) -> None:
        rank = self.rank.get(row["law"], 0)
        try:
            self.store.put(row, task_index=task.index, law_rank=rank)
        except ValueError as e:  # a run's metrics the store refuses: an error record instead
            from projservo_drake.analysis.metrics import empty_metrics

            bad = {**row, **empty_metrics(str(row.get("scenario")), row["law"])}
            bad.update(error=f"malformed metrics: {e}", law=row["law"], label=row["label"])
            self.store.put(bad, task_index=task.index, law_rank=rank)
        self.store.export_csv()


def _bar(req, total):
    if not req.progress or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="run", desc="sweep", file=sys.stderr, smoothing=0.1)


def _tick(bar, row, counts):
    counts[row.get("status")] = counts.get(row.get("status"), 0) + 1
    if bar is not None:
        bar.set_postfix_str(" ".join(f"{k}={v}" for k, v in sorted(counts.items(), key=str)))
        bar.update(1)


def _run_local(run_job, jobs, sink, faults, req) -> None:
    from concurrent.futures import ThreadPoolExecutor, as_completed

    bar, counts = _bar(req, len(jobs)), {}
    pool = ThreadPoolExecutor(max_workers=req.workers)
    try:
        futures = {
            pool.submit(run_job, job, timeout_s=req.timeout_s): (job, t, law)
            for job, t, law in jobs
        }
        for fut in as_completed(futures):
            job, task, law = futures[fut]
            row = _row(job, task, law, fut.result(), faults, req.overrides)
            sink.write(row, task)
            _tick(bar, row, counts)
    except KeyboardInterrupt:
        # Runs still going are killed with us (same process group) and not recorded.
        for f in futures:
            f.cancel()
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
        if bar is not None:
            bar.close()


def _run_dask(client, jobs, sink, faults, req) -> None:
    from dask.distributed import as_completed

    from projservo_drake.batch import run_job, run_job_persistent

    run = run_job_persistent if req.persistent else run_job
    bar, counts = _bar(req, len(jobs)), {}
    futures = {}
    for job, task, law in jobs:
        fut = client.submit(run, job, timeout_s=req.timeout_s, pure=False, key=f"run-{job.label}")
        futures[fut.key] = (fut, job, task, law)
    try:
        for fut in as_completed([f for f, *_ in futures.values()]):
            _, job, task, law = futures[fut.key]
            try:
                result = fut.result()
            except Exception as e:  # the worker died: a failed row, the sweep goes on
                from projservo_drake.analysis.metrics import empty_metrics

                result = empty_metrics(Path(job.scenario).stem, law)
                result.update(error=f"dask: {type(e).__name__}: {e}", out_dir=job.out_dir)
            row = _row(job, task, law, result, faults, req.overrides)
            sink.write(row, task)
            _tick(bar, row, counts)
    except KeyboardInterrupt:
        client.cancel([f for f, *_ in futures.values()])
        raise
    finally:
        if bar is not None:
            bar.close()
