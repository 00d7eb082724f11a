"""Behaviour cloning, the positive control beside every verdict that reads a sequence model: a policy
trained to reproduce one behaviour of the datasets, slot by slot, and deployed frozen. If it cannot end
near its teacher, a model that learns from the same data through the same representation is not shown
able to either, and a verdict read on that model is about the representation, not the paper's mechanism.

Two stacks (`stack`), so that the method and the representation are read apart:
- `paper`: the state as DT reads it (the zero-padded flat features of apdt/features.py) and the 3-d action
  trained by MSE, as DT and APDT train theirs;
- `extension` (this suite's): a per-user encoder with shared weights over `user_set_features` (positions
  relative to the UAV, scale-free AoI, the row index), a pointer over the present users trained by
  cross-entropy on the teacher's row, and the move read relative to the user it points at: the distance,
  and the heading as the direction to that user turned by a (cos, sin), so that it never wraps at 0 / 2 pi.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from apdt.datasets import Dataset
from apdt.decision import holdout_split, schedule
from apdt.extension import (
    REPRESENTATIONS,
    RelativeHead,
    RelativeMove,
    SetEncoder,
    present_rows,
    relative_loss,
)
from apdt.features import (
    GLOBAL_FEATURES,
    PROGRESS_FEATURES,
    flat_dim,
    flatten,
    progress_features,
    user_set_features,
)
from apdt.registry import Algorithm, Observation, PretrainSetup, Transition
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.torch_state import load_parts_state, parts_state

STACKS = REPRESENTATIONS
HELDOUT_SLOTS = 4096
"""Held-out slots measured at each evaluation (the same ones every time)."""


@dataclass(frozen=True)
class BCConfig:
    """Behaviour cloning (sources: docs/sequence_models.md, section "Positive controls")."""

    behaviour: str = ""
    """Clone only the episodes of this behaviour of a mixture (its `episode_policy`); '' every episode."""
    teacher: str = ""
    """The row whose final AoI and energy the control must come within 10 % of (the report's controls
    table); '' none."""
    stack: str = "extension"
    """'paper' (DT's flat state, the 3-d action by MSE) or 'extension' (per-user encoder and pointer)."""
    hidden: int = 128
    """Width of every hidden layer (64 left bc-paced at 1.15-1.37 of its teacher's AoI in quick)."""
    steps: int = 3000
    """Gradient steps (the held-out loss came within 2 % of its plateau by 1 750 of 3 000 on quick's
    `paced-oldest` data, seed 0)."""
    batch_size: int = 256
    """Slots per step."""
    lr: float = 1e-3
    """Adam step size, decayed along a half cosine to a tenth at `steps`."""
    holdout: float = 0.1
    """Share of the cloned episodes held out; their loss is measured every `eval_every` steps."""
    eval_every: int = 250
    """Steps between two measurements."""
    list_in_view: bool = False
    """`extension` only: every user's encoding and the state also read the paper's flat state, the list
    as it is laid out, so that a user's score can depend on its place in the list and on the other rows
    (the TD3-Lag expert's user is a list position: docs/sequence_models.md)."""
    online_only: ClassVar[tuple[str, ...]] = ("teacher",)
    added_later: ClassVar[tuple[str, ...]] = ("list_in_view",)


class FlatPolicy(nn.Module):
    """The paper's stack: an MLP from the flat state to the tanh action."""

    def __init__(self, inputs: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, 3))

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(flat))


class SetPolicy(nn.Module):
    """The extension's stack: `SetEncoder` over the slot's users and own features (its place, where the
    episode stands), then `RelativeHead` (apdt/extension.py)."""

    def __init__(self, own: int, hidden: int) -> None:
        super().__init__()
        self.encoder = SetEncoder(own, hidden)
        self.head = RelativeHead(hidden, hidden, hidden)

    def forward(self, users: torch.Tensor, glob: torch.Tensor, mask: torch.Tensor) -> RelativeMove:
        k = present_rows(mask)
        users, mask = users[:, :k], mask[:, :k]
        encoded, state = self.encoder(users, glob, mask)
        return self.head(state, encoded, users, mask)


class BehaviourCloning(Algorithm):
    """Clone one behaviour of the expert datasets, then act frozen (no online learning)."""

    name = "bc"
    config_cls = BCConfig
    uses_datasets = True
    choices: ClassVar[dict[str, tuple[str, ...]]] = {"stack": STACKS}
    shares: ClassVar[tuple[str, ...]] = ("holdout",)

    @classmethod
    def check_config(cls, config: Any) -> None:
        super().check_config(config)
        if config.list_in_view and config.stack != "extension":
            raise ValueError(f"{cls.name}.config.list_in_view=True: only with stack = 'extension' (the "
                             "paper's stack reads the flat state already)")

    def __init__(self, config: BCConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.torch_rng = torch.Generator().manual_seed(derive_seed(seed, "torch:bc"))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(seed, "torch-init:bc"))
            self.model = (FlatPolicy(flat_dim(scenario) + PROGRESS_FEATURES, config.hidden)
                          if config.stack == "paper" else SetPolicy(self.own_features(), config.hidden))
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.progress: dict[str, Any] = {"step": 0, "curves": {"train": [], "heldout": []}}

    def own_features(self) -> int:
        """Width of the slot's own features in the extension: the UAV's, where the episode stands, and
        with `list_in_view` the flat state."""
        flat = flat_dim(self.scenario) if self.config.list_in_view else 0
        return GLOBAL_FEATURES + PROGRESS_FEATURES + flat

    # ------------------------------------------------------------------ data
    def slots(self, data: Dataset) -> dict[str, np.ndarray]:
        """Every slot of `data` with someone present, as the model reads it, with its action labels."""
        mask = data.mask.reshape(-1, data.mask.shape[-1])
        keep = mask.any(axis=1)
        obs = {"uav": data.uav.reshape(-1, 2)[keep], "mask": mask[keep],
               "users": data.users.reshape(-1, *data.users.shape[2:])[keep]}
        actions = data.actions.reshape(-1, 3)[keep]
        slot = np.broadcast_to(np.arange(data.costs.shape[1]), data.costs.shape).reshape(-1)[keep]
        spent = (np.cumsum(data.costs, axis=1) - data.costs).reshape(-1)[keep]
        budget = np.broadcast_to(self.paced_against(data)[:, None], data.costs.shape).reshape(-1)[keep]
        out = self.features(obs, progress_features(slot, spent, data.scenario(), budget))
        out["actions"] = actions.astype(np.float32)
        return out

    def paced_against(self, data: Dataset) -> np.ndarray:
        """Per episode, the energy its pace feature is reckoned against: the budget (what `paced-oldest`
        paces to)."""
        return np.full(data.num_episodes, data.scenario().energy_budget_j)

    def deployed_budget(self) -> float:
        """The same online: the budget."""
        return self.scenario.energy_budget_j

    def features(self, obs: Observation, progress: np.ndarray) -> dict[str, np.ndarray]:
        """What the model reads: the stack's view of the slot and where the episode stands (`progress`)."""
        if self.config.stack == "paper":
            return {"flat": np.concatenate([flatten(obs, self.scenario), progress], axis=1)}
        users, glob = user_set_features(obs["uav"], obs["users"], obs["mask"], self.scenario)
        own = [glob, progress] + ([flatten(obs, self.scenario)] if self.config.list_in_view else [])
        return {"users": users, "glob": np.concatenate(own, axis=1), "mask": obs["mask"]}

    def cloned(self, data: Dataset) -> Dataset:
        """The episodes of `behaviour` (every episode with none set)."""
        if not self.config.behaviour:
            return data
        labels = data.meta.get("episode_policy", [])
        index = np.flatnonzero(np.array(labels) == self.config.behaviour) if labels else np.array([], int)
        if not len(index):
            raise ValueError(f"bc.config.behaviour={self.config.behaviour!r}: no such episodes in the "
                             f"datasets (behaviours: {', '.join(sorted(set(labels))) or 'none recorded'})")
        return data.episodes(index)

    # ------------------------------------------------------------------ training
    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        target = batch["actions"]
        if self.config.stack == "paper":
            return F.mse_loss(self.model(batch["flat"]), target)
        move = self.model(batch["users"], batch["glob"], batch["mask"])
        return relative_loss(move, target, batch["mask"][:, :move.scores.shape[-1]]).mean()

    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        if not setup.datasets:
            raise ValueError("bc: pre-training needs the expert datasets (apdt collect)")
        c = self.config
        train, held = [], []
        for name, path in setup.datasets.items():
            part, out = holdout_split(self.cloned(Dataset.load(path)), c.holdout,
                                      np.random.default_rng(derive_seed(self.seed, f"holdout:{name}")))
            train.append(self.slots(part))
            if out is not None:
                held.append(self.slots(out))
        slots = {k: np.concatenate([s[k] for s in train]) for k in train[0]}
        probe = None
        if held:
            every = {k: np.concatenate([s[k] for s in held]) for k in held[0]}
            pick = np.random.default_rng(derive_seed(self.seed, "heldout:bc")).permutation(
                len(every["actions"]))[:HELDOUT_SLOTS]
            probe = {k: torch.as_tensor(v[pick]) for k, v in every.items()}
        draw = np.random.default_rng(derive_seed(self.seed, "sample:bc"))
        curves, since, start = self.progress["curves"], [], time.perf_counter()
        if probe is not None and not curves["heldout"]:  # where the untrained model starts
            curves["heldout"].append([0, self.measure(probe)])
        self.model.train()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(derive_seed(self.seed, "torch-train:bc"))
            while self.progress["step"] < c.steps:
                step = self.progress["step"]
                for group in self.optimizer.param_groups:
                    group["lr"] = c.lr * schedule(step, c.steps)
                index = draw.integers(0, len(slots["actions"]), c.batch_size)
                loss = self.loss({k: torch.as_tensor(v[index]) for k, v in slots.items()})
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                since.append(float(loss.item()))
                self.progress["step"] = step = step + 1
                if probe is not None and (step % c.eval_every == 0 or step == c.steps):
                    curves["train"].append([step, float(np.mean(since))])
                    curves["heldout"].append([step, self.measure(probe)])
                    since = []
                    setup.log(f"bc pretrain step {step:>6}/{c.steps} loss {curves['train'][-1][1]:.5f}, "
                              f"held-out {curves['heldout'][-1][1]:.5f}")
        self.model.eval()
        summary = {"pretrain_steps": float(self.progress["step"]),
                   "pretrain_slots": float(len(slots["actions"])),
                   "pretrain_wall_s": time.perf_counter() - start}
        if curves["heldout"]:
            summary["pretrain_heldout_loss"] = float(curves["heldout"][-1][1])
        return summary

    def measure(self, probe: dict[str, torch.Tensor]) -> float:
        self.model.eval()
        try:
            with torch.no_grad():
                return float(self.loss(probe).item())
        finally:
            self.model.train()

    # ------------------------------------------------------------------ acting
    def begin_episode(self, obs: Observation) -> None:
        self.slot, self.spent = 0, np.zeros(len(obs["uav"]))

    def observe(self, transition: Transition) -> None:
        self.slot += 1
        self.spent = self.spent + np.asarray(transition.cost, np.float64)

    def act(self, obs: Observation) -> np.ndarray:
        progress = progress_features(self.slot, self.spent, self.scenario, self.deployed_budget())
        inputs = {k: torch.as_tensor(v) for k, v in self.features(obs, progress).items()}
        with torch.no_grad():
            if self.config.stack == "paper":
                return self.model(inputs["flat"]).numpy().astype(np.float64)
            move = self.model(inputs["users"], inputs["glob"], inputs["mask"])
            mask = inputs["mask"][:, :move.scores.shape[-1]]
            return move.actions(mask).numpy().astype(np.float64)

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, optimizers = parts_state({"model": self.model, "opt": self.optimizer}, self.torch_rng)
        return arrays, {"optimizers": optimizers, "progress": self.progress}

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        load_parts_state({"model": self.model, "opt": self.optimizer}, self.torch_rng, arrays,
                         values["optimizers"])
        self.progress = values["progress"]
        self.model.eval()


@dataclass(frozen=True)
class CostBCConfig(BCConfig):
    """A cloner of every behaviour of a mixture, conditioned on its cost-to-go (C9's positive control)."""

    target_cost: float = 0.0
    """C(1) online, as a fraction of the budget (0: the budget itself): the frontier's knob."""
    online_only: ClassVar[tuple[str, ...]] = ("teacher", "target_cost")


class CostConditionedCloning(BehaviourCloning):
    """C9's positive control, after OSRL's CDT in its two essentials: the cost-to-go is an input, and its
    training targets are relabelled in hindsight to what each episode did spend. The pace feature is
    reckoned against the episode's own energy in training and against C(1) online, so a model that learned
    how a behaviour's pace follows its energy flies to whatever C(1) asks, within what the data hold. Its
    rows `bc-cost-c<target>` run beside APDT's frontier; C9's note reads their rank correlation."""

    name = "bc-cost"
    config_cls = CostBCConfig

    def paced_against(self, data: Dataset) -> np.ndarray:
        return data.costs.sum(axis=1).astype(np.float64)

    def deployed_budget(self) -> float:
        return (self.config.target_cost or 1.0) * self.scenario.energy_budget_j
