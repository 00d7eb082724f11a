"""Runs carried from one results DB to another: a sweep split over sessions or machines.

`export_runs` writes the newest FINISHED run of every (algorithm, density, seed) cell of an experiment to
one compressed archive (apdt/checkpoint.py: no pickle, a SHA-256 manifest): its tags, params, every
metric's history, the small artifacts the report reads, and the experiment's stage clocks.
`import_runs` writes them into another DB as FINISHED runs with the same tags, so that a sweep run there
skips their cells (same config hash) and the report reads them as its own. The numbers are the other
machine's: each run keeps its `machine` and `git_sha` tags, and provenance names both machines.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apdt.checkpoint import load_arrays, read_meta, save_arrays
from apdt.results import PROTOCOL, ResultsDB, add_stage_time, newest_per_cell, stage_times

CARRIED_ARTIFACTS = ("attention.npz", "attention.npz.json", "datasets.json")
"""The run artifacts the report reads (APDT's attention page, the data page); checkpoints stay behind."""
FORMAT = 1
"""Version of the archive's layout."""


class TransferError(ValueError):
    """A record that cannot be imported here; the message names the file and why."""


def export_runs(db: ResultsDB, root: Path, experiment: str, path: Path,
                rows: Sequence[str] | None = None) -> dict[str, Any]:
    """Write the experiment's runs (see the module docstring) to `path` (.npz) and its manifest; returns
    the manifest's metadata (experiment, protocol, runs, seeds, machines)."""
    runs = newest_per_cell(db.runs(experiment), rows)
    if not runs:
        raise TransferError(f"experiment {experiment!r}: no FINISHED runs in {db.uri}")
    arrays: dict[str, np.ndarray] = {}
    described = []
    with tempfile.TemporaryDirectory() as scratch:
        for i, run in enumerate(runs):
            run_id = run.info.run_id
            keys = sorted(run.data.metrics)
            for key in keys:
                history = sorted((m.step, m.timestamp, m.value)
                                 for m in db.client.get_metric_history(run_id, key))
                arrays[f"steps/{i}/{key}"] = np.array([s for s, _, _ in history], np.int64)
                arrays[f"values/{i}/{key}"] = np.array([v for _, _, v in history], np.float64)
            carried = [n for n in db.artifact_names(experiment, run_id) if n in CARRIED_ARTIFACTS]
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
            "git_shas": sorted({t.get("git_sha", "unknown") for t in tags})}
    payload = {"runs": described, "stage_times": stage_times(root).get(experiment, {})}
    arrays["runs.json"] = np.frombuffer(json.dumps(payload, sort_keys=True).encode(), np.uint8)
    save_arrays(path, arrays, meta, compressed=True)
    return meta


def _user_tags(tags: dict[str, str]) -> dict[str, str]:
    """The suite's tags, not MLflow's own (`mlflow.*`, which it sets itself on the new run)."""
    return {k: v for k, v in tags.items() if not k.startswith("mlflow.")}


def read_record(path: Path) -> tuple[dict[str, Any], dict[str, Any], dict[str, np.ndarray]]:
    """(manifest metadata, runs payload, arrays) of an exported record, its hash checked; refuses a record
    of another layout or protocol (its runs would never match this code's cells)."""
    path = Path(path)
    try:
        meta = read_meta(path)
        arrays, _ = load_arrays(path)
        payload = json.loads(arrays.pop("runs.json").tobytes())
    except (OSError, ValueError, KeyError) as error:
        raise TransferError(f"{path}: not a readable run record ({type(error).__name__}: {error})") from None
    if meta.get("format") != FORMAT:
        raise TransferError(f"{path}: record format {meta.get('format')!r}, this code reads {FORMAT}")
    if meta.get("protocols") != [PROTOCOL]:
        raise TransferError(f"{path}: runs of protocol {', '.join(meta.get('protocols', []))}, this code is "
                            f"protocol {PROTOCOL}: a sweep here would not reuse them")
    return meta, payload, arrays


def import_runs(db: ResultsDB, root: Path, path: Path, log: Callable[[str], None] = print
                ) -> tuple[int, int]:
    """Write the record's runs into `db` as FINISHED runs (tag `imported_from`); a cell whose run (same
    config hash) is FINISHED there already is skipped. The record's stage clocks are added to the
    results folder's when none of its runs was there before. Returns (imported, skipped)."""
    from mlflow.entities import Metric, Param

    meta, payload, arrays = read_record(path)
    experiment = meta["experiment"]
    todo = [(i, r) for i, r in enumerate(payload["runs"])
            if db.finished_run(experiment, r["tags"]["config_hash"]) is None]
    skipped = len(payload["runs"]) - len(todo)
    origin = f"{Path(path).name} ({', '.join(meta['machines'])})"
    client = db.client
    experiment_id = db.experiment_id(experiment)
    with tempfile.TemporaryDirectory() as scratch:
        for n, (i, described) in enumerate(todo, 1):
            run = client.create_run(experiment_id, start_time=described["start_time"],
                                    tags={**described["tags"], "imported_from": origin},
                                    run_name=described["name"])
            run_id = run.info.run_id
            params = [Param(k, v) for k, v in sorted(described["params"].items())]
            metrics = [Metric(key, float(value), described["start_time"], int(step))
                       for key in described["metrics"]
                       for step, value in zip(arrays[f"steps/{i}/{key}"], arrays[f"values/{i}/{key}"],
                                              strict=True)]
            for start in range(0, len(params), 100):  # MLflow's caps per batch
                client.log_batch(run_id, params=params[start:start + 100])
            for start in range(0, len(metrics), 1000):
                client.log_batch(run_id, metrics=metrics[start:start + 1000])
            for name in described["artifacts"]:
                file = Path(scratch) / run_id / name
                file.parent.mkdir(parents=True, exist_ok=True)
                file.write_bytes(arrays[f"artifact/{i}/{name}"].tobytes())
                client.log_artifact(run_id, str(file))
            client.set_terminated(run_id, "FINISHED", end_time=described["end_time"])
            if n % 50 == 0:
                log(f"imported {n}/{len(todo)} runs of {experiment!r}")
    if todo and not skipped:
        for stage, seconds in payload["stage_times"].items():
            add_stage_time(root, experiment, stage, seconds)
    elif todo:
        log(f"{path}: {skipped} of its runs were here already; its stage clocks are not added")
    return len(todo), skipped
