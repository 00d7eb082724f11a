"""Search for a deployment in which learning online pays (docs/protocol.md §5.3) and print the table that
docs/model.md ships.

For each candidate deployment, every learned method of the sweep runs `--episodes` online episodes
from its pre-trained model (the sweep's cached one, trained if missing) beside its frozen control on the
same users, at each seed; the table gives final AoI (last 10 % of episodes) of both, the paired online
effect 1 - learning / frozen with its 95 % paired CI over seeds, and the share of runs that improve
(`apdt.metrics.improvement`). A candidate qualifies when the effect's CI lies above 0 for at least one
method at 5 seeds or more (C0 holds).

Candidates:
  rho20        the sweep's own target (the control: what the published sweeps measure)
  rho35        far from the training scenarios (11-15 users): rho = 35 (K_max = 40)
  contested    `contested` physics (90 Mb packets) after pre-training under the sweep's preset
  scratch      the DRL rows untrained (the paper's premise that DRL is retrained from scratch)
  short        the DRL rows pre-trained a tenth of the sweep's budget, DT and APDT a tenth of their steps

Usage: python scripts/calibrate_online.py --results RESULTS --sweep quick [--candidates rho20 rho35 ...]
       [--episodes 100] [--seeds 0 1 2 3 4] [--methods td3-lag sac-lag ipo dt apdt]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from apdt import registry
from apdt.metrics import final_aoi, improvement
from apdt.pretrained import ModelSpec
from apdt.pretrained import pretrained_model as cached_model
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from apdt.seeding import seed_everything
from reports.stats import paired_ci
from sweeps import pipeline
from sweeps.spec import load

CANDIDATES = ("rho20", "rho35", "contested", "scratch", "short")
SHORT = 0.1
"""The short pre-training candidate's share of the sweep's budgets."""


def target(sweep, candidate: str) -> Scenario:
    if candidate == "rho35":
        return sweep.scenario(35.0)
    if candidate == "contested":
        return Scenario.preset("contested", density=sweep.fig3_density)
    return sweep.scenario(sweep.fig3_density)


def short_spec(sweep, root: Path, method: str, seed: int) -> ModelSpec:
    """The sweep's model of (method, seed) with SHORT of its pre-training budget (and of its helper's)."""
    spec = pipeline.model_spec(sweep, method, seed, root)
    config, full = dict(spec.config), spec.full_config()
    for key in ("pretrain_episodes", "pretrain_steps"):
        if key in full:
            config[key] = max(1, int(full[key] * SHORT))
    return ModelSpec(spec.algorithm, config, seed, spec.training, spec.datasets,
                     {b: short_spec(sweep, root, b, seed).key for b in spec.builds_on})


def model(sweep, root: Path, method: str, seed: int, candidate: str) -> Path | None:
    """The pre-trained model the candidate deploys (None: start untrained). The short ones are cached
    under RESULTS/calibrate-online/, apart from the sweep's."""
    if candidate == "scratch":
        return None
    if candidate != "short":
        return pipeline.pretrained_model(sweep, method, seed, root, log=lambda _: None)[0]
    spec = short_spec(sweep, root, method, seed)
    helpers = {b: model(sweep, root, b, seed, candidate) for b in spec.builds_on}
    datasets = pipeline.data_paths(sweep, root) if spec.datasets else {}
    return cached_model(spec, root / "calibrate-online", sweep.scenario(sweep.fig3_density),
                        datasets=datasets, models=helpers, log=lambda _: None)[0]


def run(sweep, root: Path, method: str, seed: int, candidate: str, frozen: bool, episodes: int
        ) -> dict[str, float]:
    scenario = target(sweep, candidate)
    config = {**sweep.algorithm_config(method), "online_learning": not frozen}
    seed_everything(seed)
    algo = registry.make(method, config, scenario=scenario, seed=seed)
    path = model(sweep, root, method, seed, candidate)
    if path is not None:
        algo.load(path)
    algo.begin_online()
    rows = run_episodes(scenario, algo, episodes, seed=seed)
    aoi = np.array([r["aoi"] for r in rows])
    ratio = aoi / np.maximum([r["oldest_first_aoi"] for r in rows], 1e-9)
    return {"final_aoi": final_aoi(aoi), **improvement(ratio)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, required=True)
    parser.add_argument("--sweep", default="quick")
    parser.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=CANDIDATES)
    parser.add_argument("--methods", nargs="+", default=["td3-lag", "sac-lag", "ipo", "dt", "apdt"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    args = parser.parse_args()
    sweep, root = load(args.sweep), args.results.resolve()
    print(f"sweep {args.sweep}, {args.episodes} online episodes, seeds {args.seeds}, results {root}")
    print("| deployment | method | final AoI | frozen | online effect [95 % CI] | runs improving (frozen) |")
    print("|---|---|---|---|---|---|")
    for candidate in args.candidates:
        methods = [m for m in args.methods if candidate != "scratch" or registry.base_algorithm(m) in
                   ("td3-lag", "sac-lag", "ipo")]
        for method in methods:
            start = time.perf_counter()
            rows = {(frozen, s): run(sweep, root, method, s, candidate, frozen, args.episodes)
                    for frozen in (False, True) for s in args.seeds}
            strata = {(name, 0.0): {s: rows[(frozen, s)]["final_aoi"] for s in args.seeds}
                      for name, frozen in (("learn", False), ("frozen", True))}
            value, low, high, n = paired_ci(lambda x: 1.0 - x[("learn", 0.0)] / x[("frozen", 0.0)],
                                                   strata)
            share = [np.mean([rows[(f, s)]["improved"] for s in args.seeds]) for f in (False, True)]
            mean = [np.mean([rows[(f, s)]["final_aoi"] for s in args.seeds]) for f in (False, True)]
            verdict = " **C0 holds**" if low > 0 and n >= 5 else ""
            print(f"| {candidate} | {method} | {mean[0]:.2f} | {mean[1]:.2f} | {value:+.3f} [{low:+.3f}, "
                  f"{high:+.3f}]{verdict} | {share[0]:.0%} ({share[1]:.0%}) |", flush=True)
            print(f"  ({candidate} {method}: {time.perf_counter() - start:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
