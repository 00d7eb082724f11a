"""Simulator throughput at rho = 25: the gymnasium env against the batched core at 1, 64, 1024 envs.

    python benchmarks/bench_env.py [--episodes-per-env N] [--preset P]

Every figure counts whole episodes, resets (population generation, the oldest-first reference and the
lower bound) included, with actions drawn before the clock starts. All rows are measured in this one
run, on one thread, and printed with their ratio to the single gymnasium env.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from apdt.env import BatchedUavAoi, UavAoiEnv  # noqa: E402
from apdt.scenario import Scenario  # noqa: E402


def time_single(scenario: Scenario, episodes: int) -> tuple[float, float]:
    env = UavAoiEnv(scenario, seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (episodes, scenario.horizon, 3))
    env.reset()
    env.step(actions[0, 0])  # compile and warm caches outside the clock
    start = time.perf_counter()
    for ep in range(episodes):
        env.reset()
        for a in actions[ep]:
            env.step(a)
    elapsed = time.perf_counter() - start
    return episodes * scenario.horizon / elapsed, 0.0


def time_batched(scenario: Scenario, num_envs: int, episodes: int) -> tuple[float, float]:
    env = BatchedUavAoi(scenario, num_envs, seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (scenario.horizon, num_envs, 3))
    env.reset()
    env.step(actions[0])
    reset_s = 0.0
    start = time.perf_counter()
    for _ in range(episodes):
        t0 = time.perf_counter()
        env.reset()
        reset_s += time.perf_counter() - t0
        for a in actions:
            env.step(a)
    elapsed = time.perf_counter() - start
    return episodes * num_envs * scenario.horizon / elapsed, reset_s / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--density", type=float, default=25.0)
    parser.add_argument("--steps", type=int, default=400_000,
                        help="env-steps per batched row (the single env runs a tenth)")
    args = parser.parse_args()
    scenario = Scenario.preset(args.preset, density=args.density)
    per_episode = scenario.horizon
    rows = [("UavAoiEnv (gymnasium)", 1, *time_single(scenario, max(1, args.steps // 10 // per_episode)))]
    for n in (1, 64, 1024):
        episodes = max(2, args.steps // (n * per_episode))
        rows.append((f"BatchedUavAoi x{n}", n, *time_batched(scenario, n, episodes)))
    base = rows[0][2]
    print(f"preset={args.preset} density={args.density:g} horizon={per_episode} (one thread)")
    print(f"{'simulator':<24}{'envs':>6}{'env-steps/s':>14}{'vs gym env':>12}{'in reset':>10}"
          f"{'steps only/s':>15}")
    for name, n, rate, reset_share in rows:
        print(f"{name:<24}{n:>6}{rate:>14,.0f}{rate / base:>11.1f}x{reset_share:>9.0%}"
              f"{rate / (1.0 - reset_share):>15,.0f}")
    print("'in reset' is the share spent generating the episode's users (Gauss-Markov mobility, arrivals,"
          " departures), the oldest-first reference and the lower bound; 'steps only' leaves it out.")


if __name__ == "__main__":
    main()
