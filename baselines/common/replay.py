"""A preallocated replay buffer of normalised transitions, sampled with the learner's own generator."""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    FIELDS = ("obs", "action", "reward", "cost", "next_obs", "done")

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, act_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.cost = np.zeros(capacity, np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.size = 0
        self.cursor = 0
        self.dropped = False
        """Restored from a checkpoint saved without its buffer: learning on would forget the past."""

    def add(self, obs, action, reward, cost, next_obs, done) -> None:
        """Add a batch of transitions (leading axis = envs), overwriting the oldest when full."""
        if self.dropped:
            raise RuntimeError("the replay buffer is empty: a checkpoint saved without it (a run's final "
                               "artifact) deploys a policy with learning off; it cannot learn on")
        n = len(obs)
        rows = (self.cursor + np.arange(n)) % self.capacity
        self.obs[rows], self.action[rows], self.next_obs[rows] = obs, action, next_obs
        self.reward[rows], self.cost[rows], self.done[rows] = reward, cost, done
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        rows = rng.integers(0, self.size, size=batch)
        return {name: getattr(self, name)[rows] for name in self.FIELDS}

    def state(self) -> dict[str, np.ndarray]:
        """The filled part, for a checkpoint."""
        arrays = {f"replay.{name}": getattr(self, name)[: self.size] for name in self.FIELDS}
        arrays["replay.position"] = np.array([self.size, self.cursor])
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """The saved transitions; none from a checkpoint saved without its buffer."""
        if "replay.position" not in arrays:
            self.size = self.cursor = 0
            self.dropped = True
            return
        self.size, self.cursor = (int(v) for v in arrays["replay.position"])
        for name in self.FIELDS:
            getattr(self, name)[: self.size] = arrays[f"replay.{name}"]
