"""The one episode loop every algorithm runs through, producing the docs/protocol.md §5.1 metrics."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from apdt.env import BatchedUavAoi
from apdt.metrics import episode_metrics
from apdt.registry import Algorithm, Transition
from apdt.scenario import Scenario
from apdt.seeding import derive_seed


def rollout(env: BatchedUavAoi, algo: Algorithm, seed: int | None = None) -> list[dict[str, float]]:
    """One episode in every env of the batch; returns one metrics row per env."""
    obs = env.reset(seed)
    algo.begin_episode(obs)
    horizon, n = env.scenario.horizon, env.num_envs
    # (env, slot): each env's episode is one contiguous row, so its sums do not depend on the batch size
    trace = {k: np.zeros((n, horizon)) for k in ("mean_aoi", "energy_j", "served", "num_users",
                                                 "oldest_first_aoi", "lower_bound_aoi", "target",
                                                 "target_oldest")}
    for t in range(horizon):
        action = algo.act(obs)
        next_obs, reward, cost, truncated, info = env.step(action)
        for key, per_env in trace.items():
            per_env[:, t] = info[key]
        algo.observe(Transition(obs, action, reward, cost, next_obs, truncated, info))
        obs = next_obs
    extras = algo.end_episode()
    rows = episode_metrics(trace["mean_aoi"], trace["energy_j"], trace["served"],
                           trace["num_users"], trace["oldest_first_aoi"],
                           env.scenario.energy_budget_j, trace["target"], trace["target_oldest"],
                           trace["lower_bound_aoi"])
    for row, episode_seed in zip(rows, env.episode_seeds, strict=False):
        row.update(extras)
        row["env_seed"] = int(episode_seed)
    return rows


def run_episodes(scenario: Scenario, algo: Algorithm, episodes: int, seed: int, num_envs: int = 1,
                 role: str = "env:target",
                 on_episode: Callable[[int, dict[str, float]], None] | None = None,
                 first_episode: int = 0) -> list[dict[str, float]]:
    """Episodes first_episode .. episodes - 1 in `scenario`; episode j meets the users of env seed
    base + j, where base = derive_seed(seed, role), whatever the algorithm (paired comparisons), so a run
    resumed at `first_episode` meets the users it would have met."""
    if episodes < 1 or not 0 <= first_episode <= episodes:
        raise ValueError(f"episodes={episodes!r}, first_episode={first_episode!r}: "
                         "need episodes >= 1 and 0 <= first_episode <= episodes")
    todo = episodes - first_episode
    env = BatchedUavAoi(scenario, num_envs=max(1, min(num_envs, todo)),
                        seed=derive_seed(seed, role) + first_episode)
    rows: list[dict[str, float]] = []
    while len(rows) < todo:
        for row in rollout(env, algo):
            if len(rows) < todo:
                if on_episode is not None:
                    on_episode(first_episode + len(rows), row)
                rows.append(row)
    return rows
