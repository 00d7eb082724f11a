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

from apdt import registry
from apdt.datasets import Dataset, collect
from apdt.decision import DecisionAgent, SequenceConfig
from apdt.registry import PretrainSetup
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.windows import sample_windows


@dataclass(frozen=True)
class DTConfig(SequenceConfig):
    finetune_steps: int = 20
    """Gradient steps on the TD3-Lag episodes after each online episode (0: no fine-tuning)."""
    finetune_episodes: int = 20
    """FIFO of the most recent TD3-Lag episodes that fine-tuning samples from."""
    helper_pretrain_episodes: int = 960
    """Pre-training budget of the TD3-Lag agent that generates the fine-tuning episodes."""


class DT(DecisionAgent):
    name = "dt"
    config_cls = DTConfig
    config: DTConfig

    def __init__(self, config: DTConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.learning = config.finetune_steps > 0
        self.helper = registry.make("td3-lag", {"pretrain_episodes": config.helper_pretrain_episodes,
                                                "pretrain_min_episodes": min(
                                                    480, config.helper_pretrain_episodes)},
                                    scenario=scenario, seed=seed)
        self.helper_episodes: list[Dataset] = []
        self.online_episode = 0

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
            batch = sample_windows(pool, self.rng, self.config.batch_size, self.config.context, self.scenario)
            losses.append(self.gradient_step(batch, None))
        return {"loss": float(np.mean(losses)) if losses else 0.0,
                "helper_aoi": float(-episode.rewards.mean())}
