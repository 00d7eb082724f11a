"""Model-based heuristics: what a simple rule reaches, drawn beside every learned method."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from apdt.env.actions import encode_action
from apdt.env.physics import DMAX, physics_vector, serves
from apdt.registry import Algorithm, NoConfig, Observation, Transition
from apdt.seeding import derive_seed


def oldest_rows(obs: Observation) -> tuple[np.ndarray, np.ndarray]:
    """Row of the max-AoI present user in each env (earliest arrival on ties) and K(t)."""
    aoi = np.where(obs["mask"], obs["users"][..., 2], -np.inf)
    return aoi.argmax(axis=1), obs["mask"].sum(axis=1)


class HoverOldest(Algorithm):
    """Never fly (d = 0), serve the oldest user: round-robin when every user is in range."""

    name = "hover-oldest"
    config_cls = NoConfig

    def act(self, obs: Observation) -> np.ndarray:
        row, count = oldest_rows(obs)
        zeros = np.zeros(len(row))
        return encode_action(zeros, zeros, row, count, self.scenario.d_max_m)


@dataclass(frozen=True)
class FlyOldestConfig:
    step_m: float = 1.0
    """Resolution of the search for the shortest flight that serves the oldest user."""


@njit(cache=True)
def shortest_serving_flight(uav, target, phys, step_m):
    """Per env: the shortest flight toward the target after which it is served, else as far as
    allowed (d_max, never past the target)."""
    out = np.empty(uav.shape[0])
    for e in range(uav.shape[0]):
        dx, dy = target[e, 0] - uav[e, 0], target[e, 1] - uav[e, 1]
        gap = math.hypot(dx, dy)
        reach = min(phys[DMAX], gap)
        out[e] = reach
        steps = int(math.ceil(reach / step_m))
        for j in range(steps + 1):
            d = min(j * step_m, reach)
            if serves(gap - d, d, phys):
                out[e] = d
                break
    return out


class FlyOldest(Algorithm):
    """Fly toward the oldest user just far enough to serve it this slot (else d_max), serve it."""

    name = "fly-oldest"
    config_cls = FlyOldestConfig

    def __init__(self, config: FlyOldestConfig, scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self._phys = physics_vector(scenario)

    def act(self, obs: Observation) -> np.ndarray:
        row, count = oldest_rows(obs)
        target = obs["users"][np.arange(len(row)), row, :2]
        distance = shortest_serving_flight(obs["uav"], target, self._phys, self.config.step_m)
        delta = target - obs["uav"]
        angle = np.arctan2(delta[:, 1], delta[:, 0])
        distance = np.where(count > 0, distance, 0.0)
        return encode_action(distance, angle, row, count, self.scenario.d_max_m)


class RandomPolicy(Algorithm):
    """Uniform actions in [-1, 1]^3 from its own stream."""

    name = "random"
    config_cls = NoConfig

    def __init__(self, config: NoConfig, scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self._rng = np.random.default_rng(derive_seed(seed, "policy:random"))

    def act(self, obs: Observation) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, size=(obs["uav"].shape[0], 3))

    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return {}, {"bit_generator": self._rng.bit_generator.state}

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        self._rng.bit_generator.state = values["bit_generator"]


@dataclass(frozen=True)
class PacedOldestConfig(FlyOldestConfig):
    budget_scale: float = 1.0
    """Pace as if the budget were this multiple of E_max (1: meet it; 0.9 spends less, 1.1 more, up to
    what `fly-oldest` spends): the behaviour mixture's points along the energy axis."""


class PacedOldest(FlyOldest):
    """`fly-oldest` within the energy budget: each slot's flight is at most what the budget's surplus
    over hovering for the rest of the episode, spread evenly over the remaining slots, pays for.

    With E_used spent and R slots left (this one included), the surplus per slot is
    s = (E_max - E_used - R P_h delta) / R, and a flight of d costs (P_f - P_h) d / v_max above hovering,
    so the flight is min(fly-oldest's, s v_max / (P_f - P_h), d_max), and never negative. The episode's
    energy then never exceeds E_max (unless hovering every slot already does)."""

    name = "paced-oldest"
    config_cls = PacedOldestConfig

    def begin_episode(self, obs: Observation) -> None:
        self._used = np.zeros(len(obs["uav"]))
        self._slot = 0

    def act(self, obs: Observation) -> np.ndarray:
        s = self.scenario
        action = super().act(obs)
        left = s.horizon - self._slot
        budget = self.config.budget_scale * s.energy_budget_j * (1.0 - 1e-9)  # exactly E_max: not above it
        surplus = (budget - self._used - left * s.p_hover_w * s.slot_s) / left
        extra_w = s.p_fly_w - s.p_hover_w  # flying's power above hovering; if none, flying costs nothing more
        allowed = (np.clip(surplus * s.v_max_mps / extra_w, 0.0, s.d_max_m) if extra_w > 0
                   else np.where(surplus >= 0, s.d_max_m, 0.0))
        wanted = s.d_max_m * (action[:, 0] + 1.0) / 2.0
        action[:, 0] = 2.0 * np.minimum(wanted, allowed) / s.d_max_m - 1.0
        return action

    def observe(self, transition: Transition) -> None:
        self._used += transition.cost
        self._slot += 1
