"""`apdt report --publish DIR`: what a reader needs and git can hold, from one experiment's report: the
claims and per-density tables (Markdown), the figures (PNG), `provenance.md` (the code, the machine,
the packages, the wall time per stage, the DB's run count), and the runs themselves (runs.csv, a line
each; runs.npz, whole). Runs of another protocol are refused: results
are published only for the protocol they were made with.
"""

from __future__ import annotations

import csv
import shutil
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path

from apdt.results import PROTOCOL, ResultsDB, machine, stage_times
from apdt.transfer import export_runs
from apdt.wording import count
from reports.build import build_report, dirty_line, left_out_line
from reports.data import ReportError, load

PUBLISHED = ("claims.md", "per_density.md", "online_effect.md", "pretraining.md", "controls.md",
             "model_controls.md", "fig3.png",
             "learning.png",
             "pretraining.png", "energy.png",
             "data.png", "frontier.png", "fig4.png", "attention.png")
RUNS_FILE = "runs.csv"
"""Every published run, a line each: what `scripts/rerun_cell.py` re-runs one cell against."""
RECORD_FILE = "runs.npz"
"""Every published run whole (apdt/transfer.py), with its manifest `runs.npz.json`: `apdt import` it to
rebuild the report elsewhere, or to continue a sweep published in part (`apdt sweep --seeds`)."""
RUN_COLUMNS = ("algorithm", "density", "seed", "git_sha", "config_hash", "sweep_file", "final_aoi",
               "eval_aoi", "run_id")


def write_runs(results, dest: Path) -> None:
    """runs.csv: each run's cell, the code it ran from, and its final and evaluation AoI (repr: exact)."""
    with open(dest / RUNS_FILE, "w", newline="") as handle:
        writer = csv.writer(handle, lineterminator="\n")
        writer.writerow(RUN_COLUMNS)
        for run in results.runs:
            writer.writerow([run.algorithm, f"{run.density:g}", run.seed, run.git_sha,
                             run.config_hash, run.tags.get("sweep_file", ""),
                             repr(float(run.summary["final_aoi"])),
                             repr(float(run.summary.get("eval_aoi", float("nan")))), run.run_id])


def machines_line(results) -> str:
    """Where the runs ran, from their `machine` tags: the same seed gives the same numbers on one machine
    only, so a sweep resumed on another machine says so here."""
    found = Counter(r.tags.get("machine", "") for r in results.runs)
    unrecorded = found.pop("", 0)
    if not found:
        return f"- machine: not recorded by the runs (made before the tag); published on {machine()}"
    if len(found) == 1 and not unrecorded:
        return f"- machine: {next(iter(found))}"
    parts = [f"{name} ({count(n, 'run')})" for name, n in sorted(found.items())]
    if unrecorded:
        parts.append(f"not recorded ({count(unrecorded, 'run')})")
    return ("- machines: " + "; ".join(parts) + " (the same seed gives the same numbers on one machine only: "
            "a cell re-runs to its number on its own machine)")


def claim_rows(dest: Path) -> list[dict[str, str]]:
    """The rows of a published folder's claims.md, by column name."""
    lines = (Path(dest) / "claims.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| id "))
    names = [cell.strip() for cell in header.strip().strip("|").split(" | ")]
    return [dict(zip(names, (cell.strip() for cell in line.strip().strip("|").split(" | ")), strict=True))
            for line in lines if line.startswith("| C")]


def readme_table(dest: Path) -> str:
    """The claims of a published folder as the README shows them (id, claim, claimed, value, CI,
    verdict), from its claims.md; a test holds the README to it."""
    out = ["| id | claim | claimed | value | 95 % CI | verdict |", "|---|---|---|---|---|---|"]
    for row in claim_rows(dest):
        out.append(f"| {row['id']} | {row['claim']} | {row['claimed']} | {row['value']} | "
                   f"[{row['low']}, {row['high']}] | {row['verdict']} |")
    return "\n".join(out) + "\n"


def code_line(results) -> str:
    """The commit(s) the runs came from. A sweep made in parts or resumed across commits names each commit
    with the seeds it made; they all follow one protocol (publish refuses others), and a commit that
    changes what a config computes raises the protocol (docs/protocol.md), so between them the same config
    gives the same numbers (a changed budget is a changed config: runs of their own)."""
    seeds_of: dict[str, set[int]] = {}
    for run in results.runs:
        seeds_of.setdefault(run.git_sha, set()).add(run.seed)
    if len(seeds_of) == 1:
        return f"- code: git {next(iter(seeds_of))}"
    parts = [f"{sha} (seeds {', '.join(map(str, sorted(seeds)))})" for sha, seeds in sorted(
        seeds_of.items(), key=lambda item: (min(item[1]), item[0]))]
    return (f"- code: git {'; '.join(parts)}: one protocol ({PROTOCOL}), which rises with every commit that "
            "changes what a config computes, so no commit between them changed a number of a run whose "
            "config stayed the same (a changed config, a budget, is a run of its own)")


def publish(root: Path, experiment: str, dest: Path, log: Callable[[str], None] = print,
            rows: Sequence[str] | None = None) -> Path:
    """Build the report (of `rows`, as `build_report`), then copy its publishable files and write
    provenance.md into `dest`."""
    results = load(ResultsDB.at(root), experiment, rows)
    protocols = sorted({r.tags.get("protocol", "none") for r in results.runs})
    if protocols != [PROTOCOL]:
        raise ReportError(f"{experiment}: runs of protocol {', '.join(protocols)}, not {PROTOCOL}: results "
                          "are published only for the protocol they follow; run the sweep again")
    build_report(root, experiment, log=log, results=results)
    source = Path(root).resolve() / "reports" / experiment
    dest.mkdir(parents=True, exist_ok=True)
    for name in PUBLISHED:
        (dest / name).unlink(missing_ok=True)
        if (source / name).is_file():
            shutil.copy2(source / name, dest / name)
    write_runs(results, dest)
    export_runs(ResultsDB.at(root), root, experiment, dest / RECORD_FILE, rows=rows)
    tags = results.runs[0].tags
    seeds = sorted({r.seed for r in results.runs})
    times = stage_times(root).get(experiment, {})
    lines = [f"# Provenance of `{experiment}`", "",
             f"- runs: {len(results.runs)} FINISHED in the DB (profile {tags.get('profile')}, preset "
             f"{tags.get('preset')}, sweep file {tags.get('sweep_file')}, protocol {PROTOCOL}), "
             f"{len(results.algorithms())} rows x {len(results.densities())} densities x "
             f"{count(len(seeds), 'seed')} ({', '.join(map(str, seeds))})",
             code_line(results) + "; uncommitted changes: " + dirty_line(results),
             *(f"- {line}" for line in left_out_line(results)),
             machines_line(results),
             "- packages: " + ", ".join(f"{k[8:]} {v}" for k, v in sorted(tags.items())
                                        if k.startswith("version.")),
             f"- tuned values: {tags.get('tuned', 'not recorded')}",
             "- wall time per stage: " + (", ".join(f"{stage} {seconds / 3600:.2f} h"
                                                    for stage, seconds in times.items())
                                          + f"; in all {sum(times.values()) / 3600:.2f} h"
                                          if times else "not recorded"),
             f"- record: {RECORD_FILE} holds these runs whole (tags, params, every metric's history); "
             f"`apdt import {RECORD_FILE}` rebuilds this report in another results folder, or continues the "
             "sweep there with the seeds it lacks (`apdt sweep FILE --seeds ...`, docs/harness.md)",
             "", "Files: " + ", ".join(n for n in (*PUBLISHED, RUNS_FILE, RECORD_FILE) if (dest / n).exists())
             + "."]
    (dest / "provenance.md").write_text("\n".join(lines) + "\n")
    log(f"published {experiment} to {dest}; its claims for the README:\n{readme_table(dest)}")
    return dest


if __name__ == "__main__":  # python -m reports.publish: the README's generated parts, from docs/results
    import argparse

    from reports import readme

    parser = argparse.ArgumentParser(prog="python -m reports.publish",
                                     description="Write the README's verdict table and sweep list and "
                                     "docs/results/summary.csv and summary.png from docs/results.")
    parser.parse_args()
    for written in readme.write(Path(__file__).resolve().parents[1]):
        print(f"wrote {written}")
