"""SAC-Lag: soft actor-critic (Haarnoja et al. 2018) with a cost critic and a Lagrange multiplier.

Defaults follow CleanRL's sac_continuous_action (actor 3e-4, critics 1e-3, tau 0.005, batch 256,
automatic entropy tuning to -|A|), with the shared warm-up and update ratio of the off-policy baselines.
The actor minimises alpha log pi + (-Q_r + lambda Q_c) / (1 + lambda).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from baselines.common.nets import SquashedGaussianActor, TwinQ, mlp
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
        self.q_reward = TwinQ(self.obs_dim, self.act_dim, c.hidden)
        self.q_cost = mlp(self.obs_dim + self.act_dim, c.hidden, 1)
        self.q_reward_target = copy.deepcopy(self.q_reward)
        self.q_cost_target = copy.deepcopy(self.q_cost)
        self.log_alpha = torch.nn.Parameter(torch.tensor(math.log(c.alpha_init)))
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        self.critic_opt = torch.optim.Adam([*self.q_reward.parameters(), *self.q_cost.parameters()],
                                           lr=c.critic_lr, foreach=True)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=c.alpha_lr, foreach=True)
        self.target_entropy = -float(self.act_dim)

    def module_parts(self):
        return {"actor": self.actor, "q_reward": self.q_reward, "q_cost": self.q_cost,
                "q_reward_target": self.q_reward_target, "q_cost_target": self.q_cost_target,
                "actor_opt": self.actor_opt, "critic_opt": self.critic_opt, "alpha_opt": self.alpha_opt}

    def greedy(self, x: torch.Tensor) -> torch.Tensor:
        return self.actor.greedy(x)

    def explore(self, x: torch.Tensor) -> np.ndarray:
        return self.actor.sample(x, self.torch_rng)[0].numpy()

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        obs, act, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(next_obs, self.torch_rng)
            q1_next, q2_next = self.q_reward_target(next_obs, next_act)
            target_r = batch["reward"] + c.gamma * (torch.min(q1_next, q2_next) - alpha * next_logp)
            qc_next = self.q_cost_target(torch.cat([next_obs, next_act], 1)).squeeze(1)
            target_c = batch["cost"] + c.gamma * qc_next
        q1, q2 = self.q_reward(obs, act)
        qc = self.q_cost(torch.cat([obs, act], 1)).squeeze(1)
        critic_loss = F.mse_loss(q1, target_r) + F.mse_loss(q2, target_r) + F.mse_loss(qc, target_c)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()

        pi, logp = self.actor.sample(obs, self.torch_rng)
        q_r = torch.min(*self.q_reward(obs, pi))
        q_c = self.q_cost(torch.cat([obs, pi], 1)).squeeze(1)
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
