"""Expert datasets (docs/protocol.md §5): trajectories of a trained policy, in-budget episodes only,
stored as a numpy archive without pickle and a SHA-256 manifest, with K-step prompt segments drawn from them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from apdt.checkpoint import load_arrays, save_arrays
from apdt.env.actions import snap_user_component
from apdt.registry import Algorithm, Observation, Transition
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from apdt.seeding import derive_seed

PROMPT_LEN = 5
"""K of the prompts (docs/protocol.md §4: K = 5)."""


@dataclass
class Dataset:
    """Episodes on axis 0, slots on axis 1; raw physical units as the env returns them."""

    uav: np.ndarray        # (N, T, 2) float32, metres
    users: np.ndarray      # (N, T, K_max, 3) float32, (x, y, AoI) of present users, zero rows after them
    mask: np.ndarray       # (N, T, K_max) bool
    actions: np.ndarray    # (N, T, 3) float32 in [-1, 1], the user component at its bin centre
    rewards: np.ndarray    # (N, T) float32, -mean AoI
    costs: np.ndarray      # (N, T) float32, J
    prompts: np.ndarray    # (P, 2) int64: (episode, first slot) of K-step segments
    meta: dict[str, Any]

    ARRAYS = ("uav", "users", "mask", "actions", "rewards", "costs", "prompts")

    @property
    def num_episodes(self) -> int:
        return len(self.rewards)

    @classmethod
    def concat(cls, parts: list[Dataset], prompts: np.ndarray | None = None) -> Dataset:
        """The episodes of `parts` in order (for sampling windows; no metadata)."""
        arrays = {k: np.concatenate([getattr(d, k) for d in parts]) for k in cls.ARRAYS if k != "prompts"}
        return cls(**arrays, prompts=np.zeros((0, 2), np.int64) if prompts is None else prompts, meta={})

    def episodes(self, index: np.ndarray) -> Dataset:
        """The episodes at `index` (sorted), with the prompts that fall in them renumbered (where none
        does, one prompt at the first slot of each kept episode) and the metadata, its per-episode
        columns (`episode_*`) cut to them, its totals left as they were: a holdout's two parts, or one
        behaviour of a mixture."""
        index = np.asarray(index, dtype=np.int64)
        new = np.full(self.num_episodes, -1, np.int64)
        new[index] = np.arange(len(index))
        kept = self.prompts[new[self.prompts[:, 0]] >= 0] if len(self.prompts) else self.prompts
        prompts = np.stack([new[kept[:, 0]], kept[:, 1]], axis=1) if len(kept) else \
            np.stack([np.arange(len(index)), np.zeros(len(index), np.int64)], axis=1)
        meta = {k: [v[i] for i in index] if k.startswith("episode_") and isinstance(v, list)
                    and len(v) == self.num_episodes else v for k, v in self.meta.items()}
        return Dataset(**{k: getattr(self, k)[index] for k in self.ARRAYS if k != "prompts"},
                       prompts=prompts.astype(np.int64), meta=meta)

    def split(self) -> list[Dataset]:
        """One Dataset per episode (no prompts, no metadata)."""
        empty = np.zeros((0, 2), np.int64)
        return [Dataset(**{k: getattr(self, k)[j:j + 1] for k in self.ARRAYS if k != "prompts"},
                        prompts=empty, meta={}) for j in range(self.num_episodes)]

    def scenario(self) -> Scenario:
        """The scenario the episodes were collected in."""
        fields = dict(self.meta["scenario"])
        fields["uav_start_m"] = tuple(fields["uav_start_m"])
        return Scenario(**fields)

    def returns_to_go(self) -> np.ndarray:
        """R-hat per slot: the sum of the remaining rewards (computed once)."""
        if "_rtg" not in self.__dict__:
            self._rtg = np.flip(np.cumsum(np.flip(self.rewards, 1), 1), 1)
        return self._rtg

    def costs_to_go(self) -> np.ndarray:
        """C-hat per slot: the energy still to be spent (computed once)."""
        if "_ctg" not in self.__dict__:
            self._ctg = np.flip(np.cumsum(np.flip(self.costs, 1), 1), 1)
        return self._ctg

    def save(self, path: str | Path) -> str:
        return save_arrays(path, {k: getattr(self, k) for k in self.ARRAYS}, self.meta)

    @classmethod
    def load(cls, path: str | Path, expected_sha256: str | None = None) -> Dataset:
        """Refuses a missing file or one whose SHA-256 differs (from its manifest or `expected_sha256`)."""
        arrays, meta = load_arrays(path, expected_sha256)
        return cls(**{k: arrays[k] for k in cls.ARRAYS}, meta=meta)


class _Recorder(Algorithm):
    """Wraps a policy: adds Gaussian action noise and records every slot of every env."""

    name = "recorder"

    def __init__(self, policy: Algorithm, scenario: Scenario, noise_std: float, seed: int) -> None:
        super().__init__(None, scenario, seed)
        self.policy, self.noise_std = policy, noise_std
        self.rng = np.random.default_rng(derive_seed(seed, "expert:noise"))
        self.episodes: list[dict[str, np.ndarray]] = []
        self._slots: list[dict[str, np.ndarray]] = []

    def begin_episode(self, obs: Observation) -> None:
        self.policy.begin_episode(obs)
        self._slots = []

    def act(self, obs: Observation) -> np.ndarray:
        action = self.policy.act(obs)
        if self.noise_std == 0.0:  # the policy's own actions, untouched
            return action
        return np.clip(action + self.rng.normal(0.0, self.noise_std, action.shape), -1.0, 1.0)

    def observe(self, transition: Transition) -> None:
        self.policy.observe(transition)
        obs, info = transition.obs, transition.info
        action = np.array(transition.action, float)
        action[:, 2] = snap_user_component(action[:, 2], obs["mask"].sum(axis=1))  # the chosen row's centre
        self._slots.append({"uav": obs["uav"], "users": obs["users"], "mask": obs["mask"],
                            "actions": action, "rewards": transition.reward, "costs": info["cost"]})

    def end_episode(self) -> dict[str, float]:
        stacked = {k: np.stack([s[k] for s in self._slots], axis=1) for k in self._slots[0]}
        num_envs = len(stacked["rewards"])
        self.episodes.extend({k: v[e] for k, v in stacked.items()} for e in range(num_envs))
        return self.policy.end_episode()


def _dataset(episodes: list[dict[str, np.ndarray]], prompts: np.ndarray | None = None,
             meta: dict[str, Any] | None = None) -> Dataset:
    """Recorded episodes stacked on axis 0, in the file's dtypes."""
    arrays = {k: np.stack([ep[k] for ep in episodes]) for k in episodes[0]}
    return Dataset(uav=arrays["uav"].astype(np.float32), users=arrays["users"].astype(np.float32),
                   mask=arrays["mask"].astype(bool), actions=arrays["actions"].astype(np.float32),
                   rewards=arrays["rewards"].astype(np.float32), costs=arrays["costs"].astype(np.float32),
                   prompts=np.zeros((0, 2), np.int64) if prompts is None else prompts.astype(np.int64),
                   meta=meta or {})


def recorder(policy: Algorithm, scenario: Scenario, seed: int) -> Algorithm:
    """`policy` as it is (its own actions, learning as it is), every slot recorded: play it through
    `run_episodes`, then `recorded(...)` gives the episodes."""
    return _Recorder(policy, scenario, 0.0, seed)


def recorded(wrapper: Algorithm) -> list[Dataset]:
    """The episodes a `recorder` played, each as a one-episode Dataset."""
    return [_dataset([episode]) for episode in wrapper.episodes]


def record(policy: Algorithm, scenario: Scenario, episodes: int, seed: int, role: str = "env:target",
           first_episode: int = 0) -> tuple[list[Dataset], list[dict[str, float]]]:
    """Episodes first_episode .. episodes - 1 of `policy` exactly as `run_episodes` plays them (one env),
    each as a one-episode Dataset, and their metric rows."""
    wrapper = recorder(policy, scenario, seed)
    rows = run_episodes(scenario, wrapper, episodes, seed=seed, role=role, first_episode=first_episode)
    return recorded(wrapper), rows


def collect(policy: Algorithm, scenario: Scenario, steps: int, seed: int, noise_std: float = 0.05,
            num_envs: int = 16, prompts: int = 1000, in_budget_only: bool = True,
            role: str = "env:expert", first_episode: int = 0) -> Dataset:
    """Run `policy` with noise for `steps` slots; keep the in-budget episodes (or all of them). The
    episodes meet the users of `role`'s episodes first_episode, first_episode + 1, ... (`run_episodes`)."""
    if steps < scenario.horizon:
        raise ValueError(f"expert_steps={steps}: must be at least one episode ({scenario.horizon} slots)")
    episodes = steps // scenario.horizon
    recorder = _Recorder(policy, scenario, noise_std, seed)
    rows = run_episodes(scenario, recorder, first_episode + episodes, seed=seed, num_envs=num_envs,
                        role=role, first_episode=first_episode)
    keep = [j for j, r in enumerate(rows) if not (in_budget_only and r["violation"])]
    kept = [recorder.episodes[j] for j in keep]
    meta = {"scenario": scenario.to_dict(), "scenario_hash": scenario.config_hash(),
            "policy": policy.name, "seed": seed, "noise_std": noise_std,
            "collected_episodes": episodes, "kept_episodes": len(kept),
            "kept_fraction": len(kept) / episodes,
            "mean_aoi_kept": float(np.mean([rows[j]["aoi"] for j in keep])) if keep else float("nan"),
            "prompt_len": PROMPT_LEN, **episode_columns([rows[j] for j in keep], policy.name)}
    if not kept:
        raise RuntimeError(f"no episode of {policy.name} stayed within the budget; nothing to keep")
    return _dataset(kept, _prompt_rows(len(kept), scenario, seed, prompts), meta)


def episode_columns(rows: list[dict[str, float]], policy: str) -> dict[str, list]:
    """Each kept episode's energy, AoI and behaviour, for the manifest (the report's energy histogram)."""
    return {"episode_energy_kj": [round(r["energy_kj"], 4) for r in rows],
            "episode_aoi": [round(r["aoi"], 4) for r in rows], "episode_policy": [policy] * len(rows)}


def _prompt_rows(episodes: int, scenario: Scenario, seed: int, prompts: int) -> np.ndarray:
    """(episode, first slot) of `prompts` K-step segments drawn uniformly from the kept episodes."""
    draw = np.random.default_rng(derive_seed(seed, "expert:prompts"))
    starts = draw.integers(0, scenario.horizon - PROMPT_LEN + 1, size=prompts)
    return np.stack([draw.integers(0, episodes, size=prompts), starts], axis=1)


def collect_mixture(policies: dict[str, Algorithm], scenario: Scenario, steps: int, seed: int,
                    noise_std: float = 0.05, num_envs: int = 16, prompts: int = 1000) -> Dataset:
    """A behaviour mixture: equal shares of `steps` from each policy, every episode kept (the cost token
    can only learn what over- and under-budget behaviour looks like if it sees both). Each share meets
    the next users of the same role, so no two episodes share a population."""
    episodes = steps // scenario.horizon
    if episodes < len(policies):
        raise ValueError(f"expert_steps={steps}: fewer episodes ({episodes}) than behaviours "
                         f"({len(policies)}) in the mixture")
    share = episodes // len(policies)
    parts = [collect(p, scenario, share * scenario.horizon, seed, noise_std, num_envs, prompts=1,
                     in_budget_only=False, first_episode=i * share) for i, p in enumerate(policies.values())]
    for name, part in zip(policies, parts, strict=True):
        part.meta["episode_policy"] = [name] * part.num_episodes
    episodes_of = {k: np.concatenate([getattr(d, k) for d in parts])
                   for k in Dataset.ARRAYS if k != "prompts"}
    columns = {k: [v for d in parts for v in d.meta[k]] for k in ("episode_energy_kj", "episode_aoi",
                                                                   "episode_policy")}
    budget_kj = scenario.energy_budget_j / 1e3
    meta = {**parts[0].meta, "policy": "mixture", "mixture": list(policies),
            "mixture_episodes_each": share, "collected_episodes": share * len(policies),
            "kept_episodes": share * len(policies), "kept_fraction": 1.0,
            "in_budget_fraction": float(np.mean(np.array(columns["episode_energy_kj"]) <= budget_kj)),
            "mean_aoi_kept": float(np.mean(columns["episode_aoi"])), **columns}
    total = share * len(policies)
    return Dataset(**episodes_of, prompts=_prompt_rows(total, scenario, seed, prompts).astype(np.int64),
                   meta=meta)
