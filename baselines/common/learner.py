"""The life cycle every learned safe-RL baseline shares: normalised inputs, the multiplier, learning
on and off, and pre-training in the training scenarios with progress lines, checkpoints and resume.

A subclass supplies `build()` (its networks), `policy(x, explore)`, `store(...)` (what it does with a
slot), optionally `finish_episode()` (an update at the end of a batched episode), `multiplier` and
`module_parts()` / `extra_state()` for checkpoints.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from apdt.env import BatchedUavAoi
from apdt.extension import REPRESENTATIONS, ranked_action, ranked_dim, ranked_view
from apdt.features import budget_units, cost_units, flat_dim, flatten, reward_units
from apdt.metrics import convergence_episode
from apdt.registry import Algorithm, Observation, PretrainSetup, Transition
from apdt.rollout import rollout
from apdt.scenario import Scenario
from apdt.seeding import derive_seed
from apdt.torch_state import load_parts_state, parts_state


@dataclass(frozen=True)
class LearnerConfig:
    """Settings every learned baseline has (defaults: see docs/baselines.md for their sources)."""

    hidden: int = 128
    """Width of the two hidden layers of every network."""
    gamma: float = 0.9
    """Discount factor (AoI rewards credit a choice within a few slots; docs/baselines.md)."""
    num_envs: int = 8
    """Episodes simulated side by side during pre-training."""
    pretrain_episodes: int = 1920
    """Pre-training episodes over all training scenarios together, always all of them (no early stop):
    one budget for every DRL method, the expert's (docs/baselines.md)."""
    greedy_eval_every: int = 96
    """Pre-training episodes between evaluations of the greedy policy (the convergence diagnostic)."""
    convergence_tolerance: float = 0.03
    """Diagnostic: converged when the last greedy evaluation's AoI / lower bound is within this fraction
    of the one before ..."""
    convergence_violation: float = 0.10
    """... and at most this fraction of its episodes exceed the budget."""
    checkpoint_every: int = 96
    """Pre-training episodes between checkpoints (when a checkpoint path is given)."""
    torch_threads: int = 1
    """torch intra-op threads (1: parallel trials do not fight over cores; results stay bit-exact)."""
    online_learning: bool = True
    """False: the frozen control online (`<method>-frozen`): it explores as the learning row does, but
    stores nothing, takes no gradient step and never updates its multiplier."""
    from_scratch: bool = False
    """True: no pre-training at all (`<method>-scratch`, the paper's premise that DRL is retrained from
    scratch in a new scenario): it starts online from its initial weights."""
    representation: str = "paper"
    """'paper' (the flat zero-padded state and the 3-d action as the paper writes them) or 'extension'
    (this suite's, apdt/extension.py: the users' set features in oldest-first order, a3 a rank of that
    order and a2 a turn from the direction to the chosen user; the rows `<method>-ext`)."""
    online_only: ClassVar[tuple[str, ...]] = ("online_learning",)
    keyed_when_set: ClassVar[tuple[str, ...]] = ("from_scratch",)
    """Fields a model's key names only when they differ from the default (added later: the models
    trained before them keep their keys)."""
    added_later: ClassVar[tuple[str, ...]] = ("representation",)
    """Left out of the run's and the model's identity while at their defaults (protocol 6's numbers)."""


class OnlineLearner(Algorithm):
    """Base of TD3-Lag, SAC-Lag and IPO: learns during pre-training and keeps learning online."""

    config: LearnerConfig
    choices: ClassVar[dict[str, tuple[str, ...]]] = {"representation": REPRESENTATIONS}

    def __init__(self, config: LearnerConfig, scenario: Scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        torch.set_num_threads(config.torch_threads)
        self.rng = np.random.default_rng(derive_seed(seed, f"explore:{self.name}"))
        # every torch draw after construction comes from this generator, never the global one
        self.torch_rng = torch.Generator().manual_seed(derive_seed(seed, f"torch:{self.name}"))
        self.extension = config.representation == "extension"
        self.obs_dim, self.act_dim = self.input_dim(scenario), 3
        self.viewed, self.taken = np.zeros((0, self.obs_dim), np.float32), np.zeros((0, 3))
        self.target_scenario = scenario
        self.learning = True
        self.losses: dict[str, float] = {}
        self.episode_cost = np.zeros(0)
        self.progress: dict[str, Any] = {"round": 0, "history": []}
        with torch.random.fork_rng(devices=[]):  # initial weights from the seed, global RNG untouched
            torch.manual_seed(derive_seed(seed, f"torch-init:{self.name}"))
            self.build()

    # ------------------------------------------------------------------ hooks
    def build(self) -> None:
        raise NotImplementedError

    def policy(self, x: np.ndarray, explore: bool) -> np.ndarray:
        raise NotImplementedError

    def store(self, x, action, reward, cost, next_x, truncated) -> None:
        raise NotImplementedError

    def finish_episode(self) -> None:
        """Called at the end of a learning episode, after the multiplier's update."""

    def count_frozen(self, slots: int) -> None:
        """A frozen control's slot, stored nowhere: a learner whose acting depends on how many slots it
        has seen (an off-policy warm-up) counts it, so it acts as its learning row does."""

    def module_parts(self) -> dict[str, torch.nn.Module | torch.optim.Optimizer]:
        raise NotImplementedError

    def extra_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return {}, {}

    def restore_extra(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        """Inverse of `extra_state`."""

    # ------------------------------------------------------------------ the interface
    def input_dim(self, scenario: Scenario) -> int:
        return ranked_dim(scenario) if self.extension else flat_dim(scenario)

    def view(self, obs: Observation) -> np.ndarray:
        """What the networks read: the paper's flat state, or the extension's ranked one."""
        return ranked_view(obs, self.scenario) if self.extension else flatten(obs, self.scenario)

    def use_scenario(self, scenario: Scenario) -> None:
        """Act (and measure the budget) in another scenario with the same observation width."""
        if self.input_dim(scenario) != self.obs_dim:
            raise ValueError(f"scenario.max_users={scenario.max_users}: the networks were built for "
                             f"{self.scenario.max_users}")
        self.scenario = scenario
        self.multiplier.budget = budget_units(scenario)

    def begin_episode(self, obs: Observation) -> None:
        self.episode_cost = np.zeros(len(obs["uav"]))

    def act(self, obs: Observation) -> np.ndarray:
        viewed = self.view(obs)
        action = self.policy(viewed, explore=self.learning)
        if not self.extension:
            return action
        # what the networks read and chose, and learn from; the env gets the action's decoding
        self.viewed, self.taken = viewed, action
        return ranked_action(action, obs)

    def observe(self, transition: Transition) -> None:
        cost = cost_units(transition.cost, self.scenario)
        self.episode_cost += cost
        if self.learning and not self.frozen:
            viewed, taken = ((self.viewed, self.taken) if self.extension
                             else (self.view(transition.obs), transition.action))
            self.store(viewed, np.asarray(taken, np.float32),
                       reward_units(transition.reward), cost, self.view(transition.next_obs),
                       transition.truncated)
        elif self.learning:
            self.count_frozen(len(cost))

    def end_episode(self) -> dict[str, float]:
        """`lambda` every episode; the latest losses when this episode learned."""
        if not self.learning or self.frozen:
            return {"lambda": float(self.multiplier.value)}
        self.multiplier.update(float(self.episode_cost.mean()))
        self.finish_episode()
        return {"lambda": float(self.multiplier.value), **self.losses}

    # ------------------------------------------------------------------ pre-training
    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        if self.config.from_scratch:
            return {"pretrain_episodes": 0.0}
        return pretrain_in_scenarios(self, setup)

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays, optimizers = parts_state(self.module_parts(), self.torch_rng)
        values: dict[str, Any] = {"numpy_rng": self.rng.bit_generator.state,
                                  "multiplier": self.multiplier.value, "progress": self.progress,
                                  "optimizers": optimizers}
        extra_arrays, values["extra"] = self.extra_state()
        arrays.update(extra_arrays)
        return arrays, values

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        load_parts_state(self.module_parts(), self.torch_rng, arrays, values["optimizers"])
        self.rng.bit_generator.state = values["numpy_rng"]
        self.multiplier.value = values["multiplier"]
        self.progress = values["progress"]
        self.restore_extra(arrays, values["extra"])


def converged(evaluations: list[dict[str, float]], config: LearnerConfig) -> bool:
    """The diagnostic rule on the greedy evaluations: the last one's AoI over the lower bound is within
    the tolerance of the one before, and at most `convergence_violation` of its episodes exceed the
    budget. Logged with the run; it never stops pre-training."""
    if len(evaluations) < 2:
        return False
    last, prev = evaluations[-1], evaluations[-2]
    return bool(abs(last["ratio"] - prev["ratio"]) <= config.convergence_tolerance * prev["ratio"]
                and last["violation"] <= config.convergence_violation)


def greedy_evaluation(algo: OnlineLearner, scenarios: tuple[Scenario, ...], seed: int) -> dict[str, float]:
    """One batched episode of the greedy policy (learning off) in each training scenario, on users of
    their own seed role, the same users at every evaluation; draws nothing from the learner's streams,
    so evaluating does not change what pre-training learns."""
    learning, algo.learning = algo.learning, False
    rows = []
    try:
        for i, scenario in enumerate(scenarios):
            algo.use_scenario(scenario)
            env = BatchedUavAoi(scenario, algo.config.num_envs, seed=0)
            rows += rollout(env, algo, seed=derive_seed(seed, f"env:pretrain-eval:{i}"))
    finally:
        algo.learning = learning
    aoi = float(np.mean([r["aoi"] for r in rows]))
    bound = float(np.mean([r["lower_bound_aoi"] for r in rows]))
    return {"aoi": aoi, "lower_bound_aoi": bound, "ratio": aoi / max(bound, 1e-9),
            "violation": float(np.mean([r["violation"] for r in rows]))}


def pretrain_in_scenarios(algo: OnlineLearner, setup: PretrainSetup) -> dict[str, float]:
    """Round robin over the training scenarios, one batched episode per round, for `pretrain_episodes`;
    the greedy policy is evaluated every `greedy_eval_every` episodes and at the end (the convergence
    diagnostic). With `setup.checkpoint` it saves every `checkpoint_every` episodes and, if a checkpoint
    is there, resumes from it exactly."""
    config = algo.config
    checkpoint = algo.resume(setup.checkpoint)
    if algo.resumed_from:
        setup.log(f"{algo.name}: resumed at episode {len(algo.progress['history'])} from {checkpoint}")
    envs = [BatchedUavAoi(s, config.num_envs, seed=0) for s in setup.scenarios]
    bases = [derive_seed(setup.seed, f"env:train:{i}") for i in range(len(setup.scenarios))]
    history = algo.progress["history"]
    evaluations = algo.progress.setdefault("greedy", [])
    start = time.perf_counter()
    saved_at = len(history)

    def evaluate() -> None:
        evaluations.append({"episode": len(history),
                            **greedy_evaluation(algo, setup.scenarios, setup.seed)})
        e = evaluations[-1]
        setup.log(f"{algo.name} greedy at ep {len(history):>5}: aoi {e['aoi']:7.3f} "
                  f"(x{e['ratio']:.3f} the lower bound) violation {e['violation']:4.2f}")

    while len(history) < config.pretrain_episodes:
        r = algo.progress["round"]
        which, lap = r % len(envs), r // len(envs)
        algo.use_scenario(setup.scenarios[which])
        rows = rollout(envs[which], algo, seed=bases[which] + lap * config.num_envs)
        history.extend({"aoi": row["aoi"], "violation": row["violation"], "scenario": which}
                       for row in rows)
        algo.progress["round"] = r + 1
        setup.log(f"{algo.name} pretrain ep {len(history):>5}/{config.pretrain_episodes} "
                  f"scenario {which} aoi {np.mean([x['aoi'] for x in rows]):7.3f} "
                  f"violation {np.mean([x['violation'] for x in rows]):4.2f} "
                  f"lambda {algo.multiplier.value:7.3f} "
                  + " ".join(f"{k} {v:.4g}" for k, v in algo.losses.items()))
        if len(history) >= (len(evaluations) + 1) * config.greedy_eval_every:
            evaluate()
        if checkpoint is not None and len(history) - saved_at >= config.checkpoint_every:
            algo.checkpoint(checkpoint, start)
            saved_at = len(history)
    if not evaluations or evaluations[-1]["episode"] != len(history):
        evaluate()
    if checkpoint is not None:
        algo.checkpoint(checkpoint, start)
    algo.use_scenario(algo.target_scenario)
    curve = np.array([e["ratio"] for e in evaluations])
    settled = convergence_episode(curve, window=2) if len(curve) > 1 else 0
    last = evaluations[-1]
    block = history[-config.greedy_eval_every:]
    return {"pretrain_episodes": float(len(history)),
            "pretrain_converged": float(converged(evaluations, config)),
            "pretrain_settled_episode": float(evaluations[min(settled, len(evaluations) - 1)]["episode"]),
            "pretrain_greedy_aoi": last["aoi"], "pretrain_greedy_ratio": last["ratio"],
            "pretrain_greedy_violation": last["violation"],
            "pretrain_final_aoi": float(np.mean([r["aoi"] for r in block])),
            "pretrain_final_violation": float(np.mean([r["violation"] for r in block])),
            "pretrain_wall_s": algo.wall_s(start)}
