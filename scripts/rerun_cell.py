"""Re-run one published cell from nothing, at the code it was published from, and compare its final AoI.

    python scripts/rerun_cell.py docs/results/paper --algorithm td3-lag [--density 20] [--seed 0]
                                 [--work DIR]

Reads the published folder's runs.csv for the cell's git sha, sweep file and final AoI; checks that
sha out into DIR/code (a detached git worktree of this repository); writes a sweep file that is the
published one cut down to that one cell (same budgets, data, tuned values and variants, experiment
`<experiment>-rerun`); runs it with that code into the empty results folder DIR/results (its own expert
data, pre-training and online run: nothing is taken from the published run); then prints both final
AoIs. Exit 0 when they agree to 1e-9 (relative), 1 when they differ, 2 on bad input. The same seed and
config give the same numbers on one machine; on another CPU they may differ in the last digits or more
(docs/harness.md). A sequence model needs its data and its pre-training first: `ablation-contested`'s
`apdt-no-prompt` took 21 min on 2 cores, beside a sweep (the `binding` expert data's cells are not timed);
TD3-Lag about a quarter of an hour. A cell whose row learns from no
dataset (a heuristic, a `-scratch` row) collects none at a commit that skips the data trial for such a
sweep (code from 5bb5eaf on): minutes; code published before that collects the expert data anyway.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

from apdt.registry import FRONTIER_KNOBS

REPO = Path(__file__).resolve().parents[1]
TOLERANCE = 1e-9


def fail(message: str) -> None:
    print(f"rerun_cell: {message}", file=sys.stderr)
    sys.exit(2)


def published_run(folder: Path, algorithm: str, density: float, seed: int) -> dict[str, str]:
    path = folder / "runs.csv"
    if not path.is_file():
        fail(f"{path}: missing (a folder published by `apdt report --publish` has it)")
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            if (row["algorithm"], float(row["density"]), int(row["seed"])) == (algorithm, density, seed):
                return row
    fail(f"{path}: no run of {algorithm} at rho = {density:g}, seed {seed}")
    raise AssertionError  # unreachable


def checkout(sha: str, code: Path) -> None:
    """A detached worktree of this repository at `sha` (kept if it is there already at that sha)."""
    if code.exists():
        head = subprocess.run(["git", "-C", str(code), "rev-parse", "HEAD"], capture_output=True,
                              text=True).stdout.strip()
        if head != sha:
            fail(f"{code}: a checkout of {head[:12] or 'nothing'}, not {sha[:12]}: give another --work")
        return
    done = subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(code), sha],
                          capture_output=True, text=True)
    if done.returncode != 0:
        fail(f"git worktree add {code} {sha[:12]}: {done.stderr.strip()}")


def one_cell_sweep(code: Path, sweep_file: str, algorithm: str, density: float, seed: int,
                   target: Path) -> str:
    """The published sweep file cut down to one cell; returns its experiment name."""
    source = code / "sweeps" / sweep_file
    if not source.is_file():
        fail(f"{source}: the published sweep file is not in that commit")
    raw = tomllib.loads(source.read_text())
    if algorithm not in raw["algorithms"]:
        fail(f"{algorithm}: not a row of {sweep_file}'s algorithms (frontier rows `<row>-c<t>`, "
             "`<row>-r<t>` come from their row and its targets: not supported here)")
    if density not in raw["densities"]:
        fail(f"rho = {density:g}: not a density of {sweep_file} ({raw['densities']})")
    for name, variant in raw.get("variants", {}).items():  # a variant restricted to other densities
        if "densities" in variant:
            if name == algorithm and density not in variant["densities"]:
                fail(f"{algorithm} runs only at rho in {variant['densities']} in {sweep_file}")
            variant["densities"] = [density]  # it runs only here now (a row of the cell or of nothing)
    # the cell's density is the cut sweep's only one, so it is its Fig. 3 density too: a pre-trained
    # model does not depend on it (its key leaves the target density out), the run's numbers neither
    raw.update(experiment=f"{raw['experiment']}-rerun", algorithms=[algorithm], densities=[density],
               seeds=[seed], fig3_density=density)
    for knob in FRONTIER_KNOBS:  # the cell is one row: no frontier rows beside it
        raw.pop(f"{knob}s", None)
    if raw.get("tuned"):
        raw["tuned"] = str((source.parent / raw["tuned"]).resolve())
    target.write_text(to_toml(raw))
    return raw["experiment"]


def to_toml(raw: dict) -> str:
    """The few TOML shapes a sweep file uses: scalars, lists, and tables of those (one level, or
    `[variants.NAME]` with an inline `config`)."""
    def value(v) -> str:
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return json.dumps(v)

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for name, table in raw.items():
        if not isinstance(table, dict):
            continue
        nested = {k: v for k, v in table.items() if isinstance(v, dict)}
        flat = {k: v for k, v in table.items() if not isinstance(v, dict)}
        if flat or not nested:
            lines += ["", f"[{name}]", *(f"{k} = {value(v)}" for k, v in flat.items())]
        for sub, inner in nested.items():
            lines += ["", f"[{name}.{json.dumps(sub)}]", *(f"{k} = {value(v)}" for k, v in inner.items())]
    return "\n".join(lines) + "\n"


def final_aoi(results: Path, experiment: str) -> float:
    from apdt.results import ResultsDB

    runs = ResultsDB.at(results).runs(experiment)
    if len(runs) != 1:
        raise SystemExit(f"rerun_cell: {len(runs)} FINISHED runs in {results}, expected 1")
    return float(runs[0].data.metrics["final_aoi"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("published", type=Path, help="a published folder, e.g. docs/results/paper")
    parser.add_argument("--algorithm", required=True)
    parser.add_argument("--density", type=float, default=20.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("rerun-cell"),
                        help="folder for the checkout and the results (default ./rerun-cell)")
    args = parser.parse_args(argv)
    row = published_run(args.published, args.algorithm, args.density, args.seed)
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    code = work / "code"
    checkout(row["git_sha"], code)
    sweep = work / "cell.toml"
    experiment = one_cell_sweep(code, row["sweep_file"], args.algorithm, args.density, args.seed, sweep)
    results = work / "results"
    env = {**os.environ, "PYTHONPATH": str(code)}
    print(f"re-running {args.algorithm} rho = {args.density:g} seed {args.seed} at {row['git_sha'][:12]} "
          f"into {results} ...", flush=True)
    done = subprocess.run([sys.executable, "-m", "apdt_bench.cli", "--results", str(results), "sweep",
                           str(sweep)], cwd=code, env=env)
    if done.returncode != 0:
        print(f"rerun_cell: the sweep exited {done.returncode}", file=sys.stderr)
        return 1
    published, measured = float(row["final_aoi"]), final_aoi(results, experiment)
    gap = abs(measured - published) / max(abs(published), 1e-12)
    print(f"{args.algorithm} rho = {args.density:g} seed {args.seed}: published final AoI {published!r}, "
          f"re-run {measured!r}, relative difference {gap:.2e}")
    return 0 if gap <= TOLERANCE else 1


if __name__ == "__main__":
    sys.exit(main())
