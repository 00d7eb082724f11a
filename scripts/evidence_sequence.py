"""Full-scale evidence for DT and APDT (issue 4): pre-train on the expert datasets of `apdt collect`
(fixed 11, 13, 15 users), deploy at rho = 20, and compare the last 20 online episodes with TD3-Lag
(pre-trained in the same scenarios), the heuristics and the oldest-first reference on the same users.
Usage: python scripts/evidence_sequence.py --datasets RESULTS/datasets [--preset binding]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from evidence_common import LAST, ONLINE_EPISODES, heuristics, print_table, summary

from apdt import registry
from apdt.datasets import Dataset
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", type=Path, required=True)
    parser.add_argument("--preset", default="binding")
    parser.add_argument("--density", type=float, default=20.0)
    parser.add_argument("--algorithms", default="apdt,dt,td3-lag")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--attention", type=Path, help="export APDT's attention weights here")
    parser.add_argument("--set", action="append", default=[], metavar="ALG.FIELD=JSON",
                        help="config override ALG.FIELD=JSON, e.g. dt.finetune_steps=0 (repeatable)")
    args = parser.parse_args()
    paths = {}
    for n in (11, 13, 15):
        found = sorted(args.datasets.glob(f"{args.preset}-u{n}-s{args.seed}-*.npz"))
        if len(found) != 1:
            raise SystemExit(f"{args.datasets}: need exactly one {args.preset}-u{n}-s{args.seed}-*.npz "
                             f"(apdt collect), found {[p.name for p in found]}")
        paths[f"u{n}"] = found[0]
    train = tuple(Dataset.load(p).scenario() for p in paths.values())
    target = Scenario.preset(args.preset, density=args.density)
    results = heuristics(target, args.seed)
    overrides: dict[str, dict] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        name, _, field = key.partition(".")
        overrides.setdefault(name, {})[field] = json.loads(value)
    models: dict[str, Path] = {}  # one pre-trained model per algorithm: DT's helper is the td3-lag row's
    summaries: dict[str, dict[str, float]] = {}
    scratch = Path(tempfile.mkdtemp(prefix="evidence-"))

    def pretrained(name: str):
        algo = registry.make(name, overrides.get(name), scenario=target, seed=args.seed)
        if name not in models:
            for base in algo.builds_on:
                if base not in models:
                    pretrained(base)
            summaries[name] = algo.pretrain(PretrainSetup(
                train, seed=args.seed, datasets=paths, models={b: models[b] for b in algo.builds_on},
                log=lambda line: print(line, flush=True)
                if line.endswith("000") or "step" not in line else None))
            models[name] = scratch / f"{name}.npz"
            algo.save(models[name])
        algo.load(models[name])  # the same state whether it was trained now or for another's helper
        return algo, summaries[name]

    for name in args.algorithms.split(","):
        start = time.perf_counter()
        algo, pre = pretrained(name)
        rows = run_episodes(target, algo, ONLINE_EPISODES, seed=args.seed + 1)
        results[name] = {**summary(rows), "wall_min": (time.perf_counter() - start) / 60,
                         "pre": ", ".join(f"{k} {v:.4g}" for k, v in pre.items() if "wall" not in k)}
        if name == "apdt" and args.attention is not None:
            print("attention:", algo.export_attention(args.attention))
        print(f"{name}: done in {results[name]['wall_min']:.1f} min", flush=True)
    print_table(f"preset={args.preset}, rho={args.density:g}, last {LAST} of {ONLINE_EPISODES} online "
                f"episodes, seed {args.seed}", results, "minutes", lambda r: f"{r.get('wall_min', 0):.1f}")
    for name, r in results.items():
        if "pre" in r:
            print(f"{name} pre-training: {r['pre']}")


if __name__ == "__main__":
    main()
