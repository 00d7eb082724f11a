"""TD3-Lag: TD3 (Fujimoto et al. 2018) with a cost critic and a Lagrange multiplier.

Defaults follow CleanRL's td3_continuous_action (policy noise 0.2, noise clip 0.5, policy delay 2,
tau 0.005) except where docs/baselines.md says why: exploration noise 0.2, 128-unit layers, batch 128,
discount 0.9, a shorter warm-up and 0.25 updates per transition, sized for 2 cores.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from baselines.common.nets import DeterministicActor
from baselines.common.offpolicy import OffPolicyConfig, OffPolicyLearner


@dataclass(frozen=True)
class TD3LagConfig(OffPolicyConfig):
    exploration_noise: float = 0.2
    """Std of the Gaussian noise added to the actor's action while learning (CleanRL: 0.1; doubled so
    that the user component reaches neighbouring users' bins: docs/baselines.md)."""
    policy_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    noise_clip: float = 0.5
    """Bound of the target policy smoothing noise."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update."""


class TD3Lag(OffPolicyLearner):
    name = "td3-lag"
    config_cls = TD3LagConfig
    config: TD3LagConfig

    def build_networks(self) -> None:
        c = self.config
        self.actor = DeterministicActor(self.obs_dim, self.act_dim, c.hidden)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.actor_lr, foreach=True)
        self.build_critics()

    def module_parts(self):
        return {"actor": self.actor, "actor_target": self.actor_target, **self.critic_parts(),
                "actor_opt": self.actor_opt}

    def greedy(self, x: torch.Tensor) -> torch.Tensor:
        return self.actor(x)

    def explore(self, x: torch.Tensor) -> np.ndarray:
        action = self.actor(x).numpy()
        return action + self.rng.normal(0.0, self.config.exploration_noise, action.shape)

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        c = self.config
        obs, act = batch["obs"], batch["action"]
        with torch.no_grad():
            noise = torch.randn(act.shape, generator=self.torch_rng) * c.policy_noise
            noise = noise.clamp(-c.noise_clip, c.noise_clip)
            next_act = (self.actor_target(batch["next_obs"]) + noise).clamp(-1.0, 1.0)
        critic_loss = self.critic_step(batch, next_act)
        losses = {"loss": critic_loss.item(), "loss_actor": self.losses.get("loss_actor", 0.0)}
        if self.updates % c.policy_delay == 0:
            with self.critics_held():
                pi = self.actor(obs)
                q_r = self.q_reward(obs, pi)[0]
                q_c = self.cost_value(self.q_cost, obs, pi)
                actor_loss = self.lagrangian_actor_loss(q_r, q_c)
                self.actor_opt.zero_grad()
                actor_loss.backward()
            self.actor_opt.step()
            losses["loss_actor"] = actor_loss.item()
            for target, source in ((self.actor_target, self.actor), (self.q_reward_target, self.q_reward),
                                   (self.q_cost_target, self.q_cost)):
                self.soft_update(target, source, c.tau)
        return losses
