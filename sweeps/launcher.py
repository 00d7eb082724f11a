"""Runs a sweep through Ray Tune (docs/protocol.md §6): up to four grids, one CPU per trial, into one
MLflow DB.

    prepare       one trial for the expert data (the expert's model at the data seed, then one dataset
                  per training scenario; none when no row learns from them), and one per (algorithm,
                  seed) for the methods that pre-train without the datasets (cached by content hash; the
                  expert's own (algorithm, seed) is the data trial's)
    pretrain      one trial per (algorithm, seed) of the methods that learn from the datasets, and the
                  online runs of every model `prepare` made (the DRL rows, the heuristics)
    online        the online runs of the models `pretrain` made (DT, APDT, the cloners), and of rows that
                  read a recorded row of `pretrain` (DT reads `td3-lag`'s episodes)
    online-after  the online runs that read a recorded row of `online` (none among the built-in rows)

An online run (one per (algorithm, density, seed), checkpointed, retried, resumable) goes into the first
stage after the ones that make what it reads (`online_stage`), so no stage waits for work it does not
need; its numbers are its inputs', wherever it runs.

The DB and the experiment are created here in the driver before any trial starts. `RAY_ADDRESS` set:
the same grids run on that cluster (the results folder must then be shared storage and the DB a tracking
server). Ray, not the trial, decides where a trial runs; a trial only needs the sweep file's content.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from apdt import pretrained, registry
from apdt.checkpoint import IntegrityError
from apdt.results import EnvironmentFaultError, ResultsDB, StageClock, check_cluster, tracking_uri
from apdt.wording import count
from sweeps import pipeline, progress
from sweeps.progress import JobProgress, Stage
from sweeps.spec import Sweep, SweepError, parse, register_plugins

STAGES = ("prepare", "pretrain", "online", "online-after")
"""prepare: the expert data and the pre-training of every method that needs no data, side by side;
pretrain: the methods that learn from the datasets, beside the online runs of the models prepare made;
online: the runs of the models pretrain made; online-after: runs that read a recorded run of online."""


def trial_setup(config: dict[str, Any]) -> tuple[Sweep, Path]:
    """Every trial starts from the same state whatever ran in its worker before (reuse_actors)."""
    import torch

    torch.set_num_threads(1)
    os.environ["MLFLOW_TRACKING_URI"] = config["tracking_uri"]
    register_plugins(config["sweep"].get("plugins", {}))
    return parse(config["sweep"], config["source"]), Path(config["results"])


def stage_trial(config: dict[str, Any]) -> None:
    """One trial of a stage: an online run where the cell has a density, else data or a model."""
    (online_trial if "density" in config["cell"] else prepare_trial)(config)


def prepare_trial(config: dict[str, Any]) -> None:
    """The expert data, or one cached pre-trained model."""
    from ray import tune

    sweep, root = trial_setup(config)
    cell = config["cell"]
    if "data" in cell:
        pipeline.collect_data(sweep, root, log=_to_trial_log)
        tune.report({"done": 1})
    else:
        _, summary = pipeline.pretrained_model(sweep, cell["algorithm"], cell["seed"], root,
                                               log=_to_trial_log)
        tune.report({"done": 1, **summary})


def online_trial(config: dict[str, Any]) -> None:
    from ray import tune

    sweep, root = trial_setup(config)
    cell = pipeline.Cell(config["cell"]["algorithm"], float(config["cell"]["density"]),
                         int(config["cell"]["seed"]))
    db = ResultsDB.at(root)

    def save(progress: pipeline.Progress, algo, row: dict[str, float]) -> None:
        with tempfile.TemporaryDirectory() as folder:
            progress.save(Path(folder), algo)
            tune.report({"episode": len(progress.rows), "aoi": row["aoi"], "done": 0},
                        checkpoint=tune.Checkpoint.from_directory(folder))

    checkpoint = tune.get_checkpoint()
    try:
        if checkpoint is None:
            summary = pipeline.online_run(sweep, cell, root, db, checkpoint_out=save, log=_to_trial_log)
        else:
            with checkpoint.as_directory() as folder:
                summary = pipeline.online_run(sweep, cell, root, db, checkpoint_in=Path(folder),
                                              checkpoint_out=save, log=_to_trial_log)
    except (pipeline.NonFiniteError, IntegrityError) as error:  # a retry would fail the same way
        tune.report({"done": 1, "non_finite": f"{type(error).__name__}: {error}"})
        return
    tune.report({"done": 1, **summary})


def _to_trial_log(line: str) -> None:
    """Trial lines go to the trial's own log (Ray keeps them per trial), not to the driver."""
    print(line, flush=True)


def _progress_callback(stage: str, grid: list[dict[str, Any]], key: str, verbose: bool):
    from ray import tune

    class ProgressLines(tune.Callback):
        """One driver line per finished trial: the stage's and the job's done/total, elapsed and ETA
        (sweeps/progress.py), the cell and its final AoI; with --verbose also one per checkpoint report."""

        def job(self) -> JobProgress | None:
            return _job(key)  # a module function: the pickled callback holds no sink, stream or job

        def index(self, trial) -> int:
            return grid.index(trial.config["cell"])

        def on_trial_start(self, iteration, trials, trial, **info) -> None:
            job = self.job()
            if job is not None:
                job.trial_started(key, self.index(trial))

        def was_there(self, trial) -> bool:
            """A trial the job's plan found done (a cached model, the datasets): counted from the start."""
            job = self.job()
            return job is not None and job.stages[key].kinds[self.index(trial)] == progress.SKIP

        def finished(self, trial) -> str:
            job = self.job()
            if job is None:
                return f"[{stage}]"
            job.trial_finished(key, self.index(trial))
            return job.line(key)

        def on_trial_result(self, iteration, trials, trial, result, **info) -> None:
            cell = ", ".join(f"{k}={v}" for k, v in trial.config["cell"].items())
            if "non_finite" in result:
                _emit(key, f"{self.finished(trial)} {cell} FAILED: {result['non_finite']}")
            elif result.get("done"):
                if result.get("skipped") or self.was_there(trial):
                    extra = " (finished before, not redone)"
                else:
                    extra = f" final_aoi {result['final_aoi']:.3f}" if "final_aoi" in result else ""
                _emit(key, f"{self.finished(trial)} {cell} done{extra}")
            elif "episode" in result and verbose:
                _emit(key, f"[{stage}] {cell}: episode {result['episode']}, aoi {result['aoi']:.3f}")

        def on_trial_error(self, iteration, trials, trial, **info) -> None:
            _emit(key, f"{self.finished(trial)} {trial.config['cell']} failed")

    return ProgressLines()


def stage_key(sweep: Sweep, stage: str) -> str:
    """A stage's name in the job's progress (and its progress sink's): the same in a resumed driver."""
    return f"{sweep.experiment}:{stage}"


def plan(job: JobProgress, sweep: Sweep, root: Path, finished: set[pipeline.Cell] | None = None) -> None:
    """Add (or plan again) every stage of `sweep` in `job`, each trial with its kind: what is already there
    (a FINISHED run, a cached model, the datasets) is a skip, counted as done from the start."""
    root = Path(root).resolve()
    finished = pipeline.finished_cells(sweep, root, ResultsDB.at(root)) if finished is None else finished
    paths = pipeline.data_paths(sweep, root)
    have_data = all(p.exists() for p in paths.values())
    digests = None
    with contextlib.suppress(IntegrityError):
        digests = pipeline.dataset_digests(paths) if have_data else None

    def kind(cell: dict[str, Any]) -> str:
        if "data" in cell:
            return progress.SKIP if have_data else "data"
        algorithm = cell["algorithm"]
        if "density" in cell:
            done = pipeline.Cell(algorithm, float(cell["density"]), int(cell["seed"])) in finished
            return progress.SKIP if done else f"online {algorithm}"
        parent = registry.parent(algorithm)
        if parent != algorithm and not sweep.algorithm_config(algorithm).get("from_scratch"):
            job.relate(f"pretrain {algorithm}", f"pretrain {parent}")  # a from-scratch row trains nothing
        if pipeline.needs_datasets(algorithm) and digests is None:
            return f"pretrain {algorithm}"
        spec = pipeline.model_spec(sweep, algorithm, cell["seed"], root, digests)
        path = pretrained.model_path(root, spec)
        cached = path.exists() and path.with_suffix(".summary.json").exists()
        if cached:  # what it took when it was made (every leg, if it was resumed): the ETA of the same work
            with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
                job.record(f"pretrain {algorithm}",
                           json.loads(path.with_suffix(".summary.json").read_text())["pretrain_wall_s"])
        return progress.SKIP if cached else f"pretrain {algorithm}"

    for stage in STAGES:
        grid = _grid(sweep, stage)
        if grid:
            job.plan(stage_key(sweep, stage), [kind(c) for c in grid], label=stage)


def model_stage(sweep: Sweep, algorithm: str) -> int:
    """The stage (index into STAGES) whose trials make the row's pre-trained model: `pretrain` where it or
    a model it builds on learns from the datasets, else `prepare`."""
    chain = registry.with_helpers([sweep.pretrains_as(algorithm)])
    return int(any(pipeline.needs_datasets(a) for a in chain))


def online_stage(sweep: Sweep, algorithm: str) -> int:
    """The first stage after every stage that makes what the row's online runs read: its model, and the
    recorded runs of the rows it builds on (DT: `td3-lag`'s, at the same density and seed)."""
    bases = [online_stage(sweep, b) for b in pipeline.recorded_bases(sweep, algorithm)]
    stage = max([model_stage(sweep, algorithm), *bases]) + 1
    if stage >= len(STAGES):
        raise SweepError(f"{sweep.source}: {algorithm}'s runs read recorded runs {stage - 1} stages deep; "
                         f"a sweep has {len(STAGES)} stages")
    return stage


def _grid(sweep: Sweep, stage: str) -> list[dict[str, Any]]:
    """The stage's trials, the longest kinds first: the data, then the pre-training, then the online runs
    in the sweep's order."""
    trained = dict.fromkeys(sweep.pretrains_as(a) for a in registry.with_helpers(sweep.algorithms))
    pretraining = [{"algorithm": a, "seed": s} for a in trained for s in sweep.seeds]
    index = STAGES.index(stage)
    # the data first (none when no row learns from them): the longest trial first
    collects = pipeline.uses_data(sweep)
    data = [{"data": sweep.data.expert}] if index == 0 and collects else []
    expert = {"algorithm": sweep.data.expert, "seed": sweep.data.seed} if collects else None
    made = data + [c for c in pretraining if model_stage(sweep, c["algorithm"]) == index and c != expert]
    runs = [{"algorithm": a, "density": d, "seed": s} for a, d, s in sweep.cells()
            if online_stage(sweep, a) == index]
    return made + runs


class ClusterError(EnvironmentFaultError):
    """The Ray cluster at RAY_ADDRESS refused the connection; the message says what to do."""


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """A TCP connection to host:port of RAY_ADDRESS first: Ray's own client retries a closed port for
    minutes before it fails."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return  # "auto" and the like: Ray finds the address itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        reason = error.strerror or error
        raise ClusterError(f"RAY_ADDRESS={address!r}: nothing answers at {host}:{port} ({reason}); start the "
                           "cluster (`ray start --head`) or unset RAY_ADDRESS to run locally") from None


def init_ray(verbose: bool = True) -> None:
    """A local Ray on this machine's cores, or the cluster at RAY_ADDRESS (a bare init reads it); Ray's
    own INFO and WARNING lines only when `verbose`."""
    import ray

    if ray.is_initialized():
        return
    global _STARTED_RAY
    _STARTED_RAY = True
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    # workers import this checkout (and any plugin folder on the driver's path) like the driver does
    paths = [p for p in sys.path if p and Path(p).is_dir()]
    env = {"PYTHONPATH": os.pathsep.join(paths)}
    level = logging.INFO if verbose else logging.ERROR
    address = os.environ.get("RAY_ADDRESS")
    if not address:  # a new local instance, even when another Ray already runs on this machine
        ray.init(address="local", num_cpus=os.cpu_count() or 1, log_to_driver=False,
                 include_dashboard=False, runtime_env={"env_vars": env}, logging_level=level)
        return
    _probe(address)
    try:
        ray.init(log_to_driver=False, runtime_env={"env_vars": env}, logging_level=level)
    except Exception as error:  # noqa: BLE001  Ray raises many kinds; the user needs one line
        _STARTED_RAY = False
        lines = str(error).strip().splitlines() or [type(error).__name__]
        hint = ("; the cluster needs its token: set RAY_AUTH_MODE=token and RAY_AUTH_TOKEN"
                if "auth" in str(error).lower() or "token" in str(error).lower() else
                "; check that the cluster is up (`ray status`) and the address")
        raise ClusterError(f"RAY_ADDRESS={address!r}: cannot connect ({lines[-1][:200]}){hint}") from None


_SINKS: dict[str, tuple[Any, Any, JobProgress]] = {}
"""Progress sinks by stage key: (log, the stdout it writes to, the job's progress). Tune pickles its
callbacks, so a callback holds only a key, never the log, a stream or the job."""


def _job(key: str) -> JobProgress | None:
    """The job's progress of a stage key (none for a restored callback in a new process)."""
    sink = _SINKS.get(key)
    return sink[2] if sink else None


def _emit(key: str, line: str) -> None:
    """`log(line)` with stdout as it was when the sink was made: also while `banners` redirects it (a
    `print` or a lambda that looks sys.stdout up when called would otherwise write into driver.log)."""
    log, stream, _ = _SINKS.get(key) or (print, sys.__stdout__, None)  # a restored callback elsewhere
    with contextlib.redirect_stdout(stream):
        log(line)


class _LazyLog(io.TextIOBase):
    """A log file opened (and its folder made) on the first write: a step that prints nothing, such as a
    refused cluster connection, creates nothing."""

    def __init__(self, path: Path) -> None:
        self.path, self.handle = path, None

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        if self.handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.handle = open(self.path, "a")  # noqa: SIM115  closed by close()
        return self.handle.write(text)

    def flush(self) -> None:
        if self.handle is not None:
            self.handle.flush()

    def close(self) -> None:
        if self.handle is not None:
            self.handle.close()
            self.handle = None


@contextlib.contextmanager
def banners(root: Path, verbose: bool):
    """Ray's and MLflow's banners, hints and INFO lines: shown with --verbose, otherwise appended to
    <results>/ray/driver.log. The suite's own lines go through `log`, which keeps its own stream."""
    if verbose:
        yield
        return
    import mlflow  # noqa: F401  both set their loggers' levels when imported: import first, then quieten
    import ray  # noqa: F401

    quiet = {name: logging.getLogger(name) for name in ("ray", "mlflow", "alembic")}
    levels = {name: logger.level for name, logger in quiet.items()}
    for logger in quiet.values():
        logger.setLevel(logging.ERROR)
    sink = _LazyLog(root / "ray" / "driver.log")
    try:
        with contextlib.redirect_stdout(sink):
            yield
    finally:
        sink.close()
        for name, logger in quiet.items():
            logger.setLevel(levels[name])


_STARTED_RAY = False
"""Whether `init_ray` started the Ray this process is connected to (only that one is shut down)."""


def shutdown_ray() -> None:
    """End the local Ray this process started and remove its session folder (logs, sockets, spilled
    objects under Ray's temporary directory), so that sweeps leave nothing behind; a cluster at
    RAY_ADDRESS is only disconnected from."""
    import ray

    global _STARTED_RAY
    if not (ray.is_initialized() and _STARTED_RAY):
        return
    _STARTED_RAY = False
    session = None
    if not os.environ.get("RAY_ADDRESS"):
        with contextlib.suppress(AttributeError):
            from ray._private import worker  # the session folder is not exposed publicly

            session = Path(worker._global_node.get_session_dir_path())
    ray.shutdown()
    if session is not None and session.name.startswith("session_"):
        shutil.rmtree(session, ignore_errors=True)
        latest = session.parent / "session_latest"
        if latest.is_symlink() and Path(os.readlink(latest)).name == session.name:
            latest.unlink()


def run_sweep(sweep: Sweep, raw: dict[str, Any], root: Path, resume: bool = False,
              log=print, verbose: bool = False, job: JobProgress | None = None) -> dict[str, list[str]]:
    """Every stage; returns the failed trials, per stage (a failed data or pre-training trial stops
    the sweep: later stages need every dataset and model). `job`: the progress of the whole job this
    sweep is part of (planned by `plan`); None: this sweep alone."""
    root = Path(root).resolve()
    check_cluster(tracking_uri(root), os.environ.get("RAY_ADDRESS"))
    with banners(root, verbose):
        init_ray(verbose)  # first: a cluster that refuses leaves no DB behind
        db = ResultsDB.at(root)
        db.experiment_id(sweep.experiment)  # create the DB schema and the experiment before any trial
        stale = db.mark_stale(sweep.experiment)
    if stale:
        log(f"{count(len(stale), 'run')} left RUNNING by an interrupted sweep marked KILLED")
    elsewhere = pipeline.machines_elsewhere(db, sweep.experiment)
    if elsewhere and not os.environ.get("RAY_ADDRESS"):  # on a cluster the trials run elsewhere anyway
        log(f"note: runs of '{sweep.experiment}' in this results folder ran on another machine "
            f"({'; '.join(elsewhere)}); the same seed gives the same numbers on one machine only, "
            "so provenance will name each machine")
    moved = pipeline.verify_cache(sweep, root, log)
    if moved:
        log("the corrupted files above are rebuilt by this sweep")
    if job is None or stage_key(sweep, STAGES[0]) not in job.stages or moved:  # moved: no longer done
        job = job or JobProgress(int(_cpus()) or 1)
        with banners(root, verbose):
            plan(job, sweep, root)
    failed: dict[str, list[str]] = {}
    for stage in STAGES:
        with StageClock(root, sweep.experiment, stage):  # an interrupted stage's time counts too
            errors = run_stage(sweep, raw, root, stage, resume, log, verbose, job)
        if errors:
            failed[stage] = [line for _, line in errors]
            if any("density" not in cell for cell, _ in errors):  # a failed online run leaves the others'
                break                                            # inputs intact; data or a model does not
        other = pipeline.other_datasets(sweep, root, db) if stage == "prepare" else {}
        if other:
            log(f"note: {count(sum(other.values()), 'FINISHED run')} of '{sweep.experiment}' read other "
                f"datasets ({', '.join(other)}) than this folder collected: their cells that learn from the "
                "data run again here, and check_results names both sets (parts of one sweep must make the "
                "same data)")
    with banners(root, verbose):  # every trial has ended: a RUNNING run now is a killed worker's
        left = db.mark_stale(sweep.experiment)
    if left:
        log(f"{count(len(left), 'run')} whose worker died marked KILLED (not results; the next sweep redoes "
            "them)")
    return failed


def run_stage(sweep: Sweep, raw: dict[str, Any], root: Path, stage: str, resume: bool = False,
              log=print, verbose: bool = False, job: JobProgress | None = None) -> list[tuple[dict, str]]:
    """One grid through Tune; returns its failed trials (cell, what failed). Raises KeyboardInterrupt if
    Tune was stopped."""

    grid = _grid(sweep, stage)
    if not grid:
        return []
    key = stage_key(sweep, stage)
    if job is None or key not in job.stages:
        job = JobProgress(int(_cpus()) or 1)
        job.plan(key, [f"{stage} trial"] * len(grid), label=stage)
    _SINKS[key] = (log, sys.stdout, job)
    try:
        return _run_grid(sweep, raw, root, stage, grid, resume, key, verbose)
    finally:
        del _SINKS[key]


def unfinished_words(left: list[int], planned: Stage | None) -> str:
    """The grid indices an interrupt left, counted as the progress line counts them: those the plan
    found done (a cached model, the datasets), which Tune had not yet reached, are named apart, since they
    take no time."""
    cached = sum(1 for i in left if planned is not None and i in planned.finished)
    skipped = "found done, which Tune had not yet reached"
    if cached == len(left):
        return f"only {count(cached, 'trial')} {skipped}"
    words = f"{count(len(left) - cached, 'trial')} unfinished"
    return f"{words} (and {cached} {skipped})" if cached else words


def stage_fingerprint(sweep: Sweep, raw: dict[str, Any], grid: list[dict[str, Any]]) -> dict[str, Any]:
    """What a stage's stored Tune experiment was started with, which a resume must find unchanged: the
    sweep file, the per-algorithm config it resolves to (a budgets or tuned file it names may have changed
    since, which the file's own text does not show) and the stage's grid."""
    return json.loads(json.dumps({"sweep": raw, "config": sweep.config, "grid": grid}))


LOST_CHECKPOINT = "does not exist on storage anymore"
"""What Ray Tune says when a restored trial's recorded checkpoint is missing."""


def _run_grid(sweep: Sweep, raw: dict[str, Any], root: Path, stage: str, grid: list[dict[str, Any]],
              resume: bool, key: str, verbose: bool) -> list[tuple[dict, str]]:
    from ray import tune

    def log(line: str) -> None:
        _emit(key, line)

    name = f"{sweep.experiment}-{stage}"
    storage = Path(root) / "ray"
    trainable = tune.with_resources(stage_trial, {"cpu": 1})
    log(f"[{stage}] {count(len(grid), 'trial')} on {count(int(_cpus()), 'CPU')}")
    path = storage / name
    # a stage of an earlier layout or config starts afresh; FINISHED runs and cached models are kept
    fingerprint = storage / f"{name}.sweep.json"
    started = stage_fingerprint(sweep, raw, grid)
    same = fingerprint.exists() and json.loads(fingerprint.read_text()) == started
    # inside banners: restoring reads the trials' files and warns of each one an interrupt left unwritten
    # (Ray's warnings, silenced without --verbose)
    with banners(Path(root), verbose):
        restored = resume and same and tune.Tuner.can_restore(str(path))
        if restored and not _state_readable(path):  # Ray would go on with no trials and fail later
            log(f"[{stage}] Tune's saved state is unreadable (the sweep was killed while Ray wrote it); the "
                "stage runs again as a fresh grid, finished runs kept")
            restored = False
        if restored:
            tuner = tune.Tuner.restore(str(path), trainable, resume_errored=True)
        else:  # a fresh grid (a changed sweep file too); FINISHED runs of unchanged cells are skipped
            storage.mkdir(parents=True, exist_ok=True)
            fingerprint.write_text(json.dumps(started, sort_keys=True))
            common = {"sweep": raw, "source": sweep.source, "results": str(root),
                      "tracking_uri": tracking_uri(root)}
            tuner = tune.Tuner(
                trainable,
                param_space={**common, "cell": tune.grid_search(grid)},
                tune_config=tune.TuneConfig(reuse_actors=True),
                run_config=tune.RunConfig(
                    name=name, storage_path=str(storage), verbose=0,
                    callbacks=[_progress_callback(stage, grid, key, verbose)],
                    failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                    checkpoint_config=tune.CheckpointConfig(num_to_keep=1)))
        results = tuner.fit()  # the progress callback writes through `_emit`, where `log` did
    errors = [(r.config["cell"], f"{r.config['cell']}: {type(r.error).__name__}: {_last_line(r.error)}")
              for r in results if r.error is not None]
    errors += [(r.config["cell"], f"{r.config['cell']}: {r.metrics['non_finite']}")
               for r in results if r.error is None and "non_finite" in (r.metrics or {})]
    unfinished = [r for r in results if r.error is None and not (r.metrics or {}).get("done")]
    if unfinished:  # Tune stopped early (Ctrl-C): the next stage must not start
        # a trial Tune never started has no config in its result: what is left is what did not end
        ended = {grid.index(r.config["cell"]) for r in results
                 if r.config and (r.error is not None or (r.metrics or {}).get("done"))}
        job = _job(key)
        left = unfinished_words([i for i in range(len(grid)) if i not in ended],
                                job.stages[key] if job else None)
        log(f"[{stage}] interrupted with {left}; continue with `apdt sweep FILE --resume`")
        raise KeyboardInterrupt
    lost = [line for _, line in errors if LOST_CHECKPOINT in line]
    if restored and lost:  # Tune's state named a checkpoint a SIGKILL left unwritten or half-replaced
        log(f"[{stage}] {count(len(lost), 'trial')} could not be restored: their last checkpoint is gone "
            "(the sweep was killed while Ray replaced it); the stage runs again as a fresh grid, finished "
            "runs kept")
        job = _SINKS[key][2]
        job.plan(key, job.stages[key].kinds, label=stage)  # its trials from the start again
        return _run_grid(sweep, raw, root, stage, grid, False, key, verbose)
    log(f"[{stage}] {len(results) - len(errors)} of {count(len(results), 'trial')} done"
        + (f", {len(errors)} failed" if errors else ""))
    for _, line in errors:
        log(f"  failed {line}")
    for result in results:  # a finished trial's checkpoint is superseded by its run's artifacts
        if result.error is None and result.checkpoint is not None:
            shutil.rmtree(result.checkpoint.path, ignore_errors=True)
    return errors


def _state_readable(path: Path) -> bool:
    """Whether the newest of Tune's experiment-state files (the one a restore reads) is whole JSON."""
    states = sorted(path.glob("experiment_state-*.json"))
    try:
        return bool(states) and isinstance(json.loads(states[-1].read_bytes()), dict)
    except (ValueError, OSError):
        return False


def _last_line(error: BaseException | None) -> str:
    """The error's last line: a Ray task error ends with the original exception's message."""
    text = str(error).strip().splitlines()
    return text[-1] if text else ""


def _cpus() -> float:
    import ray

    return ray.cluster_resources().get("CPU", 0)
