"""SAC-Lag: soft actor-critic (Haarnoja et al. 2018) with a cost critic and a Lagrange multiplier.

Defaults follow CleanRL's sac_continuous_action (actor 3e-4, critics 1e-3, tau 0.005, batch 256,
automatic entropy tuning to -|A|), with the shared warm-up and update ratio of the off-policy baselines.
The actor minimises alpha log pi + (-Q_r + lambda Q_c) / (1 + lambda).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from baselines.common.nets import SquashedGaussianActor
from baselines.common.offpolicy import OffPolicyConfig, OffPolicyLearner


@dataclass(frozen=True)
class SACLagConfig(OffPolicyConfig):
    alpha_init: float = 0.2
    """Initial entropy temperature."""
    alpha_lr: float = 1e-3
    """Adam step size of log(alpha), tuned toward an entropy of -action_dim."""


class SACLag(OffPolicyLearner):
    name = "sac-lag"
    config_cls = SACLagConfig
    config: SACLagConfig

    def build_networks(self) -> None:
        c = self.config
        self.actor = SquashedGaussianActor(self.obs_dim, self.act_dim, c.hidden)
        self.build_critics()
        self.log_alpha = torch.nn.Parameter(torch.tensor(math.log(c.alpha_init)))
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=c.alpha_lr, foreach=True)
        self.target_entropy = -float(self.act_dim)

    def module_parts(self):
        return {"actor": self.actor, **self.critic_parts(), "actor_opt": self.actor_opt,
                "alpha_opt": self.alpha_opt}

    def greedy(self, x: torch.Tensor) -> torch.Tensor:
        return self.actor.greedy(x)

    def explore(self, x: torch.Tensor) -> np.ndarray:
        return self.actor.sample(x, self.torch_rng)[0].numpy()

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        obs = batch["obs"]
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(batch["next_obs"], self.torch_rng)
        critic_loss = self.critic_step(batch, next_act, -alpha * next_logp)

        with self.critics_held():
            pi, logp = self.actor.sample(obs, self.torch_rng)
            q_r = torch.min(*self.q_reward(obs, pi))
            q_c = self.cost_value(self.q_cost, obs, pi)
            actor_loss = (alpha * logp).mean() + self.lagrangian_actor_loss(q_r, q_c)
            self.actor_opt.zero_grad()
            actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        self.soft_update(self.q_reward_target, self.q_reward, c.tau)
        self.soft_update(self.q_cost_target, self.q_cost, c.tau)
        return {"loss": critic_loss.item(), "loss_actor": actor_loss.item(), "alpha": float(alpha)}

    def extra_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, values = super().extra_state()
        arrays["log_alpha"] = self.log_alpha.detach().numpy().copy()
        return arrays, values

    def restore_extra(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        super().restore_extra(arrays, values)
        with torch.no_grad():
            self.log_alpha.copy_(torch.from_numpy(np.array(arrays["log_alpha"])))
