"""What DT and APDT read: windows of consecutive slots of (return-to-go, cost-to-go, state, action).

One home for the window batch (`Window`), for cutting windows out of a dataset (`windows`), for drawing
them at random (`sample_windows`) and for the K-slot prompt segments (`prompt_segments`). Every field is
normalised by `apdt.features`: positions / half width, AoI / 10 with absent rows zero, R-hat / (10 T),
C-hat / E_max.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from apdt.datasets import PROMPT_LEN, Dataset
from apdt.features import cost_to_go_units, normalised_users, return_to_go_units
from apdt.scenario import Scenario


@dataclass
class Window:
    """B windows of W slots: numpy arrays while they are built, torch tensors for the model (`to_torch`).
    A single segment (a prompt in the buffer P') has the same fields without the B axis."""

    rtg: Any        # (B, W) float: return-to-go R-hat
    ctg: Any        # (B, W) float: cost-to-go C-hat
    uav: Any        # (B, W, 2) float: UAV position
    users: Any      # (B, W, K_max, 3) float: (x, y, AoI) of present users in arrival order, zero rows after
    mask: Any       # (B, W, K_max) bool: which rows hold a present user
    actions: Any    # (B, W, 3) float in [-1, 1]; the slot being decided holds zeros
    timesteps: Any  # (B, W) int64: slot index within the episode
    padding: Any    # (B, W) bool: True for slots before the episode's start (left padding)

    def arrays(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_torch(self) -> Window:
        """Tensors: float fields as float32, the rest (timesteps, mask, padding) as they are."""
        def tensor(v: np.ndarray) -> torch.Tensor:
            v = np.ascontiguousarray(v)
            return torch.from_numpy(v.astype(np.float32) if v.dtype.kind == "f" else v)
        return Window(**{k: tensor(v) for k, v in self.arrays().items()})

    @classmethod
    def cat(cls, parts: list[Window]) -> Window:
        """Batches side by side (tensors)."""
        return cls(**{k: torch.cat([getattr(p, k) for p in parts]) for k in parts[0].arrays()})

    @classmethod
    def stack(cls, segments: list[Window]) -> Window:
        """Single segments (no B axis) stacked into a batch (numpy)."""
        return cls(**{k: np.stack([getattr(s, k) for s in segments]) for k in segments[0].arrays()})

    def row(self, i: int) -> Window:
        """Window i of the batch, without the B axis."""
        return Window(**{k: v[i] for k, v in self.arrays().items()})

    @classmethod
    def empty(cls, num: int, width: int, max_users: int) -> Window:
        """`num` windows with every slot padding: the context before an episode's first slot."""
        return cls(rtg=np.zeros((num, width)), ctg=np.zeros((num, width)), uav=np.zeros((num, width, 2)),
                   users=np.zeros((num, width, max_users, 3)), mask=np.zeros((num, width, max_users), bool),
                   actions=np.zeros((num, width, 3)), timesteps=np.zeros((num, width), np.int64),
                   padding=np.ones((num, width), bool))

    def shift(self) -> None:
        """Every field one slot to the left, in place (numpy copies overlapping slices as if through a
        buffer); the last slot keeps its old values and is the caller's to fill, every field of it."""
        for value in self.arrays().values():
            value[:, :-1] = value[:, 1:]


def windows(data: Dataset, episodes: np.ndarray, ends: np.ndarray, context: int, scenario: Scenario
            ) -> Window:
    """Windows of `context` slots of `episodes` ending at slots `ends`, left-padded before slot 0."""
    offsets = np.arange(context) - context + 1
    slots = ends[:, None] + offsets[None, :]
    padding = slots < 0
    slots = np.maximum(slots, 0)
    e = episodes[:, None]
    return Window(rtg=return_to_go_units(data.returns_to_go()[e, slots], scenario),
                  ctg=cost_to_go_units(data.costs_to_go()[e, slots], scenario),
                  uav=data.uav[e, slots] / scenario.half_width_m,
                  users=normalised_users(data.users[e, slots], data.mask[e, slots], scenario),
                  mask=data.mask[e, slots], actions=data.actions[e, slots], timesteps=slots,
                  padding=padding)


def sample_windows(data: Dataset, rng: np.random.Generator, size: int, context: int, scenario: Scenario
                   ) -> Window:
    """`size` windows at uniformly drawn (episode, last slot), as tensors (episodes drawn first)."""
    episodes = rng.integers(0, data.num_episodes, size)
    ends = rng.integers(0, scenario.horizon, size)
    return windows(data, episodes, ends, context, scenario).to_torch()


def prompt_segments(data: Dataset, starts: np.ndarray, scenario: Scenario) -> tuple[Window, np.ndarray]:
    """The K-slot segments of `data` at `starts` (P, 2) = (episode, first slot), and each one's return
    (the sum of its K rewards, which the 'return' prompt selection ranks by)."""
    episodes, first = starts[:, 0], starts[:, 1]
    segments = windows(data, episodes, first + PROMPT_LEN - 1, PROMPT_LEN, scenario)
    slots = first[:, None] + np.arange(PROMPT_LEN)
    returns = data.rewards[episodes[:, None], slots].sum(axis=1)
    return segments, returns
