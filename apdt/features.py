"""What every learned method sees and optimises, in one place: normalised, zero-padded observations,
and rewards and costs in units of order one.

- State: UAV (x, y) / half width, then K_max rows of (x / half width, y / half width, AoI / AOI_UNIT),
  absent users' rows zero (the paper's zero-padding), flattened to 2 + 3 K_max.
- Reward: the env's -mean AoI divided by AOI_UNIT.
- Cost: the slot's energy above the hovering minimum, as a fraction of the most a slot can add
  (0 = hover all slot, 1 = fly d_max). The minimum is paid every slot whatever the policy does, so
  subtracting it changes no decision; the budget is expressed in the same units.
"""

from __future__ import annotations

import numpy as np

from apdt.scenario import Scenario

AOI_UNIT = 10.0
"""AoI is divided by this: the AoI floor of the paper's scenarios is around 7-10."""


def flat_dim(scenario: Scenario) -> int:
    return 2 + 3 * scenario.max_users


def normalised_users(users: np.ndarray, mask: np.ndarray, scenario: Scenario) -> np.ndarray:
    """(..., K_max, 3): positions / half width, AoI / AOI_UNIT, absent users' rows zero."""
    half = scenario.half_width_m
    scale = np.array([1.0 / half, 1.0 / half, 1.0 / AOI_UNIT], dtype=users.dtype)
    return np.where(mask[..., None], users * scale, 0.0)


def flatten(obs: dict[str, np.ndarray], scenario: Scenario) -> np.ndarray:
    """(E, 2 + 3 K_max) float32 from a batched observation."""
    users = normalised_users(obs["users"], obs["mask"], scenario)
    flat = np.concatenate([obs["uav"] / scenario.half_width_m, users.reshape(len(users), -1)], axis=1)
    return flat.astype(np.float32)


def return_to_go_units(rtg: np.ndarray, scenario: Scenario) -> np.ndarray:
    """R-hat in reward units per slot of the horizon: about -1 at the AoI floor."""
    return rtg / (AOI_UNIT * scenario.horizon)


def cost_to_go_units(ctg_j: np.ndarray, scenario: Scenario) -> np.ndarray:
    """C-hat as a fraction of the episode's energy budget."""
    return ctg_j / scenario.energy_budget_j


def reward_units(reward: np.ndarray) -> np.ndarray:
    return np.asarray(reward, np.float64) / AOI_UNIT


def cost_units(cost_j: np.ndarray, scenario: Scenario) -> np.ndarray:
    low, high = scenario.slot_energy_range_j
    return (np.asarray(cost_j, np.float64) - low) / (high - low)


def budget_units(scenario: Scenario) -> float:
    """The episode budget in cost units: E_max less T hovering slots (binding: 6750 J / 135 J = 50)."""
    low, high = scenario.slot_energy_range_j
    return (scenario.energy_budget_j - scenario.horizon * low) / (high - low)
