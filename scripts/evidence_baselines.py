"""Full-scale evidence for the learned baselines (issue 3): pre-train with the default budgets in the
training scenarios (fixed 11, 13, 15 users) of a preset, then run the online phase (learning on) on
fixed 13 users, and compare the last 20 episodes with the heuristics and the oldest-first reference on
the same users.
Usage: python scripts/evidence_baselines.py --preset binding [--algorithms td3-lag,sac-lag,ipo]
"""

from __future__ import annotations

import argparse
import time

from evidence_common import LAST, ONLINE_EPISODES, heuristics, print_table, summary

from apdt import registry
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="binding")
    parser.add_argument("--algorithms", default="td3-lag,sac-lag,ipo")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    train = tuple(Scenario.preset(args.preset, num_users=n) for n in (11, 13, 15))
    target = Scenario.preset(args.preset, num_users=13)
    results = heuristics(target, args.seed)
    for name in args.algorithms.split(","):
        start = time.perf_counter()
        algo = registry.make(name, scenario=target, seed=args.seed)
        pre = algo.pretrain(PretrainSetup(train, seed=args.seed, log=lambda line: None))
        rows = run_episodes(target, algo, ONLINE_EPISODES, seed=args.seed + 1)
        results[name] = {**summary(rows), "pretrain_episodes": pre["pretrain_episodes"],
                         "converged": pre["pretrain_converged"], "lambda": rows[-1]["lambda"],
                         "wall_min": (time.perf_counter() - start) / 60}
        print(f"{name}: done in {results[name]['wall_min']:.1f} min", flush=True)
    print_table(f"preset={args.preset}, fixed 13 users, last {LAST} of {ONLINE_EPISODES} online episodes "
                f"(learning on), seed {args.seed}", results, "pre-training",
                lambda r: f"{r['pretrain_episodes']:.0f} ep, converged {bool(r['converged'])}, "
                          f"{r['wall_min']:.1f} min" if "wall_min" in r else "-")


if __name__ == "__main__":
    main()
