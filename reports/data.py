"""Everything the report shows, read from the results DB alone (docs/protocol.md §7): FINISHED runs only, so a
failed, killed or still running run never counts. Params arrive as strings from MLflow; cast here.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apdt.results import ResultsDB, newest_per_cell

CURVES = ("aoi", "energy_kj", "oldest_first_aoi", "lower_bound_aoi", "violation", "oldest_choice_fraction",
          "repeat_choice_fraction", "lambda")
"""Per-episode metrics the report reads (`lambda`: the DRL rows' Lagrange multiplier; empty elsewhere)."""
PRETRAIN_CURVES = ("pretrain_curve_train", "pretrain_curve_heldout")
"""Pre-training histories (step = pre-training step) of the runs whose model measured them."""
ORDER = ("apdt", "apdt-pointer", "dt", "dt-pointer", "sac-lag", "td3-lag", "ipo", "hover-oldest",
         "fly-oldest", "paced-oldest", "random")
SUMMARIES = ("final_aoi", "final_violation_rate", "improved", "improvement", "improvement_low",
             "improvement_high", "convergence_episode", "eval_aoi", "eval_violation_rate", "eval_energy_kj",
             "run_wall_s", "pretrain_wall_s", "pretrain_loss", "pretrain_heldout_loss")


class ReportError(ValueError):
    """Nothing (or something inconsistent) to report; the message says what."""


@dataclass
class Run:
    run_id: str
    algorithm: str
    density: float
    seed: int
    config_hash: str
    git_sha: str
    summary: dict[str, float]
    curves: dict[str, np.ndarray]
    config: dict
    tags: dict[str, str]
    pretrain: dict[str, np.ndarray] = field(default_factory=dict)
    """The pre-training curves of the model the run deployed, (steps, 2) of (step, loss) by name."""


@dataclass
class Results:
    experiment: str
    runs: list[Run]
    duplicates: list[str] = field(default_factory=list)
    left_out: dict[str, int] = field(default_factory=dict)
    """Runs in the DB of rows the sweep file no longer lists: row -> count (kept there, not shown)."""

    def algorithms(self) -> list[str]:
        return list(dict.fromkeys(r.algorithm for r in self.runs))

    def densities(self) -> list[float]:
        return sorted({r.density for r in self.runs})

    def select(self, algorithm: str, density: float) -> list[Run]:
        return [r for r in self.runs if r.algorithm == algorithm and r.density == density]

    def by_seed(self, key: str, algorithm: str, density: float) -> dict[int, float]:
        """A run summary per seed (the pairing key: seed s of every method meets the same users)."""
        return {r.seed: r.summary.get(key, np.nan) for r in self.select(algorithm, density)}

    def summary(self, key: str, algorithm: str, density: float) -> np.ndarray:
        return np.array([r.summary.get(key, np.nan) for r in self.select(algorithm, density)], float)

    def final_mean(self, key: str, algorithm: str, density: float) -> float:
        """Mean of a per-episode metric over the runs' final windows (the last 10 % of episodes)."""
        from apdt.metrics import final_window

        runs = [r for r in self.select(algorithm, density) if len(r.curves.get(key, ()))]
        if not runs:  # a run logged before the key existed
            return float("nan")
        return float(np.mean([r.curves[key][-final_window(len(r.curves[key])):].mean() for r in runs]))

    def budget_kj(self) -> float:
        return float(self.runs[0].config["energy_budget_kj"])


def load(db: ResultsDB, experiment: str, rows: Sequence[str] | None = None) -> Results:
    """The newest FINISHED run of each (algorithm, density, seed) cell of `experiment`; with `rows` (the
    sweep file's algorithms), only theirs: a row dropped from the file is counted in `left_out`."""
    if not db.exists():
        raise ReportError(f"{db.uri}: no results DB (run `apdt reproduce` or `apdt sweep` first)")
    runs = db.runs(experiment)
    if not runs:
        raise ReportError(f"experiment {experiment!r}: no FINISHED runs in {db.uri}")
    out = []
    order = {name: i for i, name in enumerate(ORDER)}
    newest = newest_per_cell(runs)  # a cell re-run with another config supersedes the older run
    kept = {run.info.run_id for run in newest}
    duplicates = [run.info.run_id for run in runs if run.info.run_id not in kept  # a row not shown: nor
                  and (rows is None or run.data.tags["algorithm"] in rows)]  # its superseded runs
    left_out: dict[str, int] = {}
    for run in newest:
        tags, metrics = run.data.tags, run.data.metrics
        if rows is not None and tags["algorithm"] not in rows:
            left_out[tags["algorithm"]] = left_out.get(tags["algorithm"], 0) + 1
            continue
        key = tags["config_hash"]
        curves = {k: np.array([v for _, v in db.history(run.info.run_id, k)]) for k in CURVES}
        summary = {k: float(metrics[k]) for k in SUMMARIES if k in metrics}
        pretrain = {k: np.array(db.history(run.info.run_id, k), dtype=float).reshape(-1, 2)
                    for k in PRETRAIN_CURVES if k in metrics}
        out.append(Run(run.info.run_id, tags["algorithm"], float(tags["density"]), int(tags["seed"]), key,
                       tags.get("git_sha", "unknown"), summary, curves,
                       json.loads(run.data.params["config_full"]), dict(tags), pretrain))
    if not out:
        raise ReportError(f"experiment {experiment!r}: no FINISHED runs of its sweep file's rows "
                          f"({', '.join(rows or ())}) in {db.uri}")
    out.sort(key=lambda r: (order.get(r.algorithm, len(order)), r.algorithm, r.density, r.seed))
    return Results(experiment, out, duplicates, dict(sorted(left_out.items())))


def attention(db: ResultsDB, results: Results, density: float, scratch: Path
              ) -> tuple[np.ndarray, dict] | None:
    """The pooling weights of one APDT episode (the first seed's run at `density`), if any run has them."""
    from apdt.checkpoint import load_arrays

    for run in results.runs:
        if run.density != density:
            continue
        if "attention.npz" in db.artifact_names(results.experiment, run.run_id):
            path = db.download(run.run_id, "attention.npz", scratch / run.run_id, results.experiment)
            db.download(run.run_id, "attention.npz.json", scratch / run.run_id, results.experiment)
            arrays, meta = load_arrays(path)
            return arrays["weights"], {**meta, "run_id": run.run_id, "algorithm": run.algorithm,
                                       "seed": run.seed}
    return None


def dataset_episodes(db: ResultsDB, results: Results, density: float, scratch: Path) -> dict | None:
    """The training datasets' per-episode energy, AoI and behaviour (the `datasets.json` that runs
    reading the datasets keep at the Fig. 3 density), from the first run that has it; None if none."""
    for run in results.runs:
        if run.density == density and "datasets.json" in db.artifact_names(results.experiment, run.run_id):
            path = db.download(run.run_id, "datasets.json", scratch / run.run_id, results.experiment)
            return json.loads(Path(path).read_text())
    return None
