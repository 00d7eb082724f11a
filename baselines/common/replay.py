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
        self.base: tuple[int, int] | None = None
        """(size, cursor) at `mark`: the pre-trained model's buffer, which checkpoints then build on."""
        self.added = 0
        """Transitions added since `mark`."""

    def mark(self) -> None:
        """What the buffer holds now (the pre-trained model's transitions, as the online phase loaded
        them) is the base: from now on `state` holds only the transitions added since, while they are
        fewer than the capacity (a few MB against ~195 MB at the paper's sizes)."""
        self.base, self.added = (self.size, self.cursor), 0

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
        self.added += n

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        rows = rng.integers(0, self.size, size=batch)
        return {name: getattr(self, name)[rows] for name in self.FIELDS}

    def _since_base(self) -> np.ndarray:
        """The ring positions written since `mark`, oldest first (each once: fewer than the capacity)."""
        return (self.base[1] + np.arange(self.added)) % self.capacity

    def state(self) -> dict[str, np.ndarray]:
        """For a checkpoint: the filled part, or after `mark` the transitions added since (with the
        base's position, which `restore` checks the buffer it writes them into against)."""
        if self.base is not None and self.added < self.capacity:
            rows = self._since_base()
            arrays = {f"replay.{name}": getattr(self, name)[rows] for name in self.FIELDS}
            arrays["replay.base"] = np.array([*self.base, self.added])
        else:
            arrays = {f"replay.{name}": getattr(self, name)[: self.size] for name in self.FIELDS}
        arrays["replay.position"] = np.array([self.size, self.cursor])
        return arrays

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        """The saved transitions; none from a checkpoint saved without its buffer; from a checkpoint of
        the transitions added since a base, those, into this buffer holding that base (marked)."""
        if "replay.position" not in arrays:
            self.size = self.cursor = 0
            self.dropped = True
            return
        position = tuple(int(v) for v in arrays["replay.position"])
        if "replay.base" in arrays:
            *base, added = (int(v) for v in arrays["replay.base"])
            if self.base != tuple(base) or self.added:
                raise RuntimeError(f"replay buffer: the checkpoint holds the transitions added to a buffer "
                                   f"at (size, cursor) = {tuple(base)}; load the pre-trained model it "
                                   f"started from and mark it first (this buffer: base {self.base}, "
                                   f"{self.added} added)")
            self.added = added
            rows = self._since_base()
            for name in self.FIELDS:
                getattr(self, name)[rows] = arrays[f"replay.{name}"]
            self.size, self.cursor = position
            return
        self.size, self.cursor = position
        for name in self.FIELDS:
            getattr(self, name)[: self.size] = arrays[f"replay.{name}"]
        if self.base is not None:  # a whole checkpoint of a marked buffer: it had outgrown its base
            self.added = self.capacity
