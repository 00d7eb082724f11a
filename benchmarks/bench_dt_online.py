"""DT's online phase: where its time goes, and the gain of taking the `td3-lag` row's recorded episodes
instead of running DT's own helper (the same episodes, so the same numbers: checked here and tested).

Measures, in one run and at the default sizes (the paper profile's), the seconds per online episode of
DT with its helper live, with the helper's episodes replayed from the row's recording, and without
fine-tuning, and prints the ratios. Usage: python benchmarks/bench_dt_online.py [--episodes 6]
"""

from __future__ import annotations

import argparse
import time

import torch

from apdt import registry
from apdt.datasets import record
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    args = parser.parse_args()
    torch.set_num_threads(1)
    target = Scenario.preset("binding", density=20.0)
    training = tuple(Scenario.preset("binding", num_users=n) for n in (11, 13, 15))
    td3 = registry.make("td3-lag", {"pretrain_episodes": 24}, scenario=target, seed=0)
    td3.pretrain(PretrainSetup(training, seed=0, log=lambda _: None))  # past the warm-up: it updates
    state = td3.state()

    def helper():
        fresh = registry.make("td3-lag", {"pretrain_episodes": 24}, scenario=target, seed=0)
        fresh.restore(*state)
        return fresh

    def dt(**config):
        agent = registry.make("dt", config or None, scenario=target, seed=0)
        agent.helper = helper()
        return agent

    def timed(agent) -> tuple[float, list[dict[str, float]]]:
        start = time.perf_counter()
        rows = run_episodes(target, agent, args.episodes, seed=0)
        return (time.perf_counter() - start) / args.episodes, rows

    live, live_rows = timed(dt())
    start = time.perf_counter()
    recorded, _ = record(helper(), target, args.episodes, seed=0)
    row_run = (time.perf_counter() - start) / args.episodes
    agent = dt()
    agent.replay = recorded
    replayed, replayed_rows = timed(agent)
    assert replayed_rows == live_rows, "replayed episodes changed DT's numbers"
    own, _ = timed(dt(finetune_steps=0))
    print(f"DT online at rho = 20, default sizes, one thread, {args.episodes} episodes (seconds per episode)")
    print(f"  helper live (the paper's protocol)         {live:6.3f}")
    print(f"  helper replayed from the td3-lag row's run {replayed:6.3f}   gain {live / replayed:.2f}x "
          "(same numbers: checked)")
    print(f"  no fine-tuning, no helper                  {own:6.3f}   (DT's own episode)")
    print(f"  the td3-lag row's own online episode        {row_run:6.3f}   (recorded, paid for by that row)")
    print(f"shares of a live DT episode: own {own / live:.0%}, helper {(live - replayed) / live:.0%}, "
          f"fine-tuning {(replayed - own) / live:.0%}")


if __name__ == "__main__":
    main()
