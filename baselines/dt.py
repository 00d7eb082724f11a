"""DT, the conventional decision transformer (Chen et al. 2021) as the paper runs it: (R-hat, s, a)
tokens, zero-padded flat states, no cost token, no prompt. Pre-trained on the expert datasets; online,
after each of its own episodes it fine-tunes on an episode that a TD3-Lag agent (pre-trained in the same
training scenarios, still learning) generates in the target scenario.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from apdt import registry
from apdt.datasets import Dataset, collect
from apdt.decision import DecisionAgent, SequenceConfig, SequenceModel, UserPointer, to_torch, windows
from apdt.features import flat_dim
from apdt.registry import PretrainSetup
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.transformer import CausalTransformer, TransformerConfig


@dataclass(frozen=True)
class DTConfig(SequenceConfig):
    finetune_steps: int = 20
    """Gradient steps on the TD3-Lag episodes after each online episode (0: no fine-tuning)."""
    finetune_episodes: int = 20
    """FIFO of the most recent TD3-Lag episodes that fine-tuning samples from."""
    pointer: bool = False
    """Variant, off by default (the conventional DT has one tanh output for a3): choose the user with
    APDT's pointer head over the rows (`apdt.decision.UserPointer`) and act on its top row."""
    helper_pretrain_episodes: int = 960
    """Pre-training budget of the TD3-Lag agent that generates the fine-tuning episodes."""


class DTModel(SequenceModel):
    def __init__(self, obs_dim: int, config: DTConfig, transformer: TransformerConfig, horizon: int
                 ) -> None:
        super().__init__()
        d = config.d_model
        self.rtg, self.state, self.action = nn.Linear(1, d), nn.Linear(obs_dim, d), nn.Linear(3, d)
        self.time = nn.Embedding(horizon + 1, d)
        self.ln = nn.LayerNorm(d)
        self.transformer = CausalTransformer(transformer)
        self.pointer = UserPointer(d, d_k=32) if config.pointer else None
        self.head = nn.Linear(d, 3 if self.pointer is None else 2)

    def forward(self, batch, prompt=None):
        flat = torch.cat([batch["uav"], batch["users"].flatten(2)], dim=2)  # zero-padded flat state
        t = self.time(batch["timesteps"])
        tokens = torch.stack([self.rtg(batch["rtg"][..., None]) + t, self.state(flat) + t,
                              self.action(batch["actions"]) + t], dim=2).flatten(1, 2)
        hidden = self.transformer(self.ln(tokens), batch["padding"].repeat_interleave(3, dim=1))
        state = hidden.unflatten(1, (-1, 3))[:, :, 1]
        if self.pointer is None:
            return torch.tanh(self.head(state))
        return torch.cat([torch.tanh(self.head(state)),
                          self.user_component(self.pointer(state, batch["users"]), batch["mask"])], dim=-1)


class DT(DecisionAgent):
    name = "dt"
    config_cls = DTConfig
    config: DTConfig
    tokens_per_slot = 3

    def __init__(self, config: DTConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.learning = config.finetune_steps > 0
        self.helper = registry.make("td3-lag", {"pretrain_episodes": config.helper_pretrain_episodes,
                                                "pretrain_min_episodes": min(
                                                    480, config.helper_pretrain_episodes)},
                                    scenario=scenario, seed=seed)
        self.helper_episodes: list[Dataset] = []
        self.online_episode = 0

    def build_model(self) -> DTModel:
        return DTModel(flat_dim(self.scenario), self.config, self.transformer_config, self.scenario.horizon)

    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        summary = super().pretrain(setup)
        scenarios = tuple(Dataset.load(p).scenario() for p in setup.datasets.values())
        checkpoint = None if setup.checkpoint is None else Path(f"{setup.checkpoint}.td3-lag.npz")
        helper = self.helper.pretrain(dataclasses.replace(setup, scenarios=scenarios, checkpoint=checkpoint))
        return {**summary, **{f"helper_{k}": v for k, v in helper.items()}}

    def state(self):
        arrays, values = super().state()
        helper_arrays, values["helper"] = self.helper.state()
        arrays.update({f"helper.{k}": v for k, v in helper_arrays.items()})
        values["online_episode"] = self.online_episode
        return arrays, values

    def restore(self, arrays, values) -> None:
        super().restore({k: v for k, v in arrays.items() if not k.startswith("helper.")}, values)
        self.helper.restore({k[7:]: v for k, v in arrays.items() if k.startswith("helper.")},
                            values["helper"])
        self.online_episode = values["online_episode"]

    def end_episode(self) -> dict[str, float]:
        """Fine-tune on a fresh TD3-Lag episode in the target scenario (the paper's DT protocol)."""
        if not self.learning:
            return {}
        seed = derive_seed(self.seed, "env:dt-helper") + self.online_episode
        self.online_episode += 1
        episode = collect(self.helper, self.scenario, self.scenario.horizon, seed=seed, noise_std=0.0,
                          num_envs=1, prompts=0, in_budget_only=False)
        self.helper_episodes = (self.helper_episodes + [episode])[-self.config.finetune_episodes:]
        pool = Dataset.concat(self.helper_episodes)
        losses = []
        for _ in range(self.config.finetune_steps):
            batch = to_torch(windows(pool, self.rng.integers(0, pool.num_episodes, self.config.batch_size),
                                     self.rng.integers(0, self.scenario.horizon, self.config.batch_size),
                                     self.config.context, self.scenario))
            losses.append(self.gradient_step(batch, None))
        return {"loss": float(np.mean(losses)) if losses else 0.0,
                "helper_aoi": float(-episode.rewards.mean())}
