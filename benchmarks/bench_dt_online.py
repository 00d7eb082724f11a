"""DT's online phase: where its time goes, and the gain of taking the `td3-lag` row's recorded episodes
instead of running DT's own helper (the same episodes, so the same numbers: checked here and tested).

Measures, in one run and at the default sizes (the paper profile's), the seconds per online episode of
DT with its helper live, with the helper's episodes replayed from the row's recording, and without
fine-tuning, and prints the ratios; then DT's fine-tuning steps seed by seed against 5 seeds stacked
into one model (the seed-batching lever, a prototype here).
Usage: python benchmarks/bench_dt_online.py [--episodes 6]
"""

from __future__ import annotations

import argparse
import copy
import time

import torch

from apdt import registry
from apdt.datasets import Dataset, record
from apdt.decision import action_mse
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from apdt.windows import Window, sample_windows


def stacked_finetune_gain(pool: Dataset, target: Scenario, seeds: int = 5, steps: int = 20
                          ) -> tuple[float, float]:
    """(ms per seed-step) of DT's fine-tuning steps run seed by seed, and with `seeds` models stacked
    into one (`torch.func`: vmap over the stacked parameters, one AdamW over them, no clipping, so
    it does less than the real step): what batching the seeds of a (dt, density) would gain. Without
    dropout, as the measured budgets train DT (`sweeps/budgets/paper.toml`)."""
    agents = [registry.make("dt", {"dropout": 0.0}, scenario=target, seed=s) for s in range(seeds)]
    for agent in agents:
        agent.finetune(pool, 2)
    start = time.perf_counter()
    for agent in agents:
        agent.finetune(pool, steps)
    separate = (time.perf_counter() - start) / (steps * seeds)
    params, buffers = torch.func.stack_module_state([a.model.train() for a in agents])
    shell = copy.deepcopy(agents[0].model).to("meta")
    names = list(Window.__dataclass_fields__)

    def loss(p, b, *fields):  # the real step's loss, on one seed's parameters
        window = Window(**dict(zip(names, fields, strict=True)))
        return action_mse(torch.func.functional_call(shell, (p, b), (window, None)).actions, window)
    gradients = torch.func.vmap(torch.func.grad(loss), in_dims=(0, 0) + (0,) * len(names),
                                randomness="different")
    optimizer = torch.optim.AdamW(list(params.values()), lr=1e-4, foreach=True)

    def step():
        batches = [sample_windows(pool, a.rng, a.config.batch_size, a.config.context, target) for a in agents]
        grads = gradients(params, buffers, *(torch.stack([getattr(b, n) for b in batches]) for n in names))
        for key, value in params.items():
            value.grad = grads[key]
        optimizer.step()
    step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return 1e3 * separate, 1e3 * (time.perf_counter() - start) / (steps * seeds)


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
    separate, stacked = stacked_finetune_gain(Dataset.concat(recorded), target)
    print(f"fine-tuning, ms per seed and step: seed by seed {separate:.1f}, 5 seeds stacked "
          f"(torch.func.vmap) {stacked:.1f}: gain {separate / stacked:.2f}x")


if __name__ == "__main__":
    main()
