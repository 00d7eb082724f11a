"""Check what `apdt reproduce` left in a results folder: every grid cell FINISHED exactly once with every
episode logged once (a cell re-run under a changed config, e.g. with `apdt sweep --rows`, is read by its
newest run, as the report reads it; one config FINISHED twice is a fault), the tags of docs/protocol.md
§6, the report's files with every claim, and no stationary row (heuristic, `random`, frozen control) that
reads as learning (§5.3). Used by CI after the smoke profile. Usage: python scripts/check_results.py
RESULTS SWEEP [SEEDS] [--rows A,B] (SEEDS, e.g. 0,1, and ROWS: a part run with `apdt sweep --seeds` or
`--rows` in a folder of its own; exit 1 with the reasons, 2 on bad input).
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import Counter
from pathlib import Path

from apdt.results import RUN_TAGS, ResultsDB, datasets_read, newest_per_cell
from apdt_bench.cli import UsageError, only_rows, row_list
from reports.claims import FROZEN, LEARNED, TEXTS
from reports.data import load as load_results
from reports.learning import false_positives
from sweeps import pipeline
from sweeps.spec import parse, read_table, resolve


def problems(root: Path, sweep_name: str, seeds: tuple[int, ...] | None = None,
             rows: tuple[str, ...] | None = None) -> list[str]:
    """What is wrong with the folder's runs of the sweep (of `seeds` and `rows` only, for a part run with
    them)."""
    path = resolve(sweep_name)
    raw = read_table(path)  # read once: the sweep, and the part `apdt sweep --rows` makes of it
    sweep = parse(raw, str(path))
    db = ResultsDB.at(root)
    found: list[str] = []
    part = sweep
    if rows is not None:  # the cells `apdt sweep --rows` runs, chosen by the same code
        try:
            part = only_rows(sweep, raw, rows)[0]
        except UsageError as error:
            return [str(error)]
    every = db.runs(sweep.experiment)
    repeated = Counter(r.data.tags.get("config_hash") for r in every if r.data.tags.get("config_hash"))
    found += [f"config_hash {key}: FINISHED {n} times" for key, n in sorted(repeated.items()) if n > 1]
    runs = newest_per_cell(every)  # what the report reads; the older runs of a re-run cell are superseded
    found += stale(sweep, root, runs)
    found += [f"seed {s} is not one of the sweep's" for s in seeds or () if s not in sweep.seeds]
    expected = {f"{a}-rho{d:g}-s{s}" for a, d, s in part.cells() if seeds is None or s in seeds}
    names = [r.info.run_name for r in runs]
    if sorted(names) != sorted(expected):
        found.append(f"FINISHED runs {sorted(names)} != grid {sorted(expected)}")
    for run in runs:
        missing = [t for t in RUN_TAGS if t not in run.data.tags]
        if missing:
            found.append(f"{run.info.run_name}: tags missing {missing}")
        steps = [s for s, _ in db.history(run.info.run_id, "aoi")]
        if steps != list(range(sweep.online_episodes)):
            found.append(f"{run.info.run_name}: aoi logged at steps {steps}")
        keys = ("final_aoi", "final_violation_rate", "improved", "improvement", "convergence_episode",
                "run_wall_s")
        if sweep.eval_episodes:
            keys += ("eval_aoi", "eval_violation_rate", "eval_energy_kj")
        for key in keys:
            if key not in run.data.metrics:
                found.append(f"{run.info.run_name}: summary {key} missing")
        if "base_algorithm" not in run.data.tags:
            found.append(f"{run.info.run_name}: tag base_algorithm missing")
    found += fairness(sweep, runs)
    folder = root / "reports" / sweep.experiment
    for name in ("report.pdf", "claims.csv", "claims.md", "fig3.png", "fig4.png", "energy.png"):
        if not (folder / name).is_file() or (folder / name).stat().st_size == 0:
            found.append(f"{folder / name}: missing or empty")
    if (folder / "claims.csv").is_file():
        with open(folder / "claims.csv") as handle:
            ids = [row["id"] for row in csv.DictReader(handle)]
        c0 = [f"C0-{m}" for m in LEARNED if m in part.algorithms and m + FROZEN in part.algorithms]
        if ids != c0 + [c for c in TEXTS if c != "C0"]:
            found.append(f"claims.csv ids {ids}")
    results = load_results(db, sweep.experiment)
    found += [f"stationary row improves: {line}" for line in false_positives(results)]
    return found


def stale(sweep, root: Path, runs) -> list[str]:
    """The newest runs whose config is not the one the sweep file gives their cell now: e.g. a re-run of a
    row under a new budget (`apdt sweep --rows`) stopped part-way, which would leave the row's other cells
    on the old budget, and the report reading both."""
    paths = pipeline.data_paths(sweep, root)
    if not all(p.exists() for p in paths.values()):
        return []  # no datasets here to know the identities by (the grid check still reads the cells)
    digests = pipeline.dataset_digests(paths)
    cells = {pipeline.Cell(*cell) for cell in sweep.cells()}
    found = []
    for run in runs:
        tags = run.data.tags
        cell = pipeline.Cell(tags["algorithm"], float(tags["density"]), int(tags["seed"]))
        now = pipeline.run_identity(sweep, cell, root, digests)[0] if cell in cells else None
        if now is not None and tags.get("config_hash") != now:
            found.append(f"{run.info.run_name}: config_hash {tags.get('config_hash')} is not {now}, the one "
                         "the sweep file gives it now (a run of another config: run the row again)")
    return found


def fairness(sweep, runs) -> list[str]:
    """One budget for the DRL rows (equal `pretrain_episodes` params), and the expert's model is the
    `td3-lag` row's at the data seed (its `pretrained_sha256` tag is the datasets' `expert_sha256`), and a
    frozen control deploys its method's model (the same `pretrained_sha256` at each seed)."""
    found = []
    budgets = {r.data.params.get("config.pretrain_episodes") for r in runs
               if r.data.tags["base_algorithm"] in ("td3-lag", "sac-lag", "ipo")}
    if len(budgets) > 1:
        found.append(f"DRL rows' pretrain_episodes differ: {sorted(budgets)}")
    for run in runs:
        tags = run.data.tags
        if tags["algorithm"] == sweep.data.expert and tags["seed"] == str(sweep.data.seed) \
                and datasets_read(tags) is not None \
                and tags.get("pretrained_sha256") != tags.get("expert_sha256"):  # where data were collected
            found.append(f"{run.info.run_name}: pretrained_sha256 {tags.get('pretrained_sha256')} is not the "
                         f"datasets' expert_sha256 {tags.get('expert_sha256')}")
    datasets = {datasets_read(r.data.tags) for r in runs} - {None}
    if len(datasets) > 1:  # e.g. a part made on another machine collected other data
        found.append(f"the runs read {len(datasets)} sets of datasets: {', '.join(sorted(datasets))}")
    models = {(r.data.tags["algorithm"], r.data.tags["seed"]): r.data.tags.get("pretrained_sha256")
              for r in runs}
    for (algorithm, seed), sha in models.items():
        if algorithm.endswith(FROZEN) and models.get((algorithm[:-len(FROZEN)], seed), sha) != sha:
            found.append(f"{algorithm} seed {seed}: deploys another model than {algorithm[:-len(FROZEN)]}")
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="check_results.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("sweep")
    parser.add_argument("seeds", nargs="?", help="a part run with --seeds: e.g. 0,1")
    parser.add_argument("--rows", type=row_list, help="a part run with --rows: e.g. dt,dt-frozen")
    args = parser.parse_args(argv)
    try:
        seeds = tuple(int(s) for s in args.seeds.split(",")) if args.seeds else None
    except ValueError:
        print(f"check_results: SEEDS={args.seeds!r}: a comma-separated list of integers", file=sys.stderr)
        return 2
    found = problems(args.results.resolve(), args.sweep, seeds, args.rows)
    for line in found:
        print(f"check_results: {line}", file=sys.stderr)
    if not found:
        print(f"check_results: {args.sweep} in {args.results.resolve()}: every run FINISHED once, episodes "
              "complete, report OK")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
