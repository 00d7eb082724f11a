"""Runs carried from one results DB to another: a sweep split over sessions or machines.

`export_runs` writes the newest FINISHED run of every (algorithm, density, seed) cell of an experiment to
one compressed archive (apdt/checkpoint.py: no pickle, a SHA-256 manifest): its tags, params, every
metric's history (steps, timestamps, values), the small artifacts the report reads, and the experiment's
stage clocks. `import_runs` writes them into another DB as FINISHED runs with the same tags, so that a
sweep run there skips their cells (same config hash) and the report reads them as its own. The numbers
are the other machine's: each run keeps its `machine` and `git_sha` tags, and provenance names both.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from apdt.checkpoint import load_arrays, save_arrays
from apdt.results import PROTOCOL, ResultsDB, add_stage_time, datasets_read, newest_per_cell, stage_times

CARRIED_ARTIFACTS = ("attention.npz", "attention.npz.json", "datasets.json")
"""The run artifacts the report reads (APDT's attention page, the data page); checkpoints stay behind."""
FORMAT = 1
"""Version of the archive's layout."""
IMPORTS_FILE = "imports.json"
"""`<results>/imports.json`: the records imported into the folder (SHA-256 -> experiment, runs, when), so
that a record's stage clocks are added once however often it is imported."""


class TransferError(ValueError):
    """A record that cannot be imported here; the message names the file and why."""


@dataclass(frozen=True)
class Record:
    """An exported record, read and checked whole (`read_record`)."""

    path: Path
    sha256: str
    experiment: str
    runs: list[dict[str, Any]]
    stage_times: dict[str, float]
    arrays: dict[str, np.ndarray]


def export_runs(db: ResultsDB, root: Path, experiment: str, path: Path,
                rows: list[str] | tuple[str, ...] | None = None) -> dict[str, Any]:
    """Write the experiment's runs (see the module docstring) to `path` (.npz) and its manifest; returns
    the manifest's metadata (experiment, protocols, runs, seeds, machines, git shas, dataset digests)."""
    runs = newest_per_cell(db.runs(experiment), rows)
    if not runs:
        raise TransferError(f"experiment {experiment!r}: no FINISHED runs in {db.uri}")
    arrays: dict[str, np.ndarray] = {}
    described = []
    carried_by = _where_the_report_reads(db, experiment, runs)
    with tempfile.TemporaryDirectory() as scratch:
        for i, run in enumerate(runs):
            run_id = run.info.run_id
            keys = sorted(run.data.metrics)
            for key in keys:  # logging order kept: MLflow's latest value is the last (step, timestamp)
                history = sorted((m.step, m.timestamp, m.value)
                                 for m in db.client.get_metric_history(run_id, key))
                steps = np.array([s for s, _, _ in history], np.int64)
                if not np.array_equal(steps, np.arange(len(steps))):  # else implied: 0, 1, ...
                    arrays[f"steps/{i}/{key}"] = steps
                arrays[f"timestamps/{i}/{key}"] = np.array([t for _, t, _ in history], np.int64)
                arrays[f"values/{i}/{key}"] = np.array([v for _, _, v in history], np.float64)
            carried = carried_by.get(run_id, [])
            for name in carried:
                file = db.download(run_id, name, Path(scratch) / run_id, experiment)
                arrays[f"artifact/{i}/{name}"] = np.frombuffer(file.read_bytes(), np.uint8)
            described.append({"name": run.info.run_name, "start_time": run.info.start_time,
                              "end_time": run.info.end_time, "tags": _user_tags(run.data.tags),
                              "params": dict(run.data.params), "metrics": keys, "artifacts": carried})
    tags = [r["tags"] for r in described]
    meta = {"format": FORMAT, "experiment": experiment, "runs": len(described),
            "protocols": sorted({t.get("protocol", "unknown") for t in tags}),
            "seeds": sorted({int(t["seed"]) for t in tags}),
            "machines": sorted({t.get("machine", "unknown") for t in tags}),
            "git_shas": sorted({t.get("git_sha", "unknown") for t in tags}),
            "dataset_sha256": sorted({datasets_read(t) for t in tags} - {None})}
    payload = {"format": FORMAT, "experiment": experiment, "runs": described,
               "stage_times": stage_times(root).get(experiment, {})}
    arrays["runs.json"] = np.frombuffer(json.dumps(payload, sort_keys=True).encode(), np.uint8)
    save_arrays(path, arrays, meta, compressed=True)
    return meta


def _where_the_report_reads(db: ResultsDB, experiment: str, runs: list) -> dict[str, list[str]]:
    """run id -> the CARRIED_ARTIFACTS the record keeps of it: those of each algorithm's lowest seed at the
    Fig. 3 density among the runs that have them, where the report reads them (its attention and data
    pages take the first such run in seed order); no other copy (APDT's attention episode is 45 kB a run)."""
    lowest: dict[tuple[str, str], tuple[int, str]] = {}  # (algorithm, artifact) -> (seed, run id)
    for run in runs:
        tags = run.data.tags
        if float(tags["density"]) != float(json.loads(run.data.params["config_full"])["fig3_density"]):
            continue
        for name in set(db.artifact_names(experiment, run.info.run_id)) & set(CARRIED_ARTIFACTS):
            key, candidate = (tags["algorithm"], name), (int(tags["seed"]), run.info.run_id)
            if key not in lowest or candidate < lowest[key]:
                lowest[key] = candidate
    carried: dict[str, list[str]] = {}
    for (_, name), (_, run_id) in sorted(lowest.items()):
        carried.setdefault(run_id, []).append(name)
    return carried


def _user_tags(tags: dict[str, str]) -> dict[str, str]:
    """The suite's tags, not MLflow's own (`mlflow.*`, which it sets itself on the new run)."""
    return {k: v for k, v in tags.items() if not k.startswith("mlflow.")}


def read_record(path: Path) -> Record:
    """The record at `path`, its hash checked and its content complete (every run with a config hash and
    each metric's three arrays of one length), of this code's protocol (another protocol's runs would never
    match this code's cells); a TransferError naming the file and what is wrong otherwise."""
    path = Path(path)
    try:
        arrays, _ = load_arrays(path)
        payload = json.loads(arrays.pop("runs.json").tobytes())
        sha256 = json.loads(Path(f"{path}.json").read_text())["sha256"]
    except (OSError, ValueError, KeyError) as error:
        raise TransferError(f"{path}: not a readable run record ({type(error).__name__}: {error})") from None
    if payload.get("format") != FORMAT:
        raise TransferError(f"{path}: record format {payload.get('format')!r}, this code reads {FORMAT}")
    protocols = sorted({r["tags"].get("protocol", "none") for r in payload["runs"]})
    if protocols != [PROTOCOL]:
        raise TransferError(f"{path}: runs of protocol {', '.join(protocols)}, this code is protocol "
                            f"{PROTOCOL}: a sweep here would not reuse them")
    for i, run in enumerate(payload["runs"]):
        lengths = [{len(arrays.get(f"{part}/{i}/{key}", ())) for part in ("timestamps", "values")}
                   | ({len(arrays[f"steps/{i}/{key}"])} if f"steps/{i}/{key}" in arrays else set())
                   for key in run["metrics"]]
        ragged = [n for n in lengths if len(n) != 1 or 0 in n]  # each metric: three arrays of one length
        missing = [n for n in run["artifacts"] if f"artifact/{i}/{n}" not in arrays]
        if "config_hash" not in run["tags"] or ragged or missing:
            raise TransferError(f"{path}: run {run.get('name')!r} is incomplete (config hash, metric "
                                "histories or artifacts missing)")
    return Record(path, sha256, payload["experiment"], payload["runs"], payload["stage_times"], arrays)


def _steps(record: Record, i: int, key: str) -> np.ndarray:
    """A metric's steps: as recorded, or 0, 1, ... where the record left them implied."""
    recorded = record.arrays.get(f"steps/{i}/{key}")
    return recorded if recorded is not None else np.arange(len(record.arrays[f"values/{i}/{key}"]))


def import_runs(db: ResultsDB, root: Path, record: Record, log: Callable[[str], None] = print
                ) -> tuple[int, int]:
    """Write the record's runs into `db` as FINISHED runs (tag `imported_from`); a cell whose run (same
    config hash) is FINISHED there already is skipped. A run that fails to be written is marked FAILED
    (never read; a later import writes it again). The record's stage clocks are added to the results
    folder's the first time the record is imported there (`imports.json`). Returns (imported, skipped)."""
    from mlflow.entities import Metric, Param

    todo = [(i, r) for i, r in enumerate(record.runs)
            if db.finished_run(record.experiment, r["tags"]["config_hash"]) is None]
    machines = sorted({r["tags"].get("machine", "unknown") for r in record.runs})
    origin = f"{record.path.name} sha256 {record.sha256[:16]} ({'; '.join(machines)})"
    client = db.client
    experiment_id = db.experiment_id(record.experiment) if todo else None
    with tempfile.TemporaryDirectory() as scratch:
        for n, (i, described) in enumerate(todo, 1):
            run_id = client.create_run(experiment_id, start_time=described["start_time"],
                                       tags={**described["tags"], "imported_from": origin},
                                       run_name=described["name"]).info.run_id
            try:
                params = [Param(k, v) for k, v in sorted(described["params"].items())]
                metrics = [Metric(key, float(value), int(stamp), int(step))
                           for key in described["metrics"]
                           for step, stamp, value in zip(_steps(record, i, key),
                                                         record.arrays[f"timestamps/{i}/{key}"],
                                                         record.arrays[f"values/{i}/{key}"], strict=True)]
                for start in range(0, len(params), 100):  # MLflow's caps per batch
                    client.log_batch(run_id, params=params[start:start + 100])
                for start in range(0, len(metrics), 1000):
                    client.log_batch(run_id, metrics=metrics[start:start + 1000])
                for name in described["artifacts"]:
                    file = Path(scratch) / run_id / name
                    file.parent.mkdir(parents=True, exist_ok=True)
                    file.write_bytes(record.arrays[f"artifact/{i}/{name}"].tobytes())
                    client.log_artifact(run_id, str(file))
            except BaseException:
                db.finish(run_id, "FAILED")
                raise
            client.set_terminated(run_id, "FINISHED", end_time=described["end_time"])
            if n % 50 == 0:
                log(f"imported {n}/{len(todo)} runs of {record.experiment!r}")
    imports_path = Path(root) / IMPORTS_FILE
    imports = json.loads(imports_path.read_text()) if imports_path.exists() else {}
    if record.sha256 not in imports:
        for stage, seconds in record.stage_times.items():
            add_stage_time(root, record.experiment, stage, seconds)
        imports[record.sha256] = {"file": record.path.name, "experiment": record.experiment,
                                  "runs": len(record.runs), "imported": time.strftime("%Y-%m-%d %H:%M:%S")}
        partial = imports_path.with_name(IMPORTS_FILE + ".tmp")
        partial.write_text(json.dumps(imports, indent=1, sort_keys=True))
        os.replace(partial, imports_path)
    return len(todo), len(record.runs) - len(todo)
