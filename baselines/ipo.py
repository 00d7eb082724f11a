"""IPO: PPO with the log-barrier of Interior-point Policy Optimization (Liu et al. 2020).

Objective J_r + (1/t) log(b - J_c). Its gradient is PPO's with the advantage A_r - k A_c, where
k = 1 / (t (b - J_c)) and J_c is the measured mean episode cost of the rollout being learned from.
Infeasible region: the barrier is undefined once J_c >= b. We clip the slack b - J_c below at
`barrier_floor` x b (the common clipped-penalty form): beyond that point the barrier continues as its
tangent, so an infeasible policy gets the largest penalty k_max = 1 / (t floor b) and is pushed back
rather than producing an undefined loss. k is logged as `lambda`.

PPO defaults follow CleanRL's ppo_continuous_action (lr 3e-4, GAE 0.95, clip 0.2, 10 epochs,
value coefficient 0.5, gradient norm 0.5); one update per batched episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from apdt.features import budget_units
from baselines.common.learner import LearnerConfig, OnlineLearner
from baselines.common.nets import GaussianPolicy, mlp


@dataclass(frozen=True)
class IPOConfig(LearnerConfig):
    may_be_negative: ClassVar[tuple[str, ...]] = ("init_log_std",)
    num_envs: int = 16
    """Episodes per batched rollout; each rollout is one PPO update."""
    lr: float = 3e-4
    """Adam step size of the policy and both value networks."""
    gae_lambda: float = 0.95
    """GAE lambda of the reward and cost advantages."""
    clip: float = 0.2
    """PPO ratio clip."""
    epochs: int = 10
    """Passes over each rollout."""
    minibatch_size: int = 256
    """Samples per gradient step."""
    value_coef: float = 0.5
    """Weight of the value losses."""
    max_grad_norm: float = 0.5
    """Gradient norm clip."""
    barrier_t: float = 1.0
    """t of the barrier (1/t) log(b - J_c), in the suite's reward and cost units (docs/baselines.md)."""
    barrier_floor: float = 0.02
    """The slack b - J_c is clipped below at this fraction of the budget (infeasible region)."""
    init_log_std: float = -0.5
    """Initial log standard deviation of the Gaussian policy."""


class Barrier:
    """The effective multiplier k = 1 / (t max(b - J_c, floor b)) of IPO's log barrier."""

    def __init__(self, t: float, floor: float, budget: float) -> None:
        self.t, self.floor, self.budget = t, floor, budget
        self.value = 1.0 / (t * budget)

    def update(self, episode_cost: float) -> float:
        slack = max(self.budget - episode_cost, self.floor * self.budget)
        self.value = 1.0 / (self.t * slack)
        return self.value


class IPO(OnlineLearner):
    name = "ipo"
    config_cls = IPOConfig
    config: IPOConfig

    def build(self) -> None:
        c = self.config
        self.multiplier = Barrier(c.barrier_t, c.barrier_floor, budget_units(self.scenario))
        self.pi = GaussianPolicy(self.obs_dim, self.act_dim, c.hidden, c.init_log_std)
        self.v_reward = mlp(self.obs_dim, c.hidden, 1)
        self.v_cost = mlp(self.obs_dim, c.hidden, 1)
        self.opt = torch.optim.Adam([*self.pi.parameters(), *self.v_reward.parameters(),
                                     *self.v_cost.parameters()], lr=c.lr, foreach=True)
        self.steps: list[dict[str, np.ndarray]] = []
        self._pending: dict[str, np.ndarray] = {}

    def module_parts(self):
        return {"pi": self.pi, "v_reward": self.v_reward, "v_cost": self.v_cost, "opt": self.opt}

    def policy(self, x: np.ndarray, explore: bool) -> np.ndarray:
        with torch.no_grad():
            obs = torch.from_numpy(x)
            dist = self.pi.distribution(obs)
            if not explore:
                return dist.mean.clamp(-1.0, 1.0).numpy().astype(np.float64)
            action = dist.mean + dist.stddev * torch.randn(dist.mean.shape, generator=self.torch_rng)
            self._pending = {"logp": dist.log_prob(action).sum(1).numpy()}
        return action.numpy().astype(np.float64)

    def store(self, x, action, reward, cost, next_x, truncated) -> None:
        self.steps.append({"obs": x, "action": action, "reward": reward, "cost": cost,
                           "next_obs": next_x, **self._pending})

    def finish_episode(self) -> None:
        if not self.steps:
            return
        c = self.config
        data = {k: np.stack([s[k] for s in self.steps]) for k in self.steps[0]}  # (T, E, ...)
        self.steps = []
        with torch.no_grad():
            obs = torch.from_numpy(data["obs"])
            last = torch.from_numpy(data["next_obs"][-1])
            v_r = self.v_reward(obs).squeeze(-1).numpy()
            v_c = self.v_cost(obs).squeeze(-1).numpy()
            last_r = self.v_reward(last).squeeze(-1).numpy()
            last_c = self.v_cost(last).squeeze(-1).numpy()
        adv_r, ret_r = gae(data["reward"], v_r, last_r, c.gamma, c.gae_lambda)
        adv_c, ret_c = gae(data["cost"], v_c, last_c, c.gamma, c.gae_lambda)
        advantage = adv_r - self.multiplier.value * adv_c
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
        flat = {"obs": data["obs"], "action": data["action"], "logp": data["logp"],
                "advantage": advantage, "ret_r": ret_r, "ret_c": ret_c}
        flat = {k: torch.from_numpy(np.ascontiguousarray(v.reshape(-1, *v.shape[2:]), np.float32))
                for k, v in flat.items()}
        n = len(flat["advantage"])
        size = min(c.minibatch_size, n)
        for _ in range(c.epochs):
            order = torch.from_numpy(self.rng.permutation(n))
            for start in range(0, n - size + 1, size):
                idx = order[start:start + size]
                dist = self.pi.distribution(flat["obs"][idx])
                ratio = (dist.log_prob(flat["action"][idx]).sum(1) - flat["logp"][idx]).exp()
                adv = flat["advantage"][idx]
                policy_loss = -torch.min(ratio * adv, ratio.clamp(1 - c.clip, 1 + c.clip) * adv).mean()
                value_loss = ((self.v_reward(flat["obs"][idx]).squeeze(1) - flat["ret_r"][idx]) ** 2).mean() \
                    + ((self.v_cost(flat["obs"][idx]).squeeze(1) - flat["ret_c"][idx]) ** 2).mean()
                loss = policy_loss + c.value_coef * value_loss
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(
                    [p for g in self.opt.param_groups for p in g["params"]], c.max_grad_norm)
                self.opt.step()
        self.losses = {"loss": value_loss.item(), "loss_actor": policy_loss.item()}


def gae(rewards: np.ndarray, values: np.ndarray, last_value: np.ndarray, gamma: float, lam: float
        ) -> tuple[np.ndarray, np.ndarray]:
    """Advantages and returns over (T, E) arrays; the episode is truncated, so the last slot
    bootstraps from the value of the state it leads to."""
    advantages = np.zeros_like(values)
    running = np.zeros_like(last_value)
    next_value = last_value
    for t in range(len(rewards) - 1, -1, -1):
        delta = rewards[t] + gamma * next_value - values[t]
        running = delta + gamma * lam * running
        advantages[t] = running
        next_value = values[t]
    return advantages, advantages + values
