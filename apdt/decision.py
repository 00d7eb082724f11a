"""What DT and APDT share: context windows of (return-to-go, cost-to-go, state, action) slots, the
offline pre-training loop on the expert datasets, the deployment-time targets and their decrement.

A model (`SequenceModel`) maps a window batch to predicted actions; an agent (`DecisionAgent`) owns one,
keeps every env's context during an episode, and says how to build prompts (APDT) or not (DT).
Normalisation, all from `apdt.features`: states (positions / half width, AoI / 10, absent rows zero),
return-to-go R-hat / (10 T), cost-to-go C-hat / E_max.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from apdt.datasets import PROMPT_LEN, Dataset
from apdt.features import cost_to_go_units, normalised_users, return_to_go_units
from apdt.registry import Algorithm, Observation, PretrainSetup, Transition
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.torch_state import (
    generator_state,
    load_generator_state,
    load_module,
    load_optimizer,
    module_arrays,
    optimizer_state,
)
from apdt.transformer import TransformerConfig


@dataclass(frozen=True)
class SequenceConfig:
    """Settings shared by DT and APDT (sources: docs/sequence_models.md)."""

    d_model: int = 64
    """Token width."""
    layers: int = 2
    """Transformer blocks."""
    heads: int = 1
    """Attention heads."""
    dropout: float = 0.1
    """Dropout while training."""
    context: int = 10
    """Slots of history in the window."""
    batch_size: int = 32
    """Windows per training scenario per step."""
    lr: float = 1e-4
    """AdamW step size."""
    weight_decay: float = 1e-4
    """AdamW weight decay."""
    grad_clip: float = 0.25
    """Gradient norm clip."""
    pretrain_steps: int = 2000
    """Offline gradient steps."""
    checkpoint_every: int = 500
    """Steps between checkpoints (with a checkpoint path)."""
    target_quantile: float = 0.9
    """Target-return rule: this quantile of the datasets' per-user episode returns (docs)."""
    torch_threads: int = 1
    """torch intra-op threads."""


def windows(data: Dataset, episodes: np.ndarray, ends: np.ndarray, context: int, scenario: Scenario
            ) -> dict[str, np.ndarray]:
    """Normalised windows of `context` slots ending at `ends`, left-padded (`padding` True)."""
    offsets = np.arange(context) - context + 1
    slots = ends[:, None] + offsets[None, :]
    padding = slots < 0
    slots = np.maximum(slots, 0)
    e = episodes[:, None]
    return {
        "rtg": return_to_go_units(data.returns_to_go()[e, slots], scenario),
        "ctg": cost_to_go_units(data.costs_to_go()[e, slots], scenario),
        "uav": data.uav[e, slots] / scenario.half_width_m,
        "users": normalised_users(data.users[e, slots], data.mask[e, slots], scenario),
        "mask": data.mask[e, slots],
        "actions": data.actions[e, slots],
        "timesteps": slots,
        "padding": padding,
    }


def to_torch(batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in batch.items():
        v = np.ascontiguousarray(v)
        out[k] = torch.from_numpy(v.astype(np.float32) if v.dtype.kind == "f" else v)
    return out


def bin_centres(mask: torch.Tensor) -> torch.Tensor:
    """(..., K_max): the user component a3 that selects each row, 2(i + 1/2)/K - 1 for the K present
    users in arrival order (SPEC §3.2), zero for absent rows."""
    count = mask.sum(-1, keepdim=True).clamp(min=1).float()
    rows = torch.arange(mask.shape[-1], dtype=torch.float32)
    return torch.where(mask, 2.0 * (rows + 0.5) / count - 1.0, 0.0)


class UserPointer(nn.Module):
    """Which user to serve, as attention over the users' rows: a query from the transformer's output at
    the state token against keys from each row's (x, y, AoI). APDT's pooled state token cannot tell
    which row holds which user, yet a3 selects by row (SPEC §3.2), so the choice is made where the rows
    are. The scores depend on what a row holds, not on where it is (no per-row parameters)."""

    def __init__(self, d_model: int, d_k: int) -> None:
        super().__init__()
        self.w_q = nn.Linear(d_model, d_k)
        self.w_k = nn.Linear(3, d_k)
        self.scale = 1.0 / math.sqrt(d_k)

    def forward(self, state: torch.Tensor, users: torch.Tensor) -> torch.Tensor:
        """Scores (B, W, K_max), one per row; the caller masks absent rows."""
        return torch.einsum("bwd,bwkd->bwk", self.w_q(state), self.w_k(users)) * self.scale


class SequenceModel(nn.Module):
    """Maps a window batch (and an optional prompt batch) to actions (B, context, 3) in [-1, 1].

    A model may predict the user component a3 as weights over the user rows (`user_component`, from
    a `UserPointer`'s scores): a3 is then the weighted mean of the rows' bin centres (trained by the
    action MSE like the rest), and acting with `act_argmax` takes the bin centre of the
    highest-weighted row instead."""

    act_argmax = True
    last_rows: torch.Tensor | None = None
    """Log-weights over user rows (B, W, K_max) of the latest call, if the model predicts a3 that way."""

    def forward(self, batch: dict[str, torch.Tensor], prompt: dict[str, torch.Tensor] | None = None
                ) -> torch.Tensor:
        raise NotImplementedError

    def user_component(self, scores: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """a3 (B, W, 1) from scores over the rows: a softmax over the present rows only (absent rows
        get weight exactly 0; with nobody present a3 = 0), then the mean of their bin centres."""
        log_w = torch.log_softmax(scores.masked_fill(~mask, float("-inf")), dim=-1)
        self.last_rows = torch.where(mask, log_w, float("-inf"))
        return (self.last_rows.exp() * bin_centres(mask)).sum(-1, keepdim=True)

    def act(self, batch: dict[str, torch.Tensor], prompt: dict[str, torch.Tensor] | None = None
            ) -> torch.Tensor:
        """The actions to take: the prediction, with a3 at the most weighted row's bin centre if the
        model predicts a3 over rows and `act_argmax` is set (nobody present: a3 stays 0)."""
        self.last_rows = None
        action = self(batch, prompt)
        if self.last_rows is None or not self.act_argmax:
            return action
        a3 = bin_centres(batch["mask"]).gather(-1, self.last_rows.argmax(-1, keepdim=True))
        return torch.cat([action[..., :2], a3], dim=-1)


class DecisionAgent(Algorithm):
    """Life cycle of a decision transformer; subclasses build the model and decide about prompts."""

    config: SequenceConfig
    uses_prompt = False
    uses_datasets = True

    def __init__(self, config: SequenceConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        torch.set_num_threads(config.torch_threads)
        self.rng = np.random.default_rng(derive_seed(seed, f"sample:{self.name}"))
        self.torch_rng = torch.Generator().manual_seed(derive_seed(seed, f"torch:{self.name}"))
        self.transformer_config = TransformerConfig(
            d_model=config.d_model, layers=config.layers, heads=config.heads, dropout=config.dropout,
            max_tokens=self.tokens_per_slot * (config.context + (PROMPT_LEN if self.uses_prompt else 0)))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(seed, f"torch-init:{self.name}"))
            self.model = self.build_model().eval()
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=config.lr,
                                           weight_decay=config.weight_decay, foreach=True)
        self.progress: dict[str, Any] = {"step": 0, "losses": []}
        self.targets = {"return_per_user": -1.0, "cost_j": scenario.energy_budget_j}
        self.context: dict[str, np.ndarray] = {}

    tokens_per_slot = 3

    def build_model(self) -> SequenceModel:
        raise NotImplementedError

    # ------------------------------------------------------------------ offline pre-training
    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        """Algorithm 1, offline: every step, for each training scenario n a batch from D_n (and for
        APDT a prompt from P_n); MSE on the actions of real (not padded) slots."""
        if not setup.datasets:
            raise ValueError(f"{self.name}: pre-training needs the expert datasets (apdt collect)")
        data = {name: Dataset.load(path) for name, path in setup.datasets.items()}
        scenarios = {name: d.scenario() for name, d in data.items()}
        self.set_targets(list(data.values()))
        checkpoint = self.resume(setup.checkpoint)
        if self.resumed_from:
            setup.log(f"{self.name}: resumed at step {self.progress['step']} from {checkpoint}")
        c = self.config
        start = time.perf_counter()
        while self.progress["step"] < c.pretrain_steps:
            # one forward pass over the scenarios' batches side by side; the loss averages per scenario
            parts = [self.sample(d, scenarios[name], c.batch_size) for name, d in data.items()]
            batch = {k: torch.cat([p[0][k] for p in parts]) for k in parts[0][0]}
            prompt = None if parts[0][1] is None else {k: torch.cat([p[1][k] for p in parts])
                                                       for k in parts[0][1]}
            loss = self.gradient_step(batch, prompt, groups=len(parts))
            self.progress["step"] += 1
            self.progress["losses"].append(loss)
            step = self.progress["step"]
            if step % 100 == 0 or step == c.pretrain_steps:
                setup.log(f"{self.name} pretrain step {step:>6}/{c.pretrain_steps} "
                          f"loss {np.mean(self.progress['losses'][-100:]):.5f}")
            if checkpoint is not None and step % c.checkpoint_every == 0:
                self.save(checkpoint)
        if checkpoint is not None:
            self.save(checkpoint)
        return {"pretrain_steps": float(self.progress["step"]),
                "pretrain_loss": float(np.mean(self.progress["losses"][-100:])),
                "pretrain_wall_s": time.perf_counter() - start}

    def sample(self, data: Dataset, scenario: Scenario, size: int):
        episodes = self.rng.integers(0, data.num_episodes, size)
        ends = self.rng.integers(0, scenario.horizon, size)
        batch = to_torch(windows(data, episodes, ends, self.config.context, scenario))
        return batch, None

    def gradient_step(self, batch: dict[str, torch.Tensor], prompt: dict[str, torch.Tensor] | None,
                      groups: int = 1) -> float:
        """One AdamW step on the action MSE; dropout draws from the agent's own generator."""
        self.model.train()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(torch.randint(0, 2**62, (1,), generator=self.torch_rng)))
            loss = self.loss(batch, prompt, groups)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"{self.name}: loss is {loss.item()} "
                                         f"at step {self.progress['step']}")
            self.optimizer.zero_grad()
            loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.model.eval()  # acting never drops out
        return loss.item()

    def loss(self, batch: dict[str, torch.Tensor], prompt: dict[str, torch.Tensor] | None,
             groups: int = 1) -> torch.Tensor:
        """Mean squared error over the real slots only (padding contributes nothing), averaged within
        each of `groups` equal parts of the batch (the training scenarios), then over them."""
        predicted = self.model(batch, prompt)
        real = (~batch["padding"]).float()[..., None].expand_as(predicted)
        error = ((predicted - batch["actions"]) ** 2 * real).unflatten(0, (groups, -1))
        return (error.flatten(1).sum(1) / real.unflatten(0, (groups, -1)).flatten(1).sum(1)).mean()

    # ------------------------------------------------------------------ deployment targets
    def set_targets(self, datasets: list[Dataset]) -> None:
        """The documented rule: the target return is `target_quantile` of the datasets' episode returns
        per present user (AoI grows with the number of users), times the target's expected users; the
        target cost is the same quantile of the datasets' episode energy, never above the budget."""
        per_user, energy = [], []
        for d in datasets:
            users = d.mask.sum(axis=2).mean(axis=1)
            per_user.append(d.rewards.sum(axis=1) / np.maximum(users, 1))
            energy.append(d.costs.sum(axis=1))
        q = self.config.target_quantile
        self.targets = {"return_per_user": float(np.quantile(np.concatenate(per_user), q)),
                        "cost_j": float(np.quantile(np.concatenate(energy), q))}

    def initial_targets(self, scenario: Scenario) -> tuple[float, float]:
        users = scenario.density if scenario.dynamic else scenario.num_users
        return (self.targets["return_per_user"] * users,
                min(self.targets["cost_j"], scenario.energy_budget_j))

    # ------------------------------------------------------------------ acting
    def begin_episode(self, obs: Observation) -> None:
        n, w = len(obs["uav"]), self.config.context
        k = self.scenario.max_users
        ret, cost = self.initial_targets(self.scenario)
        self.context = {"rtg": np.zeros((n, w)), "ctg": np.zeros((n, w)), "uav": np.zeros((n, w, 2)),
                        "users": np.zeros((n, w, k, 3)), "mask": np.zeros((n, w, k), bool),
                        "actions": np.zeros((n, w, 3)), "timesteps": np.zeros((n, w), np.int64),
                        "padding": np.ones((n, w), bool)}
        self.to_go = np.stack([np.full(n, ret), np.full(n, cost)], axis=1)
        self.slot = 0
        self.begin_prompts(n)

    def begin_prompts(self, num_envs: int) -> None:
        """APDT draws each env's prompt here; DT has none."""

    def prompt_batch(self) -> dict[str, torch.Tensor] | None:
        return None

    def _push_state(self, obs: Observation) -> None:
        c, scenario = self.context, self.scenario
        for key in c:
            c[key] = np.roll(c[key], -1, axis=1)
        c["users"][:, -1] = normalised_users(obs["users"], obs["mask"], scenario)
        c["mask"][:, -1] = obs["mask"]
        c["uav"][:, -1] = obs["uav"] / scenario.half_width_m
        c["rtg"][:, -1] = return_to_go_units(self.to_go[:, 0], scenario)
        c["ctg"][:, -1] = cost_to_go_units(self.to_go[:, 1], scenario)
        c["timesteps"][:, -1] = self.slot
        c["padding"][:, -1] = False
        c["actions"][:, -1] = 0.0  # not yet chosen; causal masking keeps it from the prediction

    def act(self, obs: Observation) -> np.ndarray:
        self._push_state(obs)
        with torch.no_grad():
            predicted = self.model.act(to_torch(self.context), self.prompt_batch())
        action = predicted[:, -1].numpy().astype(np.float64)
        self.context["actions"][:, -1] = action
        return action

    def observe(self, transition: Transition) -> None:
        """R-hat and C-hat are decremented by what the slot gave and cost."""
        self.to_go[:, 0] -= transition.reward
        self.to_go[:, 1] -= transition.cost
        self.slot += 1

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = module_arrays("model", self.model)
        opt_arrays, opt_values = optimizer_state("opt", self.optimizer)
        arrays.update(opt_arrays)
        arrays["torch_rng"] = generator_state(self.torch_rng)
        return arrays, {"optimizer": opt_values, "numpy_rng": self.rng.bit_generator.state,
                        "progress": self.progress, "targets": self.targets}

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        load_module("model", self.model, arrays)
        load_optimizer("opt", self.optimizer, arrays, values["optimizer"])
        load_generator_state(self.torch_rng, arrays["torch_rng"])
        self.rng.bit_generator.state = values["numpy_rng"]
        self.progress, self.targets = values["progress"], values["targets"]
