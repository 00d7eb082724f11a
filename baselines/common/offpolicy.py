"""What TD3-Lag and SAC-Lag share: the replay buffer, warm-up, update cadence and target networks."""

from __future__ import annotations

import contextlib
import copy
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F

from apdt.features import budget_units
from baselines.common.lagrange import Lagrange
from baselines.common.learner import LearnerConfig, OnlineLearner
from baselines.common.nets import TwinQ, mlp
from baselines.common.replay import ReplayBuffer


@dataclass(frozen=True)
class OffPolicyConfig(LearnerConfig):
    may_be_zero: ClassVar[tuple[str, ...]] = ("warmup_steps",)
    buffer_size: int = 200_000
    """Replay capacity in transitions."""
    batch_size: int = 128
    """Transitions per gradient update."""
    warmup_steps: int = 1_600
    """Transitions with uniform random actions before the first update."""
    updates_per_transition: float = 0.25
    """Gradient updates per stored transition (with 8 envs: 2 updates per slot)."""
    tau: float = 0.005
    """Polyak factor of the target networks."""
    critic_lr: float = 1e-3
    """Adam step size of the reward and cost critics."""
    actor_lr: float = 3e-4
    """Adam step size of the actor."""
    lambda_init: float = 0.0
    """Initial Lagrange multiplier."""
    lambda_lr: float = 0.5
    """Step size of the multiplier's ascent on (episode cost - budget) / T, in cost units."""


class OffPolicyLearner(OnlineLearner):
    config: OffPolicyConfig

    def build(self) -> None:
        c = self.config
        self.buffer = ReplayBuffer(c.buffer_size, self.obs_dim, self.act_dim)
        self.multiplier = Lagrange(c.lambda_init, c.lambda_lr, budget_units(self.scenario),
                                   self.scenario.horizon)
        self.seen = 0
        self.update_debt = 0.0
        self.updates = 0
        self.build_networks()

    def build_networks(self) -> None:
        """The actor and its optimizer; call `build_critics` for the shared critics."""
        raise NotImplementedError

    def build_critics(self) -> None:
        """Twin reward critic, cost critic, their targets and one optimizer over both critics."""
        c = self.config
        self.q_reward = TwinQ(self.obs_dim, self.act_dim, c.hidden)
        self.q_cost = mlp(self.obs_dim + self.act_dim, c.hidden, 1)
        self.q_reward_target = copy.deepcopy(self.q_reward)
        self.q_cost_target = copy.deepcopy(self.q_cost)
        self.critic_opt = torch.optim.Adam([*self.q_reward.parameters(), *self.q_cost.parameters()],
                                           lr=c.critic_lr, foreach=True)

    def critic_parts(self) -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        return {"q_reward": self.q_reward, "q_cost": self.q_cost, "q_reward_target": self.q_reward_target,
                "q_cost_target": self.q_cost_target, "critic_opt": self.critic_opt}

    @contextlib.contextmanager
    def critics_held(self):
        """The critics' weights out of autograd while the actor's loss goes back through them: the actor
        gets the same gradients (the critics' input gradients are the same products), and the weight
        gradients of the critics, which `critic_step` discards anyway (it zeroes them first), are never
        computed. A saving with the same numbers (tested bit for bit)."""
        weights = [p for m in (self.q_reward, self.q_cost) for p in m.parameters()]
        for p in weights:
            p.requires_grad_(False)
        try:
            yield
        finally:
            for p in weights:
                p.requires_grad_(True)

    @staticmethod
    def cost_value(q_cost: torch.nn.Module, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return q_cost(torch.cat([obs, act], -1)).squeeze(-1)  # any leading axes, as TwinQ

    def critic_step(self, batch: dict[str, torch.Tensor], next_act: torch.Tensor,
                    next_bonus: torch.Tensor | float = 0.0) -> torch.Tensor:
        """One step on both critics toward r + gamma (min Q_r' + bonus) and c + gamma Q_c'
        (`bonus`: SAC's entropy term); returns the summed MSE."""
        gamma = self.config.gamma
        obs, act, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        with torch.no_grad():
            target_r = batch["reward"] + gamma * (torch.min(*self.q_reward_target(next_obs, next_act))
                                                  + next_bonus)
            target_c = batch["cost"] + gamma * self.cost_value(self.q_cost_target, next_obs, next_act)
        q1, q2 = self.q_reward(obs, act)
        loss = (F.mse_loss(q1, target_r) + F.mse_loss(q2, target_r)
                + F.mse_loss(self.cost_value(self.q_cost, obs, act), target_c))
        self.critic_opt.zero_grad()
        loss.backward()
        self.critic_opt.step()
        return loss

    def greedy(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def explore(self, x: torch.Tensor) -> np.ndarray:
        raise NotImplementedError

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        raise NotImplementedError

    def policy(self, x: np.ndarray, explore: bool) -> np.ndarray:
        if explore and self.seen < self.config.warmup_steps:
            return self.rng.uniform(-1.0, 1.0, (len(x), self.act_dim))
        with torch.no_grad():
            obs = torch.from_numpy(x)
            action = self.explore(obs) if explore else self.greedy(obs).numpy()
        return np.clip(action, -1.0, 1.0).astype(np.float64)

    def store(self, x, action, reward, cost, next_x, truncated) -> None:
        self.buffer.add(x, action, reward, cost, next_x, np.zeros(len(x)))  # truncation bootstraps
        self.seen += len(x)
        if self.seen < self.config.warmup_steps:
            return
        self.update_debt += self.config.updates_per_transition * len(x)
        while self.update_debt >= 1.0:
            self.update_debt -= 1.0
            raw = self.buffer.sample(self.config.batch_size, self.rng)
            self.learn({k: torch.from_numpy(v) for k, v in raw.items()})

    def learn(self, batch: dict[str, torch.Tensor]) -> None:
        """One gradient update on a sampled batch (what training and the benchmark both call)."""
        self.losses = self.update(batch)
        self.updates += 1

    @staticmethod
    def soft_update(target: torch.nn.Module, source: torch.nn.Module, tau: float) -> None:
        """target <- (1 - tau) target + tau source, one fused call over all parameters."""
        with torch.no_grad():
            torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)

    def lagrangian_actor_loss(self, q_reward: torch.Tensor, q_cost: torch.Tensor) -> torch.Tensor:
        """(-Q_r + lambda Q_c) / (1 + lambda), the scaled Lagrangian of docs/protocol.md §4."""
        lam = float(self.multiplier.value)
        return ((-q_reward + lam * q_cost) / (1.0 + lam)).mean()

    def begin_online(self) -> None:
        super().begin_online()
        self.buffer.mark()

    def count_frozen(self, slots: int) -> None:
        self.seen += slots  # the warm-up ends where the learning row's does

    @property
    def episodes_independent(self) -> bool:
        """Not while its random warm-up runs (a frozen scratch row's first episodes): when it ends
        depends on the slots seen, so its episodes play one at a time, as its learning row's do."""
        return super().episodes_independent and (not self.learning or self.seen >= self.config.warmup_steps)

    def extra_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return self.buffer.state(), {"seen": self.seen, "update_debt": self.update_debt,
                                     "updates": self.updates}

    def restore_extra(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        self.buffer.restore(arrays)
        self.seen, self.update_debt, self.updates = values["seen"], values["update_debt"], values["updates"]
