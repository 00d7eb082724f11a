"""DT, the conventional decision transformer (Chen et al. 2021) as the paper runs it: (R-hat, s, a)
tokens, zero-padded flat states, no cost token, no prompt. Pre-trained on the expert datasets; online,
after each of its own episodes it fine-tunes on an episode that a TD3-Lag agent generates in the target
scenario: the `td3-lag` row's own pre-trained model for the seed, still learning as that row does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from apdt import registry
from apdt.checkpoint import read_meta
from apdt.datasets import Dataset, record
from apdt.decision import DecisionAgent, SequenceConfig
from apdt.registry import Algorithm, PretrainSetup
from apdt.scenario import Scenario


@dataclass(frozen=True)
class DTConfig(SequenceConfig):
    may_be_zero: ClassVar[tuple[str, ...]] = (*SequenceConfig.may_be_zero, "finetune_steps")
    finetune_steps: int = 20
    """Gradient steps on the TD3-Lag episodes after each online episode (0: no fine-tuning)."""
    finetune_episodes: int = 20
    """FIFO of the most recent TD3-Lag episodes that fine-tuning samples from."""
    target_return: float = 0.0
    """R(1) at deployment as a multiple of the rule's value (the datasets' `target_quantile` of per-user
    returns times the users); returns are negative AoI sums, so below 1 asks for a lower AoI. 0 keeps
    the rule. DT's one target (it has no cost token): the frontier's reading of what a return target
    alone does to the energy."""
    online_only: ClassVar[tuple[str, ...]] = (*SequenceConfig.online_only, "target_return")


class DT(DecisionAgent):
    name = "dt"
    config_cls = DTConfig
    config: DTConfig
    builds_on = ("td3-lag",)
    """The helper is the `td3-lag` row's pre-trained model for the same seed and sweep config."""

    def __init__(self, config: DTConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.learning = config.finetune_steps > 0
        self.helper: Algorithm | None = None
        self.helper_episodes: list[Dataset] = []
        self.online_episode = 0
        self.replay: list[Dataset] | None = None
        """The `td3-lag` row's recorded online episodes for this (density, seed), taken in place of the
        helper's own (they are the same episodes: tested); None runs the helper live."""

    def initial_targets(self, scenario: Scenario) -> tuple[float, float]:
        """R(1) by the rule, scaled by `target_return` where it is set; C(1) as the rule has it (DT
        has no cost token: the value is carried, never embedded)."""
        ret, cost = super().initial_targets(scenario)
        return (ret * self.config.target_return if self.config.target_return else ret), cost

    def use_recordings(self, recordings: dict[str, list[Dataset]]) -> None:
        self.replay = recordings.get("td3-lag")

    def _make_helper(self, config: dict) -> Algorithm:
        return registry.make("td3-lag", config, scenario=self.scenario, seed=self.seed)

    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        summary = super().pretrain(setup)
        path = setup.models.get("td3-lag")
        if path is not None:  # without one DT can act, not fine-tune online
            self.helper = self._make_helper(read_meta(path)["config"])
            self.helper.load(path)
        return summary

    def state(self):
        """DT, its fine-tuning pool and, while it plays its helper live, the helper (a replaying DT never
        runs it: its checkpoints leave out the helper's ~190 MB replay buffer at the paper's sizes)."""
        arrays, values = super().state()
        values["helper"] = None
        if self.helper is not None and self.replay is None:
            helper_arrays, values["helper"] = self.helper.state()
            values["helper_config"] = dataclasses.asdict(self.helper.config)
            arrays.update({f"helper.{k}": v for k, v in helper_arrays.items()})
        values["online_episode"] = self.online_episode
        values["fifo_episodes"] = len(self.helper_episodes)  # the fine-tuning pool, for an exact resume
        if self.helper_episodes:
            pool = Dataset.concat(self.helper_episodes)
            arrays.update({f"fifo.{k}": getattr(pool, k) for k in Dataset.ARRAYS if k != "prompts"})
        return arrays, values

    def restore(self, arrays, values) -> None:
        super().restore({k: v for k, v in arrays.items() if not k.startswith(("helper.", "fifo."))}, values)
        if values["helper"] is not None:
            self.helper = self._make_helper(values["helper_config"])
            self.helper.restore({k[7:]: v for k, v in arrays.items() if k.startswith("helper.")},
                                values["helper"])
        self.online_episode = values["online_episode"]
        pool = Dataset(**{k: arrays[f"fifo.{k}"] for k in Dataset.ARRAYS if k != "prompts"},
                       prompts=np.zeros((0, 2), np.int64), meta={}) if values.get("fifo_episodes") else None
        self.helper_episodes = [] if pool is None else pool.split()

    def end_episode(self) -> dict[str, float]:
        """Fine-tune on the helper's episode in the target scenario (the paper's DT protocol). The helper
        learns online and meets episode j's users, exactly as the `td3-lag` row does: its episodes are
        that row's (tested). The frozen control (`dt-frozen`) never fine-tunes."""
        if not self.learning or self.frozen:
            return {}
        j = self.online_episode
        if self.replay is not None:  # the helper has not played: it could not take over from here
            if j >= len(self.replay):
                raise RuntimeError(f"dt: the td3-lag recording it replays has {len(self.replay)} episodes, "
                                   f"online episode {j + 1} needs more (recordings are of whole runs)")
            episode = self.replay[j]
        elif self.helper is None:
            raise RuntimeError("dt: no TD3-Lag helper to fine-tune on: pre-train with "
                               "PretrainSetup.models['td3-lag'] (that seed's td3-lag model), give it the "
                               "td3-lag row's recording (use_recordings), or set finetune_steps = 0 (a run "
                               "resumed from a replaying checkpoint whose recording is gone: run the sweep "
                               "again without --resume)")
        else:
            episode = record(self.helper, self.scenario, j + 1, self.seed, first_episode=j)[0][0]
        self.online_episode += 1
        self.helper_episodes = (self.helper_episodes + [episode])[-self.config.finetune_episodes:]
        return {**self.finetune(Dataset.concat(self.helper_episodes), self.config.finetune_steps),
                "helper_aoi": float(-episode.rewards.mean())}
