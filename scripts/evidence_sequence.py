"""Full-scale evidence for DT and APDT (issue 4): pre-train on the expert datasets of `apdt collect`
(fixed 11, 13, 15 users), deploy at rho = 20, and compare the last 20 online episodes with TD3-Lag
(pre-trained in the same scenarios), the heuristics and the lower bound on the same users.
Usage: python scripts/evidence_sequence.py --datasets RESULTS/datasets [--preset binding]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from apdt import registry
from apdt.datasets import Dataset
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario

ONLINE_EPISODES, LAST = 60, 20


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    last = rows[-LAST:]
    return {k: float(np.mean([r[k] for r in last])) for k in ("aoi", "violation", "energy_kj",
                                                                "lower_bound_aoi")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=Path, required=True)
    parser.add_argument("--preset", default="binding")
    parser.add_argument("--density", type=float, default=20.0)
    parser.add_argument("--algorithms", default="apdt,dt,td3-lag")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--attention", type=Path, help="export APDT's attention weights here")
    args = parser.parse_args()
    paths = {f"u{n}": args.datasets / f"{args.preset}-u{n}-s{args.seed}.npz" for n in (11, 13, 15)}
    train = tuple(Dataset.load(p).scenario() for p in paths.values())
    target = Scenario.preset(args.preset, density=args.density)
    results = {}
    for name in ("random", "hover-oldest", "fly-oldest"):
        algo = registry.make(name, scenario=target, seed=args.seed)
        results[name] = summary(run_episodes(target, algo, ONLINE_EPISODES, seed=args.seed + 1))
    for name in args.algorithms.split(","):
        start = time.perf_counter()
        algo = registry.make(name, scenario=target, seed=args.seed)
        pre = algo.pretrain(PretrainSetup(train, seed=args.seed, datasets=paths,
                                          log=lambda line: print(line, flush=True)
                                          if line.endswith("000") or "step" not in line else None))
        rows = run_episodes(target, algo, ONLINE_EPISODES, seed=args.seed + 1)
        results[name] = {**summary(rows), "wall_min": (time.perf_counter() - start) / 60,
                         "pre": ", ".join(f"{k} {v:.4g}" for k, v in pre.items() if "wall" not in k)}
        if name == "apdt" and args.attention is not None:
            print("attention:", algo.export_attention(args.attention))
        print(f"{name}: done in {results[name]['wall_min']:.1f} min", flush=True)
    bar = 0.7 * results["random"]["aoi"]
    print(f"\npreset={args.preset}, rho={args.density:g}, last {LAST} of {ONLINE_EPISODES} online episodes, "
          f"seed {args.seed}; bar = 0.7 x random = {bar:.2f}")
    print("| method | final AoI | vs random | AoI / lower bound | in budget | energy kJ | minutes |")
    print("|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['aoi']:.2f} | {r['aoi'] / results['random']['aoi'] - 1:+.0%} "
              f"| {r['aoi'] / r['lower_bound_aoi']:.2f} | {1 - r['violation']:.0%} | {r['energy_kj']:.2f} "
              f"| {r.get('wall_min', 0):.1f} |")
    for name, r in results.items():
        if "pre" in r:
            print(f"{name} pre-training: {r['pre']}")


if __name__ == "__main__":
    main()
