"""The Lagrange multiplier of the off-policy safe-RL baselines (OmniSafe style: logged every episode)."""

from __future__ import annotations


class Lagrange:
    """lambda >= 0, updated by gradient ascent on (episode cost - budget) / horizon (cost units)."""

    def __init__(self, init: float, lr: float, budget: float, horizon: int) -> None:
        self.value = max(0.0, float(init))
        self.lr = float(lr)
        self.budget = float(budget)
        self.horizon = horizon

    def update(self, episode_cost: float) -> float:
        self.value = max(0.0, self.value + self.lr * (episode_cost - self.budget) / self.horizon)
        return self.value
