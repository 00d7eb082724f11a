"""Wall time of a profile, measured or estimated from a measured one.

Reads the trial times Ray Tune recorded for a finished sweep
(`<results>/ray/<experiment>-<stage>/*/result.json`, `time_total_s` per trial), prints them per stage,
and scales them to another sweep file: online runs by the number of episodes (and DT's fine-tuning
steps), pre-training by the budget fields (`pretrain_episodes`, `pretrain_steps`, the larger ratio), the
expert data trial (the expert's pre-training at the data seed, then the collection) by the larger of its
training and collection ratios; densities between the measured ones are interpolated. The expert's own
(algorithm, data seed) model is the data trial's, not trained again. The total assumes every core busy.
Usage: python benchmarks/estimate_profile.py RESULTS [--sweep quick] [--to paper] [--cores 2]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from apdt import registry
from sweeps.spec import Sweep, load

BUDGETS = ("pretrain_episodes", "pretrain_steps")


def trial_times(root: Path, experiment: str) -> dict[str, list[tuple[dict, float]]]:
    """stage -> [(cell, seconds)] from Tune's result files."""
    out: dict[str, list[tuple[dict, float]]] = defaultdict(list)
    for stage in ("prepare", "pretrain", "online", "online-after"):
        for result in sorted((root / "ray" / f"{experiment}-{stage}").glob("*/result.json")):
            lines = [json.loads(line) for line in result.read_text().splitlines() if line.strip()]
            if lines and lines[-1].get("done"):
                out[stage].append((lines[-1]["config"]["cell"], float(lines[-1]["time_total_s"])))
    return out


def resolved(sweep: Sweep, name: str) -> dict:
    """The algorithm's full config in `sweep`."""
    cls = registry.algorithm_class(name)
    return vars(registry.build_config(cls, sweep.algorithm_config(name) or None))


def ratio(source: Sweep, target: Sweep, name: str, fields=BUDGETS) -> float:
    a, b = resolved(source, name), resolved(target, name)
    ratios = [b[f] / a[f] for f in fields if f in a and a[f]]
    return max(ratios, default=1.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--sweep", default="quick", help="the measured sweep file")
    parser.add_argument("--to", default="paper", help="the sweep file to estimate")
    parser.add_argument("--cores", type=int, default=2)
    args = parser.parse_args()
    source, target = load(args.sweep), load(args.to)
    times = trial_times(args.results.resolve(), source.experiment)
    print(f"measured trial times of {source.experiment!r} (seconds, one core each)")
    per_alg: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    pre: dict[str, list[float]] = defaultdict(list)
    data: list[float] = []
    for stage, rows in times.items():
        for cell, seconds in rows:
            if "data" in cell:
                data.append(seconds)
            elif "density" in cell:
                per_alg[cell["algorithm"]][float(cell["density"])].append(seconds)
            else:
                pre[cell["algorithm"]].append(seconds)
        print(f"  {stage:<9} {len(rows):>3} trials, {sum(s for _, s in rows):8.0f} s")
    total_measured = sum(s for rows in times.values() for _, s in rows)
    print(f"  all       {total_measured:8.0f} core-s = {total_measured / args.cores / 60:.1f} min on "
          f"{args.cores} cores if every core is busy")

    d = target.data
    same_expert = d.expert == source.data.expert
    expert_ratio = max(d.expert_steps / source.data.expert_steps * len(d.users) / len(source.data.users),
                       ratio(source, target, d.expert) if same_expert else 1.0)
    estimate = {"expert data": np.mean(data) * expert_ratio if data else 0.0}
    for name in registry.with_helpers(target.algorithms):
        budget = ratio(source, target, name)
        trained = len([s for s in target.seeds if (name, s) != (d.expert, d.seed)])
        estimate[f"pre-training {name}"] = (np.mean(pre[name]) * budget * trained
                                            if pre.get(name) else 0.0)
        measured = per_alg.get(name)
        if not measured:
            continue
        xs = sorted(measured)
        per_run = [np.mean(measured[x]) for x in xs]
        online = ratio(source, target, name, ("finetune_steps", "online_finetune_steps"))
        scale = target.online_episodes / source.online_episodes * max(online, 1.0)
        runs = [np.interp(rho, xs, per_run) * scale for rho in target.densities]
        estimate[f"online {name}"] = sum(runs) * len(target.seeds)
    total = sum(estimate.values())
    print(f"\nestimate for {target.experiment!r} ({len(target.algorithms)} methods x {len(target.densities)} "
          f"densities x {len(target.seeds)} seeds, {target.online_episodes} online episodes)")
    for key, seconds in estimate.items():
        print(f"  {key:<26} {seconds / 3600:7.2f} core-h")
    print(f"  total                      {total / 3600:7.2f} core-h = {total / args.cores / 3600:.1f} h on "
          f"{args.cores} cores")


if __name__ == "__main__":
    main()
