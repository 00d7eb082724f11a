"""The three kinds of work of an experiment, free of Ray so each can be called (and tested) directly (the
stages that schedule them: sweeps/launcher.py):

1. `collect_data`: the expert (the cached pre-trained model of `[data] expert` at the data seed) and one
   dataset per training scenario.
2. `pretrained_model`: pre-training of one (algorithm, seed), cached by the content hash of (algorithm,
   config, datasets, training scenarios, seed, models it builds on) and reused by every density.
3. `online_run`: one (algorithm, density, seed) cell: deploy the pre-trained model for `online_episodes`
   episodes, logging per-episode metrics to MLflow in batches and checkpointing every few episodes, so a
   crashed or interrupted trial continues where it stopped; a finished run is never redone.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from apdt import pretrained, registry
from apdt.checkpoint import IntegrityError, config_hash, intact_or_aside, read_meta, recorded_sha256
from apdt.datasets import Dataset, recorded, recorder
from apdt.experts import dataset_digests, dataset_path, expert_datasets, expert_sha256, intact
from apdt.metrics import evaluation_summary, run_summary
from apdt.pretrained import ModelSpec, NonFiniteError, check_finite  # noqa: F401 (re-exported)
from apdt.registry import Algorithm
from apdt.results import (
    PROTOCOL,
    ResultsDB,
    datasets_read,
    flatten_params,
    git_dirty,
    git_sha,
    machine,
    package_versions,
)
from apdt.rollout import run_episodes
from apdt.seeding import seed_everything
from sweeps.spec import Sweep, plugin_files

Log = Callable[[str], None]


# ---------------------------------------------------------------------------------------------- data
def expert_model_spec(sweep: Sweep) -> ModelSpec:
    """The expert: `[data] expert` with the sweep's config for it, pre-trained at the data seed in the
    training scenarios; for `td3-lag` this is the `td3-lag` row's model at that seed (one training)."""
    d = sweep.data
    return ModelSpec(d.expert, sweep.algorithm_config(d.expert), d.seed, sweep.training_scenarios())


def mixture(sweep: Sweep) -> dict[str, dict[str, Any]]:
    """`[data] mixture` with each behaviour's config overrides ({} without a mixture)."""
    return {name: sweep.algorithm_config(name) for name in sweep.data.mixture}


def data_paths(sweep: Sweep, root: Path) -> dict[str, Path]:
    d, spec = sweep.data, expert_model_spec(sweep)
    return {f"u{n}": dataset_path(root, sweep.preset, spec, n, steps=d.expert_steps, noise=d.noise,
                                  mixture=mixture(sweep)) for n in d.users}


DATASETS_ARTIFACT = "datasets.json"
"""What the runs that read the datasets keep of them (at the Fig. 3 density): each training scenario's
per-episode energy, AoI and behaviour from its manifest, so that the report, which reads the DB alone,
draws the data's energy histogram against the budget."""


def datasets_artifact(sweep: Sweep, root: Path, folder: Path) -> Path:
    out = {}
    for name, path in data_paths(sweep, root).items():
        meta = read_meta(path)
        out[name] = {"budget_kj": meta["scenario"]["energy_budget_j"] / 1e3, "policy": meta["policy"],
                     **{k: meta.get(k, []) for k in ("episode_energy_kj", "episode_aoi", "episode_policy")}}
    target = folder / DATASETS_ARTIFACT
    target.write_text(json.dumps(out, sort_keys=True))
    return target


def collect_data(sweep: Sweep, root: Path, log: Log = print) -> dict[str, Path]:
    """Every training scenario's dataset, with the expert trained first unless it is cached."""
    d = sweep.data
    return expert_datasets(root, sweep.preset, expert_model_spec(sweep), steps=d.expert_steps,
                           noise=d.noise, mixture=mixture(sweep), log=log)


def verify_cache(sweep: Sweep, root: Path, log: Log = print) -> int:
    """Hash-check, in the driver, the sweep's datasets and its cached models (every (algorithm, seed) it
    pre-trains, the models they build on, the expert) before any trial reuses them; a corrupted file is
    moved aside (one line naming it and both hashes) and rebuilt by the stages. Returns how many were
    moved aside."""
    paths = data_paths(sweep, root)
    moved = sum(1 for p in paths.values() if p.exists() and not intact(p, log))
    have_data = all(p.exists() for p in paths.values())
    digests = dataset_digests(paths) if have_data else None
    cells = {(a, s) for a in registry.with_helpers(sweep.algorithms) for s in sweep.seeds}
    for algorithm, seed in sorted(cells | {(sweep.data.expert, sweep.data.seed)}):
        if needs_datasets(algorithm) and not have_data:
            continue  # its key needs the datasets, which the sweep collects first
        path = pretrained.model_path(root, model_spec(sweep, algorithm, seed, root, digests))
        if path.with_suffix(".summary.json").exists() and pretrained.verified_summary(path, log) is None:
            moved += 1
    return moved


# ---------------------------------------------------------------------------------------------- pretraining
def _build(sweep: Sweep, algorithm: str, seed: int, density: float | None = None) -> Algorithm:
    density = sweep.fig3_density if density is None else density
    return registry.make(algorithm, sweep.algorithm_config(algorithm) or None,
                         scenario=sweep.scenario(density), seed=seed)


def model_spec(sweep: Sweep, algorithm: str, seed: int, root: Path,
               digests: dict[str, str] | None = None) -> ModelSpec:
    """What the pre-trained model of (algorithm, seed) depends on; the target density is not part of it.
    `digests`: the datasets' SHA-256 if the caller has them (else read and checked here). A row that
    differs from another only online (a frozen control) has that row's model."""
    algorithm = sweep.pretrains_as(algorithm)
    cls = registry.algorithm_class(algorithm)
    if cls.uses_datasets and digests is None:
        digests = dataset_digests(data_paths(sweep, root))
    return ModelSpec(algorithm, sweep.algorithm_config(algorithm), seed, sweep.training_scenarios(),
                     digests if cls.uses_datasets else {},
                     {b: model_spec(sweep, b, seed, root, digests).key for b in cls.builds_on})


def needs_datasets(algorithm: str) -> bool:
    return registry.algorithm_class(algorithm).uses_datasets


def uses_data(sweep: Sweep) -> bool:
    """Whether a row of the sweep (or a model one builds on) learns from the datasets: a sweep where none
    does (heuristics, rows trained from scratch, one such cell re-run) collects no expert data."""
    return any(needs_datasets(a) for a in registry.with_helpers(sweep.algorithms))


def pretrained_model(sweep: Sweep, algorithm: str, seed: int, root: Path, log: Log = print
                     ) -> tuple[Path, dict[str, float]]:
    """The cached pre-trained model of (algorithm, seed), verified, or trained (resumably) if it is not
    there or not intact; the models it builds on first."""
    cls = registry.algorithm_class(algorithm)
    models = {b: pretrained_model(sweep, b, seed, root, log)[0] for b in cls.builds_on}
    return pretrained.pretrained_model(model_spec(sweep, algorithm, seed, root), root,
                                       sweep.scenario(sweep.fig3_density),
                                       datasets=data_paths(sweep, root) if cls.uses_datasets else {},
                                       models=models, log=log)


# ---------------------------------------------------------------------------------------------- online runs
@dataclass(frozen=True)
class Cell:
    """One run of the grid."""

    algorithm: str
    density: float
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algorithm}-rho{self.density:g}-s{self.seed}"


def run_identity(sweep: Sweep, cell: Cell, root: Path, known: dict[str, str] | None = None
                 ) -> tuple[str, dict[str, Any], dict[str, str]]:
    """(config_hash, tags, params) of a cell: the hash covers everything that determines its numbers.
    `known`: the datasets' digests if the caller has checked them (else read and checked here)."""
    paths = data_paths(sweep, root)
    # a method without data runs before the data exist too (`apdt tune`); then its tags name none
    have = needs_datasets(cell.algorithm) or all(p.exists() for p in paths.values())
    paths = paths if have else {}
    digests = {k: v for k, v in known.items() if k in paths} if known is not None else dataset_digests(paths)
    pre_key = model_spec(sweep, cell.algorithm, cell.seed, root, known).key
    resolved = registry.resolve_config(cell.algorithm, sweep.algorithm_config(cell.algorithm) or None)
    algo_config = registry.identity_fields(  # what `make` would build, without building it
        registry.algorithm_class(cell.algorithm), dataclasses.asdict(resolved), "added_later")
    config = {"experiment": sweep.experiment, "profile": sweep.profile, "preset": sweep.preset,
              "algorithm": cell.algorithm, "density": cell.density, "seed": cell.seed,
              "online_episodes": sweep.online_episodes, "eval_episodes": sweep.eval_episodes,
              # a row whose episodes are independent plays a checkpoint's worth of them side by side,
              # which orders an exploring or random policy's noise: part of its numbers, as the protocol is
              "checkpoint_every": sweep.checkpoint_every, "protocol": PROTOCOL,
              "pretrain_key": pre_key,
              "energy_budget_kj": sweep.scenario(cell.density).energy_budget_j / 1e3,
              "fig3_density": sweep.fig3_density,
              "data": dataclasses.asdict(sweep.data), "config": algo_config}
    key = config_hash(config)
    tags = {"algorithm": cell.algorithm, "base_algorithm": registry.base_algorithm(cell.algorithm),
            "density": f"{cell.density:g}", "seed": str(cell.seed),
            "profile": sweep.profile, "git_sha": git_sha(), "git_dirty": git_dirty(plugin_files(sweep)),
            "config_hash": key,
            "machine": machine(),
            "dataset_sha256": config_hash(digests), "preset": sweep.preset, "pretrain_key": pre_key,
            "expert_sha256": expert_sha256(paths), "protocol": PROTOCOL,
            "tuned": f"{sweep.tuned}, tuned at {sweep.tuned_at}" if sweep.tuned else "none (defaults)",
            "sweep_file": Path(sweep.source).name, **package_versions(),
            **{f"dataset_sha256.{k}": v for k, v in digests.items()}}
    return key, tags, {**flatten_params(config), "config_full": json.dumps(config, sort_keys=True)}


def other_datasets(sweep: Sweep, root: Path, db: ResultsDB) -> dict[str, int]:
    """The datasets' digests (`dataset_sha256`) other than this folder's that FINISHED runs of the sweep's
    experiment read, with their run counts: runs imported from a part made on a machine that collected
    other data, whose cells that learn from the data this sweep runs again (docs/harness.md)."""
    paths = data_paths(sweep, root)
    if not paths or not all(p.exists() for p in paths.values()) or not db.exists():
        return {}
    here = config_hash(dataset_digests(paths))
    found: dict[str, int] = {}
    for run in db.runs(sweep.experiment):
        read = datasets_read(run.data.tags)
        if read is not None and read != here:
            found[read] = found.get(read, 0) + 1
    return found


def machines_elsewhere(db: ResultsDB, experiment: str) -> list[str]:
    """The machines other than this one that FINISHED runs of `experiment` ran on (their `machine` tags):
    a sweep resumed there says so, since the same seed gives the same numbers on one machine only."""
    found = {r.data.tags.get("machine") for r in db.runs(experiment)} if db.exists() else set()
    return sorted(found - {machine(), None})


def finished_cells(sweep: Sweep, root: Path, db: ResultsDB) -> set[Cell]:
    """The cells that already have a FINISHED run of their config_hash (never run again); none when the
    datasets the hashes depend on are not there yet or not intact."""
    paths = data_paths(sweep, root)
    have_data = all(p.exists() for p in paths.values())
    if not db.exists() or (uses_data(sweep) and not have_data):
        return set()
    try:
        digests = dataset_digests(paths) if have_data else {}
    except IntegrityError:  # a corrupted dataset: the sweep says so and rebuilds it
        return set()
    done = {r.data.tags.get("config_hash") for r in db.runs(sweep.experiment)}
    cells = [Cell(a, d, s) for a, d, s in sweep.cells()]
    return {c for c in cells if run_identity(sweep, c, root, digests)[0] in done}


@dataclass
class Progress:
    """What a trial checkpoint holds besides the model: the run id and the episodes so far."""

    run_id: str
    rows: list[dict[str, float]]

    def save(self, folder: Path, algo: Algorithm) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        algo.save(folder / "model.npz")
        (folder / "progress.json").write_text(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def load(cls, folder: Path, algo: Algorithm) -> Progress:
        algo.load(folder / "model.npz")
        return cls(**json.loads((folder / "progress.json").read_text()))


def online_run(sweep: Sweep, cell: Cell, root: Path, db: ResultsDB, *,
               checkpoint_in: Path | None = None,
               checkpoint_out: Callable[[Progress, Algorithm, dict[str, float]], None] | None = None,
               log: Log = print) -> dict[str, float]:
    """Run one cell into the DB; returns its summary. `checkpoint_in` is the folder of a previous
    attempt's last checkpoint; `checkpoint_out` is called every `sweep.checkpoint_every` episodes."""
    key, tags, params = run_identity(sweep, cell, root)
    done = db.finished_run(sweep.experiment, key)
    if done is not None:
        log(f"{cell.name}: finished before as run {done}, not redone")
        return {**db.client.get_run(done).data.metrics, "skipped": 1.0}
    model, pre_summary = pretrained_model(sweep, cell.algorithm, cell.seed, root, log)
    tags["pretrained_sha256"] = recorded_sha256(model)  # verified; for td3-lag at the data seed: the expert's
    seed_everything(cell.seed)
    algo = _build(sweep, cell.algorithm, cell.seed, cell.density)
    algo.load(model)  # a resumed run too: its checkpoint holds only what the online phase added to it
    curves = algo.pretrain_curves()  # logged with the summary: the model's, not the online phase's
    algo.begin_online()
    if checkpoint_in is not None and (checkpoint_in / "progress.json").exists():
        progress = Progress.load(checkpoint_in, algo)
        db.reopen(progress.run_id)
        log(f"{cell.name}: resumed at episode {len(progress.rows)} of run {progress.run_id}")
    else:
        progress = Progress(db.start_run(sweep.experiment, cell.name, tags, params), [])
    run_id = progress.run_id
    try:
        logged = db.logged_steps(run_id)
        db.log_rows(run_id, [(j, r) for j, r in enumerate(progress.rows) if j not in logged])
        logged.update(range(len(progress.rows)))
        pending: list[tuple[int, dict[str, float]]] = []
        start = time.perf_counter() - (progress.rows[-1]["wall_s"] if progress.rows else 0.0)
        clocks = algo.online_clocks()  # what the method's clocks read before this episode

        def on_episode(j: int, row: dict[str, float]) -> None:
            row = {k: float(v) for k, v in row.items() if k != "env_seed"}
            check_finite(row, f"{cell.name} episode {j}")
            row["wall_s"] = time.perf_counter() - start
            for part, seconds in algo.online_clocks().items():  # e.g. DT's fine-tuning after episode j
                row[f"{CLOCK}{part}_s"] = seconds - clocks.get(part, 0.0)
                clocks[part] = seconds
            progress.rows.append(row)
            pending.append((j, row))
            log(f"{cell.name} episode {j + 1}/{sweep.online_episodes}: aoi {row['aoi']:.3f} "
                f"energy {row['energy_kj']:.2f} kJ violation {int(row['violation'])}")
            if len(pending) == sweep.checkpoint_every or j + 1 == sweep.online_episodes:
                # a retry replays the episodes after its checkpoint: steps already in MLflow stay single
                db.log_rows(run_id, [(k, r) for k, r in pending if k not in logged])
                logged.update(k for k, _ in pending)
                if checkpoint_out is not None:
                    checkpoint_out(progress, algo, row)
                pending.clear()

        scenario = sweep.scenario(cell.density)
        algo.use_recordings(recordings(sweep, cell, root, log))
        keep = not progress.rows and recorded_for_others(sweep, cell)  # a whole run, from episode 0
        player = recorder(algo, scenario, cell.seed) if keep else algo
        # chunk by chunk, from checkpoint to checkpoint: a chunk whose episodes are independent (asked at
        # its start: a frozen scratch row becomes so once its warm-up is over) plays side by side, so a
        # resumed run, which starts at a checkpoint, plays the chunks a whole run plays
        while len(progress.rows) < sweep.online_episodes:
            first = len(progress.rows)
            last = min(first + sweep.checkpoint_every, sweep.online_episodes)
            side_by_side = last - first if algo.episodes_independent and not keep else 1
            run_episodes(scenario, player, last, seed=cell.seed, on_episode=on_episode, first_episode=first,
                         num_envs=side_by_side)
        if keep:
            Dataset.concat(recorded(player)).save(recording_path(sweep, cell, root))
        summary = _finish(db, run_id, sweep, cell, progress.rows, pre_summary, algo, root, curves)
        log(f"{cell.name}: final aoi {summary['final_aoi']:.3f}, violation rate "
            f"{summary['final_violation_rate']:.2f}")
        return summary
    except (KeyboardInterrupt, SystemExit):
        db.finish(run_id, "KILLED")  # stopped from outside (Ctrl-C: Tune ends its trials by SystemExit)
        raise
    except BaseException:
        db.finish(run_id, "FAILED")  # never a result; a retry reopens it from its checkpoint
        raise


def recorded_bases(sweep: Sweep, algorithm: str) -> list[str]:
    """The rows of the sweep whose recorded episodes `algorithm` reads (DT: `td3-lag`, if it runs): its
    cells run in a stage after theirs (`sweeps.launcher.online_stage`)."""
    return [b for b in registry.algorithm_class(algorithm).builds_on if b in sweep.algorithms]


def recorded_for_others(sweep: Sweep, cell: Cell) -> bool:
    """Whether another row of the sweep builds on this cell's algorithm at its density (DT on td3-lag)."""
    return any(cell.algorithm in registry.algorithm_class(a).builds_on
               and cell.density in sweep.densities_of(a) for a in sweep.algorithms)


def recording_path(sweep: Sweep, cell: Cell, root: Path) -> Path:
    """A cell's recorded online episodes, named by its config_hash: only the same run's are ever read."""
    return Path(root) / "recordings" / f"{cell.name}-{run_identity(sweep, cell, root)[0]}.npz"


def recordings(sweep: Sweep, cell: Cell, root: Path, log: Log) -> dict[str, list[Dataset]]:
    """The recorded online episodes of the rows this cell's algorithm builds on (same density and seed),
    where an intact recording exists; the method plays them itself otherwise, to the same numbers."""
    out = {}
    for base in recorded_bases(sweep, cell.algorithm):
        path = recording_path(sweep, Cell(base, cell.density, cell.seed), root)
        if path.exists() and intact_or_aside(path, log, "playing it instead"):
            out[base] = Dataset.load(path).split()
            log(f"{cell.name}: {base}'s {len(out[base])} recorded online episodes, {path.name}")
    return out


def evaluate(sweep: Sweep, cell: Cell, algo: Algorithm) -> dict[str, float]:
    """After the online phase: `eval_episodes` with learning off and deterministic actions, on users of
    their own seed role, the same for every method at a seed."""
    if sweep.eval_episodes == 0:
        return {}
    algo.learning = False
    rows = run_episodes(sweep.scenario(cell.density), algo, sweep.eval_episodes, seed=cell.seed,
                        role="env:eval", num_envs=sweep.eval_episodes)  # independent: one batch
    return evaluation_summary(rows)


CLOCK = "clock_"
"""Per-episode keys `clock_<part>_s`: the seconds a clocked part of the online phase took after that
episode (`Algorithm.online_clocks`, e.g. DT's fine-tuning)."""


def clock_sums(rows: list[dict[str, float]]) -> dict[str, float]:
    """`<part>_wall_s`: each clocked part's seconds summed over the run's episodes (a resume included)."""
    keys = sorted({k for r in rows for k in r if k.startswith(CLOCK)})
    return {f"{k[len(CLOCK):-2]}_wall_s": float(sum(r.get(k, 0.0) for r in rows)) for k in keys}


def _finish(db: ResultsDB, run_id: str, sweep: Sweep, cell: Cell, rows: list[dict[str, float]],
            pre_summary: dict[str, float], algo: Algorithm, root: Path,
            curves: dict[str, list[tuple[int, float]]] | None = None) -> dict[str, float]:
    def column(key: str) -> np.ndarray:
        return np.array([r[key] for r in rows])

    summary = {**run_summary(column("aoi"), column("violation"), column("oldest_first_aoi")),
               "run_wall_s": rows[-1]["wall_s"], **pre_summary,  # `wall_s` is per episode
               **clock_sums(rows)}
    folder = Path(root) / "runs" / run_id
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(
        {"sweep": sweep.as_dict(), "cell": dataclasses.asdict(cell)}, sort_keys=True, indent=1, default=str))
    keys = sorted({k for r in rows for k in r})
    lines = [",".join(["episode", *keys])]
    lines += [",".join([str(j), *(repr(r.get(k, float("nan"))) for k in keys)]) for j, r in enumerate(rows)]
    (folder / "episodes.csv").write_text("\n".join(lines) + "\n")
    algo.save(folder / "checkpoint.npz", replay=False)  # the policy the online phase left, deployable
    files = [folder / "config.json", folder / "episodes.csv", folder / "checkpoint.npz",
             folder / "checkpoint.npz.json"]
    files += algo.artifacts(folder)  # e.g. APDT's attention in its last online episode
    if needs_datasets(cell.algorithm) and cell.density == sweep.fig3_density:
        files.append(datasets_artifact(sweep, root, folder))
    summary.update(evaluate(sweep, cell, algo))
    check_finite(summary, f"{cell.name} summary")
    db.log_summary(run_id, summary)
    steps: dict[int, dict[str, float]] = {}
    for name, points in (curves or {}).items():
        for step, value in points:
            steps.setdefault(step, {})[name] = value
    db.log_rows(run_id, sorted(steps.items()))  # the pre-training's curves, step = pre-training step
    db.log_artifacts(run_id, files)
    db.finish(run_id, "FINISHED")
    shutil.rmtree(folder, ignore_errors=True)
    return summary
