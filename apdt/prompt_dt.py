"""APDT: the attention-enhanced prompt decision transformer of the paper.

Tokens per slot (R-hat, C-hat, s, a), each kind with its own embedding. The state token pools the
present users' (x, y, AoI) by attention with the UAV position as the query,
    w = softmax_u((W_Q q)^T (W_K x_u) / sqrt(d_k)) over present users u,  pooled = sum_u w_u W_V x_u,
so the state has the same width for any number of users and absent rows get no weight. The user
component a3 comes from a pointer head over the users' rows (`apdt.decision.UserPointer`): the pooled
state cannot say which row holds which user, and a3 selects by row. A K = 5 slot
prompt of demonstration tokens, embedded by its own layers, is prepended. Offline: Algorithm 1 (a batch
from D_n and a prompt from P_n per training scenario). Online: prompts from a FIFO buffer P' of its own
recent K-slot segments (O = 500), starting from the pre-training prompts; no gradient updates.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from apdt.checkpoint import save_arrays
from apdt.datasets import PROMPT_LEN, Dataset
from apdt.decision import DecisionAgent, SequenceConfig, SequenceModel, UserPointer, to_torch, windows
from apdt.registry import Transition
from apdt.scenario import Scenario
from apdt.transformer import CausalTransformer, TransformerConfig


@dataclass(frozen=True)
class APDTConfig(SequenceConfig):
    d_k: int = 32
    """Width of the attention pooling's queries, keys and values."""
    prompt_buffer: int = 500
    """O: capacity of the online FIFO prompt buffer P'."""
    prompt_selection: str = "uniform"
    """'uniform' (the paper) or 'return' (variant: the segment with the highest return)."""
    pointer_act: str = "argmax"
    """How a3 is acted on: 'argmax' (the bin centre of the row the pointer weights most) or
    'expectation' (the weighted mean of the bin centres that the MSE trains)."""
    online_finetune_steps: int = 0
    """Variant, off by default (the paper makes no online updates): gradient steps after each online
    episode on its own last 20 episodes, prompted from P'."""


class UserPooling(nn.Module):
    """Masked attention pooling of users with the UAV as the query; keeps its last weights."""

    def __init__(self, d_k: int) -> None:
        super().__init__()
        self.w_q = nn.Linear(2, d_k, bias=False)
        self.w_k = nn.Linear(3, d_k, bias=False)
        self.w_v = nn.Linear(3, d_k, bias=False)
        self.scale = 1.0 / math.sqrt(d_k)

    def forward(self, uav: torch.Tensor, users: torch.Tensor, mask: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Pooled state (..., d_k) and the weights (..., K_max), zero for absent rows."""
        scores = torch.einsum("...d,...kd->...k", self.w_q(uav), self.w_k(users)) * self.scale
        scores = scores.masked_fill(~mask, float("-inf"))
        weights = torch.softmax(scores, dim=-1).nan_to_num(0.0)  # nobody present: all zero
        return torch.einsum("...k,...kd->...d", weights, self.w_v(users)), weights


class SlotEmbedding(nn.Module):
    """(R-hat, C-hat, s, a) of a slot -> 4 tokens; one instance for the window, one for the prompt."""

    def __init__(self, d_model: int, d_k: int, horizon: int) -> None:
        super().__init__()
        self.rtg, self.ctg = nn.Linear(1, d_model), nn.Linear(1, d_model)
        self.state, self.uav = nn.Linear(d_k, d_model), nn.Linear(2, d_model)
        self.action = nn.Linear(3, d_model)
        self.time = nn.Embedding(horizon + 1, d_model)

    def forward(self, b: dict[str, torch.Tensor], pooled: torch.Tensor) -> torch.Tensor:
        t = self.time(b["timesteps"])
        tokens = [self.rtg(b["rtg"][..., None]), self.ctg(b["ctg"][..., None]),
                  self.state(pooled) + self.uav(b["uav"]), self.action(b["actions"])]
        stacked = torch.stack([x + t for x in tokens], dim=2)  # (B, W, 4, d)
        return stacked.flatten(1, 2)


class APDTModel(SequenceModel):
    def __init__(self, config: APDTConfig, transformer: TransformerConfig, horizon: int) -> None:
        super().__init__()
        self.pool = UserPooling(config.d_k)
        self.embed = SlotEmbedding(config.d_model, config.d_k, horizon)
        self.embed_prompt = SlotEmbedding(config.d_model, config.d_k, horizon)
        self.ln = nn.LayerNorm(config.d_model)
        self.transformer = CausalTransformer(transformer)
        self.head = nn.Linear(config.d_model, 2)
        self.pointer = UserPointer(config.d_model, config.d_k)
        self.act_argmax = config.pointer_act == "argmax"
        self.last_weights: torch.Tensor | None = None
        """The window's pooling weights of the latest call, (B, W, K_max), for interpretability."""

    def forward(self, batch: dict[str, torch.Tensor], prompt: dict[str, torch.Tensor] | None = None
                ) -> torch.Tensor:
        pooled, weights = self.pool(batch["uav"], batch["users"], batch["mask"])
        self.last_weights = weights.detach()
        tokens = self.embed(batch, pooled)
        padding = batch["padding"].repeat_interleave(4, dim=1)
        if prompt is not None:
            prompt_tokens = self.embed_prompt(prompt, self.pool(prompt["uav"], prompt["users"],
                                                                 prompt["mask"])[0])
            tokens = torch.cat([prompt_tokens, tokens], dim=1)
            padding = torch.cat([torch.zeros(prompt_tokens.shape[:2], dtype=torch.bool), padding], 1)
        hidden = self.transformer(self.ln(tokens), padding)
        state = hidden[:, -batch["rtg"].shape[1] * 4:].unflatten(1, (-1, 4))[:, :, 2]
        a3 = self.user_component(self.pointer(state, batch["users"]), batch["mask"])
        return torch.cat([torch.tanh(self.head(state)), a3], dim=-1)  # predict a from the state token


class APDT(DecisionAgent):
    name = "apdt"
    config_cls = APDTConfig
    config: APDTConfig
    uses_prompt = True
    tokens_per_slot = 4

    def __init__(self, config: APDTConfig, scenario: Scenario, seed: int) -> None:
        if config.prompt_selection not in ("uniform", "return"):
            raise ValueError(f"apdt.config.prompt_selection={config.prompt_selection!r}: "
                             "must be 'uniform' or 'return'")
        if config.pointer_act not in ("argmax", "expectation"):
            raise ValueError(f"apdt.config.pointer_act={config.pointer_act!r}: "
                             "must be 'argmax' or 'expectation'")
        super().__init__(config, scenario, seed)
        self.prompts: collections.deque = collections.deque(maxlen=config.prompt_buffer)
        self.recording: list[dict[str, np.ndarray]] = []
        self.attention: list[dict[str, np.ndarray]] = []
        self.own_episodes: list[Dataset] = []
        self.learning = config.online_finetune_steps > 0

    def build_model(self) -> APDTModel:
        return APDTModel(self.config, self.transformer_config, self.scenario.horizon)

    # ------------------------------------------------------------------ offline: Algorithm 1
    def sample(self, data: Dataset, scenario: Scenario, size: int):
        batch, _ = super().sample(data, scenario, size)
        rows = data.prompts[self.rng.integers(0, len(data.prompts), size)]
        prompt = windows(data, rows[:, 0], rows[:, 1] + PROMPT_LEN - 1, PROMPT_LEN, scenario)
        return batch, to_torch(prompt)

    def pretrain(self, setup):
        summary = super().pretrain(setup)
        self.prompts.clear()  # P' starts from the pre-training prompts
        for path in setup.datasets.values():
            data = Dataset.load(path)
            scenario = data.scenario()
            share = self.config.prompt_buffer // len(setup.datasets)
            picks = self.rng.permutation(len(data.prompts))[:share]
            for e, t in data.prompts[picks]:
                seg = windows(data, np.array([e]), np.array([t + PROMPT_LEN - 1]), PROMPT_LEN, scenario)
                self.prompts.append({k: v[0] for k, v in seg.items()} | {
                    "return": float(data.rewards[e, t:t + PROMPT_LEN].sum())})
        return summary

    # ------------------------------------------------------------------ online: prompts from P'
    def begin_prompts(self, num_envs: int) -> None:
        if not self.prompts:
            raise RuntimeError("apdt: no prompts (pre-train first, or load a pre-trained checkpoint)")
        if self.config.prompt_selection == "return":
            best = max(range(len(self.prompts)), key=lambda i: self.prompts[i]["return"])
            picks = [best] * num_envs
        else:
            picks = self.rng.integers(0, len(self.prompts), num_envs)
        self._prompt = self._prompt_tensors(picks)
        self.recording, self.attention = [], []

    def _prompt_tensors(self, picks) -> dict[str, torch.Tensor]:
        chosen = [self.prompts[i] for i in picks]
        return to_torch({k: np.stack([p[k] for p in chosen]) for k in chosen[0] if k != "return"})

    def prompt_batch(self) -> dict[str, torch.Tensor]:
        return self._prompt

    def observe(self, transition: Transition) -> None:
        obs = transition.obs
        self.recording.append({"uav": obs["uav"], "users": obs["users"], "mask": obs["mask"],
                               "actions": np.asarray(transition.action), "rewards": transition.reward,
                               "costs": transition.cost})
        self.attention.append({"weights": self.model.last_weights[:, -1].numpy().copy(),
                               "users": obs["users"], "mask": obs["mask"], "uav": obs["uav"]})
        super().observe(transition)

    def end_episode(self) -> dict[str, float]:
        """Its own episode's K-slot segments, with the returns and costs to go it actually had, enter
        P' (oldest out first). With the online fine-tuning variant it then takes gradient steps on its
        recent episodes, prompted from P'."""
        episode = Dataset(**{k: np.stack([slot[k] for slot in self.recording], axis=1).astype(
            np.float32 if k != "mask" else bool) for k in self.recording[0]},
            prompts=np.zeros((0, 2), np.int64), meta={})
        starts = np.arange(0, self.scenario.horizon - PROMPT_LEN + 1, PROMPT_LEN)
        for e in range(episode.num_episodes):
            segs = windows(episode, np.full(len(starts), e), starts + PROMPT_LEN - 1, PROMPT_LEN,
                           self.scenario)
            for i, start in enumerate(starts):
                self.prompts.append({k: v[i] for k, v in segs.items()} | {
                    "return": float(episode.rewards[e, start:start + PROMPT_LEN].sum())})
        if self.config.online_finetune_steps == 0:
            return {}
        self.own_episodes = (self.own_episodes + [episode])[-20:]
        pool = Dataset.concat(self.own_episodes)
        losses = []
        for _ in range(self.config.online_finetune_steps):
            batch, _ = DecisionAgent.sample(self, pool, self.scenario, self.config.batch_size)
            picks = self.rng.integers(0, len(self.prompts), self.config.batch_size)
            losses.append(self.gradient_step(batch, self._prompt_tensors(picks)))
        return {"loss": float(np.mean(losses))}

    # ------------------------------------------------------------------ interpretability
    def export_attention(self, path: str | Path, env: int = 0) -> str:
        """The latest episode's pooling weights per slot and user row, with the users (raw units) and
        the UAV they were computed from, as a pickle-free archive for the report."""
        if not self.attention:
            raise RuntimeError("apdt: no episode recorded yet")
        arrays = {k: np.stack([slot[k][env] for slot in self.attention]) for k in self.attention[0]}
        return save_arrays(path, arrays, {"algorithm": self.name, "env": env,
                                          "scenario": self.scenario.to_dict()})

    def state(self):
        arrays, values = super().state()
        keys = [k for k in (self.prompts[0] if self.prompts else {}) if k != "return"]
        for k in keys:
            arrays[f"prompts.{k}"] = np.stack([p[k] for p in self.prompts])
        values["prompt_returns"] = [p["return"] for p in self.prompts]
        return arrays, values

    def restore(self, arrays, values) -> None:
        super().restore(arrays, values)
        self.prompts.clear()
        keys = [k[8:] for k in arrays if k.startswith("prompts.")]
        for i, ret in enumerate(values["prompt_returns"]):
            self.prompts.append({k: arrays[f"prompts.{k}"][i] for k in keys} | {"return": ret})

    def artifacts(self, folder: Path) -> list[Path]:
        """A finished run keeps the pooling weights of its last episode (the report draws them)."""
        self.export_attention(folder / "attention.npz")
        return [folder / "attention.npz", folder / "attention.npz.json"]
