"""UavAoiEnv: the gymnasium view of one episode stream of the batched core."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from apdt.env.batched import BatchedUavAoi
from apdt.scenario import Scenario


def observation_space(scenario: Scenario) -> spaces.Dict:
    hw, k = scenario.half_width_m, scenario.max_users
    low = np.tile([-hw, -hw, 0.0], (k, 1))
    high = np.tile([hw, hw, scenario.horizon + 1.0], (k, 1))  # AoI grows at most 1 per slot from 1
    return spaces.Dict({
        "uav": spaces.Box(-hw, hw, (2,), np.float64),
        "users": spaces.Box(low, high, (k, 3), np.float64),
        "mask": spaces.Box(0, 1, (k,), np.bool_),
    })


def action_space() -> spaces.Box:
    """(distance, angle, user) each in [-1, 1], mapped linearly (docs/protocol.md §3.2)."""
    return spaces.Box(-1.0, 1.0, (3,), np.float64)


class UavAoiEnv(gym.Env):
    """Gymnasium env; reset r without a seed continues the sequence seed, seed+1, ... of the core."""

    metadata = {"render_modes": []}

    def __init__(self, scenario: Scenario | None = None, seed: int | None = None) -> None:
        self.scenario = scenario if scenario is not None else Scenario.preset("paper")
        self.observation_space = observation_space(self.scenario)
        self.action_space = action_space()
        self._core = BatchedUavAoi(self.scenario, num_envs=1, seed=0 if seed is None else seed)
        self._pending_seed = seed

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is None and self._pending_seed is None and self._core._resets == 0:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        if seed is None:
            seed = self._pending_seed
        self._pending_seed = None
        obs = self._core.reset(seed)
        return _first(obs), {"seed": int(self._core.episode_seeds[0])}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).reshape(1, 3)
        obs, reward, _cost, truncated, info = self._core.step(action)
        info = {k: v[0].item() for k, v in info.items()}
        return _first(obs), float(reward[0]), False, bool(truncated[0]), info


def _first(batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: v[0].copy() for k, v in batch.items()}


def make_env(preset: str = "paper", seed: int | None = None, **overrides: Any) -> UavAoiEnv:
    """Entry point of `gymnasium.make("apdt/UavAoI-v0", preset=..., **overrides)`."""
    return UavAoiEnv(Scenario.preset(preset, **overrides), seed=seed)
