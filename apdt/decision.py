"""What DT and APDT share as agents: the offline pre-training loop on the expert datasets (Algorithm 1,
offline), the online fine-tuning loop (DT's protocol; APDT's variant), the deployment-time targets R-hat
and C-hat and their decrement, and acting from a context window. The models are in apdt/model.py;
the windows they read in apdt/windows.py.

Subclasses say what a slot is made of (`state_encoder`, `cost_token`, `uses_prompt`) and where prompts
come from (`sample_batch`, `prompt_batch`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from apdt.datasets import PROMPT_LEN, Dataset
from apdt.env.actions import snap_user_component
from apdt.extension import REPRESENTATIONS, relative_loss
from apdt.features import cost_to_go_units, flat_dim, normalised_users, return_to_go_units
from apdt.model import EXTENSION, USER_HEADS, DecisionModel, ModelOutput, slot_tokens
from apdt.registry import Algorithm, Observation, PretrainSetup, Transition
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.torch_state import load_parts_state, parts_state
from apdt.transformer import TransformerConfig
from apdt.windows import Window, sample_windows

POINTER_ACTS = ("argmax", "expectation")
LR_DECAYS = ("none", "cosine")
LR_FLOOR = 0.1
"""The cosine schedule's last learning rate, as a share of lr."""
HELDOUT_WINDOWS = 64
"""Held-out windows per training scenario, drawn once: the same ones at every measurement."""


def schedule(step: int, steps: int, warmup: int = 0, decay: str = "cosine") -> float:
    """The learning rate of step `step` (from 0) of `steps` as a share of the configured one: a linear
    warm-up over `warmup` steps, then constant (`none`) or a half cosine down to LR_FLOOR (`cosine`)."""
    if step < warmup:
        return (step + 1) / warmup
    if decay == "cosine":
        done = min(1.0, (step - warmup) / max(1, steps - warmup))
        return LR_FLOOR + (1.0 - LR_FLOOR) * 0.5 * (1.0 + math.cos(math.pi * done))
    return 1.0


def lr_factor(step: int, c: SequenceConfig) -> float:
    """DT's and APDT's pre-training schedule (`schedule` with their config)."""
    return schedule(step, c.pretrain_steps, c.warmup_steps, c.lr_decay)


def holdout_split(data: Dataset, share: float, rng: np.random.Generator) -> tuple[Dataset, Dataset | None]:
    """(training episodes, held-out episodes) of `data`: round(share x episodes) of them, at least one, drawn
    by `rng`, never all; `data` itself and None when share is 0."""
    if share <= 0:
        return data, None
    count = min(data.num_episodes - 1, max(1, round(share * data.num_episodes)))
    if count < 1:
        raise ValueError(f"holdout={share}: a dataset of {data.num_episodes} episode(s) cannot hold one out")
    held = np.zeros(data.num_episodes, dtype=bool)
    held[rng.permutation(data.num_episodes)[:count]] = True
    return data.episodes(np.flatnonzero(~held)), data.episodes(np.flatnonzero(held))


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
    user_head: str = "scalar"
    """'scalar' (the paper: a3 from the tanh action head) or 'pointer' (this suite's extension: scores
    over the present users' rows; apdt/model.py)."""
    d_k: int = 32
    """Width of the pointer head's queries and keys (APDT: also of the attention pooling)."""
    pointer_act: str = "argmax"
    """With the pointer head, how a3 is acted on: 'argmax' (the bin centre of the most weighted row) or
    'expectation' (the row that the weighted mean of the bin centres, what the MSE trains, falls in, at
    its centre)."""
    online_learning: bool = True
    """False: the frozen control online (`<method>-frozen`): no fine-tuning, and APDT's prompt buffer
    keeps only its pre-training prompts."""
    holdout: float = 0.0
    """Share of each training dataset's episodes held out of pre-training; the action loss on a fixed
    set of their windows is measured every `eval_every` steps, the curve a budget is read from (0: every
    episode trains and nothing is measured, as in protocol 6)."""
    eval_every: int = 100
    """Steps between two measurements of the held-out loss (and of the training loss since the last)."""
    warmup_steps: int = 0
    """Pre-training steps of linear learning-rate warm-up, from lr / warmup_steps to lr (0: none)."""
    lr_decay: str = "none"
    """'none' (a constant lr) or 'cosine': after the warm-up the lr falls along a half cosine to
    LR_FLOOR x lr at pretrain_steps. Online fine-tuning steps at `finetune_lr` (or lr where it is 0)."""
    representation: str = "paper"
    """'paper' (the state and action as the paper writes them: `state_encoder`, `user_head`) or
    'extension' (this suite's, apdt/extension.py: a set encoder over relative, scale-free and ordinal user
    features, a pointer and a move relative to the pointed user; the rows `dt-ext`, `apdt-ext`)."""
    target_behaviour: str = ""
    """R(1) from one behaviour of a mixture (its `episode_policy`): that behaviour's mean episode return
    per user in the datasets, times the target's users, in place of the rule ('' keeps the rule). With
    `teacher`, the positive control "DT on the mixture, deployed at one behaviour's return"."""
    teacher: str = ""
    """The row a control deployed at `target_behaviour` must come within 10 % of (the report's controls
    table); '' none."""
    finetune_lr: float = 0.0
    """AdamW step size of online fine-tuning (0: `lr`, as before this field). A model pre-trained at a
    large lr to the end of a decaying schedule would otherwise fine-tune at the schedule's peak."""
    list_in_view: bool = False
    """With `representation = "extension"`: every user's encoding and the state also read the paper's flat
    state, the list as it is laid out (BC's field of the same name; docs/sequence_models.md)."""
    online_only: ClassVar[tuple[str, ...]] = ("online_learning", "target_behaviour", "teacher", "finetune_lr")
    may_be_zero: ClassVar[tuple[str, ...]] = ("warmup_steps",)
    added_later: ClassVar[tuple[str, ...]] = ("holdout", "eval_every", "warmup_steps", "lr_decay",
                                              "representation", "target_behaviour", "teacher", "finetune_lr",
                                              "list_in_view")
    """Left out of the run's and the model's identity while at their defaults (protocol 6's numbers)."""


def action_mse(predicted: torch.Tensor, batch: Window, groups: int = 1) -> torch.Tensor:
    """Mean squared error of `predicted` (B, W, 3) against the batch's actions over the real slots only
    (padding contributes nothing), averaged within each of `groups` equal parts of the batch (the training
    scenarios), then over them."""
    real = (~batch.padding).float()[..., None].expand_as(predicted)
    error = ((predicted - batch.actions) ** 2 * real).unflatten(0, (groups, -1))
    return (error.flatten(1).sum(1) / real.unflatten(0, (groups, -1)).flatten(1).sum(1)).mean()


def real_slot_mean(per_slot: torch.Tensor, batch: Window, groups: int = 1) -> torch.Tensor:
    """A (B, W) loss averaged as `action_mse` averages: over the real slots within each of `groups` parts,
    then over the parts."""
    real = (~batch.padding).float()
    return ((per_slot * real).unflatten(0, (groups, -1)).flatten(1).sum(1)
            / real.unflatten(0, (groups, -1)).flatten(1).sum(1)).mean()


class DecisionAgent(Algorithm):
    """Life cycle of a decision transformer; subclasses build the model and decide about prompts."""

    config: SequenceConfig
    uses_datasets = True
    # what a slot is made of (DT's settings; APDT reads them from its config): apdt/model.py
    state_encoder = "flat"
    cost_token = False
    uses_prompt = False

    choices: ClassVar[dict[str, tuple[str, ...]]] = {"user_head": USER_HEADS, "pointer_act": POINTER_ACTS,
                                                     "lr_decay": LR_DECAYS,
                                                     "representation": REPRESENTATIONS}
    shares: ClassVar[tuple[str, ...]] = ("holdout",)

    @classmethod
    def check_config(cls, config: Any) -> None:
        super().check_config(config)
        if config.list_in_view and config.representation != "extension":
            raise ValueError(f"{cls.name}.config.list_in_view=True: only with representation = 'extension'")

    def __init__(self, config: SequenceConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        torch.set_num_threads(config.torch_threads)
        self.rng = np.random.default_rng(derive_seed(seed, f"sample:{self.name}"))
        self.torch_rng = torch.Generator().manual_seed(derive_seed(seed, f"torch:{self.name}"))
        self.transformer_config = TransformerConfig(
            d_model=config.d_model, layers=config.layers, heads=config.heads, dropout=config.dropout,
            max_tokens=len(slot_tokens(self.cost_token)) * (config.context
                                                            + (PROMPT_LEN if self.uses_prompt else 0)))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(seed, f"torch-init:{self.name}"))
            self.model = self.build_model().eval()
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=config.lr,
                                           weight_decay=config.weight_decay, foreach=True)
        self.progress: dict[str, Any] = {"step": 0, "losses": [], "curves": {"train": [], "heldout": []}}
        self.targets = {"return_per_user": -1.0, "cost_j": scenario.energy_budget_j}
        self.context = Window.empty(0, config.context, scenario.max_users)
        self.finetune_seconds = 0.0
        self.prompt_tokens: torch.Tensor | None = None  # the episode's prompt, embedded once for its slots

    def build_model(self) -> DecisionModel:
        c = self.config
        extension = c.representation == "extension"
        return DecisionModel(d_model=c.d_model, d_k=c.d_k,
                             user_head=EXTENSION[1] if extension else c.user_head,
                             state_encoder=EXTENSION[0] if extension else self.state_encoder,
                             cost_token=self.cost_token, list_in_view=c.list_in_view,
                             prompt=self.uses_prompt, flat_dim=flat_dim(self.scenario),
                             horizon=self.scenario.horizon, transformer=self.transformer_config)

    # ------------------------------------------------------------------ offline pre-training
    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        """Algorithm 1, offline: every step, for each training scenario n a batch from D_n (and for
        APDT a prompt from P_n); MSE on the actions of real (not padded) slots."""
        if not setup.datasets:
            raise ValueError(f"{self.name}: pre-training needs the expert datasets (apdt collect)")
        data = {name: Dataset.load(path) for name, path in setup.datasets.items()}
        scenarios = {name: d.scenario() for name, d in data.items()}
        self.set_targets(list(data.values()))
        c = self.config
        split = {name: holdout_split(d, c.holdout, self.holdout_rng(name))
                 for name, d in data.items()}
        train = {name: part for name, (part, _) in split.items()}
        probe = self.heldout_probe({name: held for name, (_, held) in split.items()}, scenarios)
        checkpoint = self.resume(setup.checkpoint)
        if self.resumed_from:
            setup.log(f"{self.name}: resumed at step {self.progress['step']} from {checkpoint}")
        curves = self.progress.setdefault("curves", {"train": [], "heldout": []})
        if probe is not None and not curves["heldout"]:  # where the untrained model starts
            curves["heldout"].append([0, self.heldout_loss(*probe)])
        scheduled = c.warmup_steps > 0 or c.lr_decay != "none"
        start = time.perf_counter()
        while self.progress["step"] < c.pretrain_steps:
            if scheduled:
                self.set_lr(c.lr * lr_factor(self.progress["step"], c))
            loss = self.gradient_step(*self.training_batch(train, scenarios), groups=len(train))
            self.progress["step"] += 1
            self.progress["losses"].append(loss)
            step = self.progress["step"]
            if probe is not None and (step % c.eval_every == 0 or step == c.pretrain_steps):
                since = curves["train"][-1][0] if curves["train"] else 0
                curves["train"].append([step, float(np.mean(self.progress["losses"][since - step:]))])
                curves["heldout"].append([step, self.heldout_loss(*probe)])
            if step % 100 == 0 or step == c.pretrain_steps:
                measured = probe is not None and curves["heldout"] and curves["heldout"][-1][0] == step
                held = f", held-out {curves['heldout'][-1][1]:.5f}" if measured else ""
                setup.log(f"{self.name} pretrain step {step:>6}/{c.pretrain_steps} "
                          f"loss {np.mean(self.progress['losses'][-100:]):.5f}{held}")
            if checkpoint is not None and step % c.checkpoint_every == 0:
                self.checkpoint(checkpoint, start)
        if scheduled:
            self.set_lr(c.lr)  # where the optimizer stood before the schedule (`finetune` sets its own)
        if checkpoint is not None:
            self.checkpoint(checkpoint, start)
        summary = {"pretrain_steps": float(self.progress["step"]),
                   "pretrain_loss": float(np.mean(self.progress["losses"][-100:])),
                   "pretrain_wall_s": self.wall_s(start)}
        if curves["heldout"]:
            summary["pretrain_heldout_loss"] = float(curves["heldout"][-1][1])
        return summary

    def holdout_rng(self, dataset: str) -> np.random.Generator:
        return np.random.default_rng(derive_seed(self.seed, f"holdout:{dataset}"))

    def set_lr(self, lr: float) -> None:
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def heldout_probe(self, heldout: dict[str, Dataset | None], scenarios: dict[str, Scenario]
                      ) -> tuple[Window, Window | None, int] | None:
        """The fixed held-out windows (and prompts) of every training scenario, drawn once from a stream of
        their own, so that measuring never moves the training's random draws; None without a holdout."""
        if any(d is None for d in heldout.values()):
            return None
        saved, self.rng = self.rng, np.random.default_rng(derive_seed(self.seed, f"heldout:{self.name}"))
        try:
            parts = [self.sample_batch(d, scenarios[name], HELDOUT_WINDOWS) for name, d in heldout.items()]
        finally:
            self.rng = saved
        prompt = None if parts[0][1] is None else Window.cat([p for _, p in parts])
        return Window.cat([w for w, _ in parts]), prompt, len(parts)

    def heldout_loss(self, batch: Window, prompt: Window | None, groups: int) -> float:
        """The action MSE on the held-out windows, without dropout and without a gradient."""
        training = self.model.training
        self.model.eval()
        try:
            with torch.no_grad():
                return float(self.loss(batch, prompt, groups).item())
        finally:
            self.model.train(training)

    def training_batch(self, data: dict[str, Dataset], scenarios: dict[str, Scenario]
                       ) -> tuple[Window, Window | None]:
        """One step's batch: `batch_size` windows (and prompts) per training scenario, side by side, so
        that one forward pass serves them all and the loss can average per scenario."""
        parts = [self.sample_batch(d, scenarios[name], self.config.batch_size) for name, d in data.items()]
        prompt = None if parts[0][1] is None else Window.cat([prompt for _, prompt in parts])
        return Window.cat([window for window, _ in parts]), prompt

    def sample_batch(self, data: Dataset, scenario: Scenario, size: int) -> tuple[Window, Window | None]:
        """A training batch of `size` windows from `data`, and its prompts (None: the model has none)."""
        return sample_windows(data, self.rng, size, self.config.context, scenario), None

    def gradient_step(self, batch: Window, prompt: Window | None, groups: int = 1) -> float:
        """One AdamW step on the action MSE; dropout draws from the agent's own generator. The model
        drops out during the step and not after it (a loop of steps may switch it once around them)."""
        switch = not self.model.training
        if switch:
            self.model.train()
        try:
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
        finally:
            if switch:
                self.model.eval()  # acting never drops out
        return loss.item()

    def finetune(self, pool: Dataset, steps: int,
                 prompts: Callable[[int], Window | None] = lambda size: None) -> dict[str, float]:
        """Online fine-tuning: `steps` gradient steps on windows of `pool` (each batch's prompts, if the
        model takes them, from `prompts(batch_size)`, drawn after its windows); returns the mean loss and
        adds the seconds taken to its 'finetune' clock."""
        start, losses = time.perf_counter(), []
        if self.config.finetune_lr:
            self.set_lr(self.config.finetune_lr)
        self.model.train()  # once for all the steps, not per step
        try:
            for _ in range(steps):
                batch = sample_windows(pool, self.rng, self.config.batch_size, self.config.context,
                                       self.scenario)
                losses.append(self.gradient_step(batch, prompts(self.config.batch_size)))
        finally:
            self.model.eval()
        self.finetune_seconds += time.perf_counter() - start
        return {"loss": float(np.mean(losses)) if losses else 0.0}

    def online_clocks(self) -> dict[str, float]:
        """Seconds of online fine-tuning in this process, once it has fine-tuned."""
        return {"finetune": self.finetune_seconds} if self.finetune_seconds else {}

    def loss(self, batch: Window, prompt: Window | None, groups: int = 1) -> torch.Tensor:
        """The action MSE of the model's prediction for `batch` (`action_mse`); the extension's
        `relative_loss` where the model has its head, averaged the same way."""
        output = self.model(batch, prompt)
        if output.relative is None:
            return action_mse(output.actions, batch, groups)
        k = output.relative.scores.shape[-1]
        per_slot = relative_loss(output.relative, batch.actions, batch.mask[..., :k])
        return real_slot_mean(per_slot, batch, groups)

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
        returns = np.concatenate(per_user)
        labels = np.concatenate([d.meta.get("episode_policy", [""] * d.num_episodes) for d in datasets])
        self.targets = {"return_per_user": float(np.quantile(returns, q)),
                        "cost_j": float(np.quantile(np.concatenate(energy), q)),
                        "behaviour_return_per_user": {str(b): float(returns[labels == b].mean())
                                                      for b in sorted(set(labels)) if b}}

    def initial_targets(self, scenario: Scenario) -> tuple[float, float]:
        users = scenario.density if scenario.dynamic else scenario.num_users
        per_user = self.targets["return_per_user"]
        if self.config.target_behaviour:
            if "behaviour_return_per_user" not in self.targets:
                raise ValueError(f"{self.name}.config.target_behaviour={self.config.target_behaviour!r}: the "
                                 "pre-trained model predates per-behaviour returns; pre-train it again")
            known = self.targets["behaviour_return_per_user"]
            if self.config.target_behaviour not in known:
                raise ValueError(f"{self.name}.config.target_behaviour={self.config.target_behaviour!r}: no "
                                 f"such episodes in the datasets (behaviours: {', '.join(known) or 'none'})")
            per_user = known[self.config.target_behaviour]
        return per_user * users, min(self.targets["cost_j"], scenario.energy_budget_j)

    # ------------------------------------------------------------------ acting
    def begin_episode(self, obs: Observation) -> None:
        n = len(obs["uav"])
        ret, cost = self.initial_targets(self.scenario)
        self.context = Window.empty(n, self.config.context, self.scenario.max_users)
        self.to_go = np.stack([np.full(n, ret), np.full(n, cost)], axis=1)  # (E, 2): R-hat, C-hat in J
        self.slot = 0
        self.begin_prompts(n)
        prompt = self.prompt_batch()
        self.prompt_tokens = None  # parameters change only between episodes: embedded once per episode
        if prompt is not None and self.uses_prompt:
            with torch.no_grad():
                self.prompt_tokens = self.model.prompt_tokens(prompt)

    def begin_prompts(self, num_envs: int) -> None:
        """APDT draws each env's prompt here; DT has none."""

    def prompt_batch(self) -> Window | None:
        """The prompts of the current episode's envs (tensors), or None."""
        return None

    def predict(self, obs: Observation) -> ModelOutput:
        """Push this slot's state, targets and timestep into the context and run the model over it."""
        c, scenario = self.context, self.scenario
        c.shift()
        c.users[:, -1] = normalised_users(obs["users"], obs["mask"], scenario)
        c.mask[:, -1] = obs["mask"]
        c.uav[:, -1] = obs["uav"] / scenario.half_width_m
        c.rtg[:, -1] = return_to_go_units(self.to_go[:, 0], scenario)
        c.ctg[:, -1] = cost_to_go_units(self.to_go[:, 1], scenario)
        c.timesteps[:, -1] = self.slot
        c.padding[:, -1] = False
        c.actions[:, -1] = 0.0  # not yet chosen; causal masking keeps it from the prediction
        with torch.no_grad():
            return self.model(c.to_torch(), prompt_tokens=self.prompt_tokens)

    def take(self, output: ModelOutput) -> np.ndarray:
        """The last slot's action from the model's output, its user component at the centre of the row
        it selects (the same user: the env acts on the row), which is how the datasets and the prompts
        hold a3; so it enters the context, and what the agent records of its episode."""
        argmax = self.config.pointer_act == "argmax"
        mask = torch.from_numpy(self.context.mask)
        action = output.to_act(mask, argmax)[:, -1].numpy().astype(np.float64)
        action[:, 2] = snap_user_component(action[:, 2], self.context.mask[:, -1].sum(axis=1))
        self.context.actions[:, -1] = action
        return action

    def act(self, obs: Observation) -> np.ndarray:
        return self.take(self.predict(obs))

    def observe(self, transition: Transition) -> None:
        """R-hat and C-hat are decremented by what the slot gave and cost."""
        self.to_go[:, 0] -= transition.reward
        self.to_go[:, 1] -= transition.cost
        self.slot += 1

    # ------------------------------------------------------------------ persistence
    def torch_parts(self) -> dict[str, nn.Module | torch.optim.Optimizer]:
        return {"model": self.model, "opt": self.optimizer}

    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, optimizers = parts_state(self.torch_parts(), self.torch_rng)
        return arrays, {"optimizers": optimizers, "numpy_rng": self.rng.bit_generator.state,
                        "progress": self.progress, "targets": self.targets}

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        load_parts_state(self.torch_parts(), self.torch_rng, arrays, values["optimizers"])
        self.rng.bit_generator.state = values["numpy_rng"]
        self.progress, self.targets = values["progress"], values["targets"]
