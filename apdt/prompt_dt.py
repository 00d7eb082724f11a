"""APDT as an agent: Algorithm 1 of the paper around the model of apdt/model.py.

Offline: every step, for each training scenario n a batch of windows from D_n and a K-slot prompt from
P_n (apdt.decision runs the loop). Online: each episode's prompts come from a FIFO buffer P' of K-slot
segments (capacity O = 500), filled first with pre-training prompts, then with the segments of its own
episodes as they end; R-hat and C-hat are decremented every slot; no gradient updates (the paper), unless
the online fine-tuning variant is switched on.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from apdt.checkpoint import save_arrays
from apdt.datasets import PROMPT_LEN, Dataset
from apdt.decision import DecisionAgent, SequenceConfig
from apdt.model import STATE_ENCODERS
from apdt.registry import Observation, PretrainSetup, Transition
from apdt.scenario import Scenario
from apdt.windows import Window, prompt_segments

PROMPT_SELECTIONS = ("uniform", "return")
FINETUNE_EPISODES = 20
"""Own episodes the online fine-tuning variant samples windows from."""


@dataclass(frozen=True)
class APDTConfig(SequenceConfig):
    may_be_zero: ClassVar[tuple[str, ...]] = (*SequenceConfig.may_be_zero, "online_finetune_steps")
    prompt: bool = True
    """Prepend a K-slot prompt (the paper); False is the no-prompt ablation (K = 0)."""
    cost_token: bool = True
    """Give every slot a cost-to-go token C-hat (the paper); False is the ablation without it."""
    state_encoder: str = "pooling"
    """'pooling' (the paper's attention pooling of the users) or 'flat' (ablation: DT's zero-padded
    flat state)."""
    prompt_buffer: int = 500
    """O: capacity of the online FIFO prompt buffer P'."""
    prompt_selection: str = "uniform"
    """'uniform' (the paper) or 'return' (variant: the segment with the highest return)."""
    online_finetune_steps: int = 0
    """Variant, off by default (the paper makes no online updates): gradient steps after each online
    episode on its own last 20 episodes, prompted from P'."""
    target_cost_kj: float = 0.0
    """The initial cost-to-go C(1) at deployment, in kJ (0: the documented rule, the datasets'
    `target_quantile` of episode energy, never above the budget)."""
    target_cost: float = 0.0
    """C(1) as a fraction of the target's energy budget (0: not set; at most one of the two is set)."""
    online_only: ClassVar[tuple[str, ...]] = (*SequenceConfig.online_only, "target_cost_kj", "target_cost")


@dataclass
class Prompt:
    """One entry of P': a K-slot segment and the sum of its rewards."""

    segment: Window  # fields without the batch axis: (K, ...)
    ret: float


class APDT(DecisionAgent):
    name = "apdt"
    config_cls = APDTConfig
    config: APDTConfig

    choices = {**DecisionAgent.choices, "prompt_selection": PROMPT_SELECTIONS,
               "state_encoder": STATE_ENCODERS}

    def __init__(self, config: APDTConfig, scenario: Scenario, seed: int) -> None:
        if config.target_cost_kj and config.target_cost:
            raise ValueError(f"apdt.config.target_cost={config.target_cost!r}: give target_cost_kj or "
                             "target_cost, not both")
        super().__init__(config, scenario, seed)
        self.prompts: collections.deque[Prompt] = collections.deque(maxlen=config.prompt_buffer)
        self.episode_prompt: Window | None = None
        self.recording: list[dict[str, np.ndarray]] = []
        self.attention: list[dict[str, np.ndarray]] = []
        self.own_episodes: list[Dataset] = []
        self.learning = True  # online it adapts P'; the harness turns this off to evaluate

    @property
    def uses_prompt(self) -> bool:  # type: ignore[override]
        return self.config.prompt

    @property
    def cost_token(self) -> bool:  # type: ignore[override]
        return self.config.cost_token

    @property
    def state_encoder(self) -> str:  # type: ignore[override]
        return self.config.state_encoder

    # ------------------------------------------------------------------ offline: Algorithm 1
    def sample_batch(self, data: Dataset, scenario: Scenario, size: int) -> tuple[Window, Window | None]:
        batch, _ = super().sample_batch(data, scenario, size)
        if not self.uses_prompt:
            return batch, None
        starts = data.prompts[self.rng.integers(0, len(data.prompts), size)]
        return batch, prompt_segments(data, starts, scenario)[0].to_torch()

    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        summary = super().pretrain(setup)
        self.prompts.clear()
        if not self.uses_prompt:
            return summary  # P' starts from the pre-training prompts, an equal share per scenario
        for path in setup.datasets.values():
            data = Dataset.load(path)
            share = self.config.prompt_buffer // len(setup.datasets)
            picks = self.rng.permutation(len(data.prompts))[:share]
            self.add_prompts(data, data.prompts[picks], data.scenario())
        return summary

    def add_prompts(self, data: Dataset, starts: np.ndarray, scenario: Scenario) -> None:
        """The segments of `data` at `starts` (P, 2) into P' (the oldest leave first when it is full)."""
        segments, returns = prompt_segments(data, starts, scenario)
        for i in range(len(starts)):
            self.prompts.append(Prompt(segments.row(i), float(returns[i])))

    def initial_targets(self, scenario: Scenario) -> tuple[float, float]:
        """R(1) by the documented rule; C(1) from `target_cost_kj` or `target_cost` where one is set (one
        pre-trained model then meets several budgets: the frontier, C9), else by the rule."""
        ret, cost = super().initial_targets(scenario)
        if self.config.target_cost_kj:
            cost = self.config.target_cost_kj * 1e3
        elif self.config.target_cost:
            cost = self.config.target_cost * scenario.energy_budget_j
        return ret, cost

    # ------------------------------------------------------------------ online: prompts from P'
    def prompts_at(self, picks) -> Window:
        return Window.stack([self.prompts[i].segment for i in picks]).to_torch()

    def begin_prompts(self, num_envs: int) -> None:
        self.recording, self.attention = [], []
        if not self.uses_prompt:
            return
        if not self.prompts:
            raise RuntimeError("apdt: no prompts (pre-train first, or load a pre-trained checkpoint)")
        if self.config.prompt_selection == "return":
            best = max(range(len(self.prompts)), key=lambda i: self.prompts[i].ret)
            picks = [best] * num_envs
        else:
            picks = self.rng.integers(0, len(self.prompts), num_envs)
        self.episode_prompt = self.prompts_at(picks)

    def prompt_batch(self) -> Window | None:
        return self.episode_prompt

    def act(self, obs: Observation) -> np.ndarray:
        output = self.predict(obs)
        if output.pooling is not None:
            self.attention.append({"weights": output.pooling[:, -1].numpy().copy(), "users": obs["users"],
                                   "mask": obs["mask"], "uav": obs["uav"]})
        return self.take(output)

    def observe(self, transition: Transition) -> None:
        obs = transition.obs
        self.recording.append({"uav": obs["uav"], "users": obs["users"], "mask": obs["mask"],
                               "actions": np.asarray(transition.action), "rewards": transition.reward,
                               "costs": transition.cost})
        super().observe(transition)

    def end_episode(self) -> dict[str, float]:
        """Its own episode's K-slot segments, with the returns and costs to go it actually had, enter
        P'. With the online fine-tuning variant it then takes gradient steps on its recent episodes,
        prompted from P'. With learning off (evaluation) or frozen (`apdt-frozen`: P' keeps its
        pre-training prompts) nothing changes."""
        if not self.learning or self.frozen:
            return {}
        episode = Dataset(**{k: np.stack([slot[k] for slot in self.recording], axis=1).astype(
            np.float32 if k != "mask" else bool) for k in self.recording[0]},
            prompts=np.zeros((0, 2), np.int64), meta={})
        first = np.arange(0, self.scenario.horizon - PROMPT_LEN + 1, PROMPT_LEN)
        for e in range(episode.num_episodes if self.uses_prompt else 0):
            self.add_prompts(episode, np.stack([np.full(len(first), e), first], axis=1), self.scenario)
        if self.config.online_finetune_steps == 0:
            return {}
        self.own_episodes = (self.own_episodes + [episode])[-FINETUNE_EPISODES:]

        def prompts(size: int) -> Window | None:
            if not self.uses_prompt:
                return None
            return self.prompts_at(self.rng.integers(0, len(self.prompts), size))
        return self.finetune(Dataset.concat(self.own_episodes), self.config.online_finetune_steps, prompts)

    # ------------------------------------------------------------------ interpretability
    def export_attention(self, path: str | Path, env: int = 0) -> str:
        """The latest episode's pooling weights per slot and user row, with the users (raw units) and
        the UAV they were computed from, as a pickle-free archive for the report."""
        if not self.attention:
            raise RuntimeError("apdt: no episode recorded yet")
        arrays = {k: np.stack([slot[k][env] for slot in self.attention]) for k in self.attention[0]}
        return save_arrays(path, arrays, {"algorithm": self.name, "env": env,
                                          "scenario": self.scenario.to_dict()})

    def artifacts(self, folder: Path) -> list[Path]:
        """A finished run keeps the pooling weights of its last episode (the report draws them)."""
        if not self.attention:  # the flat-state ablation has no pooling
            return []
        self.export_attention(folder / "attention.npz")
        return [folder / "attention.npz", folder / "attention.npz.json"]

    # ------------------------------------------------------------------ persistence
    def state(self):
        arrays, values = super().state()
        if self.prompts:
            stacked = Window.stack([p.segment for p in self.prompts])
            arrays.update({f"prompts.{k}": v for k, v in stacked.arrays().items()})
        values["prompt_returns"] = [p.ret for p in self.prompts]
        return arrays, values

    def restore(self, arrays, values) -> None:
        super().restore(arrays, values)
        self.prompts.clear()
        if values["prompt_returns"]:
            stacked = Window(**{k.removeprefix("prompts."): v for k, v in arrays.items()
                                if k.startswith("prompts.")})
            for i, ret in enumerate(values["prompt_returns"]):
                self.prompts.append(Prompt(stacked.row(i), ret))

