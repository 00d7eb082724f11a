"""An outside reference for the suite's DT: d3rlpy's `DecisionTransformer`, trained on the datasets the
suite's DT trains on, with its budget, and deployed through the suite's simulator on the evaluation
episodes the suite's rows meet.

    pip install --no-deps d3rlpy==2.8.1 gym==0.26.2 gym-notices cloudpickle   # an optional extra
    pip install h5py structlog dataclasses-json colorama tqdm scikit-learn click
    python benchmarks/peer_dt.py --sweep quick --root R [--seeds 0 1] [--settings paper] [--steps N] [--db]

(d3rlpy 2.8.1 pins gymnasium 1.0.0 in its metadata; the suite needs 1.4, under which d3rlpy imports and
runs: hence `--no-deps`. Never needed by the main job or the tests.)

What each side gets, so that only the DT implementation differs:
- the data: the sweep's own dataset files in results folder R (as its runs read them), in one buffer (the
  suite's DT draws a batch per training scenario), the episodes the suite's DT trains on: every one, or,
  where its settings hold a share out (`holdout`), the same episodes left out;
- the state: the suite's DT state (`apdt.features.flatten`: the UAV and the zero-padded user rows); the
  reward in the suite's R-hat units (`reward_units` / horizon), so d3rlpy's return-to-go is the suite's
  R-hat; the action as stored;
- the budget and sizes: the sweep's DT settings, or another sweep file's (`--settings paper`: the paper
  profile's budget on these data; steps, lr, batch = batch_size x training scenarios,
  context, layers, heads, dropout, weight decay, grad clip, warm-up), d3rlpy's own embedding, optimiser
  and scheduler otherwise (its `GPTAdamW`-free default AdamW, a linear warm-up);
- the target: R(1) from the suite's own rule (`DT.set_targets`, the 0.9 quantile of the episode returns per
  user, times the target's users), decremented by d3rlpy's wrapper as it acts;
- the episodes: `sweep.eval_episodes` at rho = `fig3_density`, the users of `env:eval`, one env at a time
  (the same users the suite's evaluation meets: episode j meets env seed base + j), deterministic actions.

Beside it, the suite's own DT trained here on the same files with the same settings and seed, deployed
frozen (learning off: what the peer is, no online phase) on the same episodes (`suite DT`), so that any
budget can be compared without a DB (`--steps`: both). With `--db` it also reads the suite's `dt-frozen`
and `dt` rows of R's DB at rho = 20 and prints them beside, paired by seed.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apdt import registry  # noqa: E402
from apdt.datasets import Dataset  # noqa: E402
from apdt.decision import holdout_split  # noqa: E402
from apdt.features import flatten, return_to_go_units, reward_units  # noqa: E402
from apdt.metrics import evaluation_summary  # noqa: E402
from apdt.registry import Algorithm, NoConfig, Observation, Transition  # noqa: E402
from apdt.rollout import run_episodes  # noqa: E402
from apdt.scenario import Scenario  # noqa: E402
from apdt.seeding import derive_seed  # noqa: E402

ROWS = ("dt-frozen", "dt")


def sweep_datasets(sweep, root: Path) -> dict[str, Path]:
    """The sweep's dataset files in results folder `root`, by training scenario, as its runs read them."""
    from sweeps.pipeline import data_paths

    paths = data_paths(sweep, root)
    missing = [p for p in paths.values() if not p.exists()]
    if missing:
        raise SystemExit(f"--root {root}: no {missing[0].name} (run the sweep there first)")
    return paths


def to_mdp(datasets: list[Dataset]):
    """One d3rlpy buffer of every episode: the flat state, the action, the reward in R-hat units."""
    import d3rlpy

    obs, actions, rewards, timeouts = [], [], [], []
    for data in datasets:
        scenario = data.scenario()
        e, t = data.rewards.shape
        slots = {"uav": data.uav.reshape(e * t, 2), "users": data.users.reshape(e * t, *data.users.shape[2:]),
                 "mask": data.mask.reshape(e * t, -1)}
        flat = flatten(slots, scenario)
        obs.append(flat)
        actions.append(data.actions.reshape(e * t, 3).astype(np.float32))
        rewards.append((reward_units(data.rewards) / scenario.horizon).reshape(e * t, 1).astype(np.float32))
        end = np.zeros((e, t), np.float32)
        end[:, -1] = 1.0  # every episode is cut at the horizon (a time-out, not a terminal state)
        timeouts.append(end.reshape(-1))
    return d3rlpy.dataset.MDPDataset(np.concatenate(obs), np.concatenate(actions), np.concatenate(rewards),
                                     np.zeros(sum(len(x) for x in timeouts), np.float32),
                                     timeouts=np.concatenate(timeouts),
                                     action_space=d3rlpy.ActionSpace.CONTINUOUS)


class PeerDT(Algorithm):
    """d3rlpy's stateful DT wrapper behind the suite's Algorithm interface, one env at a time."""

    name = "peer-dt"
    config_cls = NoConfig

    def __init__(self, dt, target_return: float, scenario: Scenario) -> None:
        super().__init__(NoConfig(), scenario, 0)
        self.dt, self.target_return = dt, target_return

    def begin_episode(self, obs: Observation) -> None:
        if len(obs["uav"]) != 1:
            raise ValueError("peer-dt acts in one env at a time (d3rlpy's wrapper keeps one context)")
        self.wrapper = self.dt.as_stateful_wrapper(target_return=self.target_return)
        self.reward = 0.0

    def act(self, obs: Observation) -> np.ndarray:
        x = flatten(obs, self.scenario)[0]
        return np.asarray(self.wrapper.predict(x, self.reward), np.float64)[None, :]

    def observe(self, transition: Transition) -> None:
        self.reward = float(reward_units(transition.reward)[0] / self.scenario.horizon)


def train(sweep, files: dict[str, Path], seed: int, steps: int | None, settings=None):
    """The peer's DT on `files` with the sweep's DT settings; returns it and the suite's R(1) rule."""
    import logging

    import d3rlpy
    import structlog
    import torch

    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))  # its chatter
    config = registry.build_config(registry.algorithm_class("dt"), (settings or sweep).algorithm_config("dt")
                                   or None)
    torch.manual_seed(derive_seed(seed, "peer-dt"))
    d3rlpy.seed(derive_seed(seed, "peer-dt") % 2**31)
    torch.set_num_threads(1)
    loaded = {name: Dataset.load(p) for name, p in files.items()}
    target = sweep.scenario(sweep.fig3_density)
    suite = registry.make("dt", config, scenario=target, seed=seed)
    suite.set_targets(list(loaded.values()))
    r1 = float(return_to_go_units(suite.initial_targets(target)[0], target))  # in R-hat units
    # the episodes the suite's DT trains on: its held-out share (`holdout`) left out, drawn as it draws them
    datasets = [holdout_split(d, config.holdout, suite.holdout_rng(name))[0] for name, d in loaded.items()]
    warmup = d3rlpy.optimizers.WarmupSchedulerFactory(warmup_steps=max(1, config.warmup_steps))
    dt = d3rlpy.algos.DecisionTransformerConfig(
        batch_size=config.batch_size * len(files), learning_rate=config.lr, context_size=config.context,
        max_timestep=target.horizon + 1, num_heads=config.heads, num_layers=config.layers,
        attn_dropout=config.dropout, resid_dropout=config.dropout, embed_dropout=config.dropout,
        encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=[config.d_model]),
        optim_factory=d3rlpy.optimizers.AdamWFactory(weight_decay=config.weight_decay,
                                                     clip_grad_norm=config.grad_clip,
                                                     lr_scheduler_factory=warmup),
    ).create(device="cpu:0")
    n = steps or config.pretrain_steps
    dt.fit(to_mdp(datasets), n_steps=n, n_steps_per_epoch=n, show_progress=False,
           logger_adapter=d3rlpy.logging.NoopAdapterFactory(), save_interval=10**9)
    return dt, r1, n


def suite_dt(sweep, files: dict[str, Path], seed: int, steps: int | None, settings=None
             ) -> dict[str, float]:
    """The suite's DT on the same files, settings and seed, frozen, on the same evaluation episodes."""
    from apdt.registry import PretrainSetup

    overrides = {**((settings or sweep).algorithm_config("dt") or {}), "online_learning": False}
    if steps:
        overrides["pretrain_steps"] = steps
    target = sweep.scenario(sweep.fig3_density)
    dt = registry.make("dt", overrides, scenario=target, seed=seed)
    dt.pretrain(PretrainSetup(sweep.training_scenarios(), seed=seed, datasets=files, log=lambda _: None))
    dt.learning = False
    rows = run_episodes(target, dt, sweep.eval_episodes, seed=seed, role="env:eval",
                        num_envs=sweep.eval_episodes)
    return evaluation_summary(rows)


def main(argv: list[str] | None = None) -> int:
    from peer_sb3 import suite_runs  # the same reading of a DB's rows (this script's folder is on the path)

    from reports.stats import paired_ci
    from sweeps.spec import load

    parser = argparse.ArgumentParser(description="d3rlpy's DT beside the suite's DT")
    parser.add_argument("--sweep", default="quick", help="the sweep whose data, budget and episodes it takes")
    parser.add_argument("--root", type=Path, required=True, help="the results folder the sweep ran in")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="default: the sweep file's")
    parser.add_argument("--db", action="store_true", help="also print the sweep's own DT rows of R's DB")
    parser.add_argument("--settings", help="the sweep file whose DT settings both take (default: --sweep's)")
    parser.add_argument("--steps", type=int, help="override the pre-training steps (a short check)")
    args = parser.parse_args(argv)
    sweep = load(args.sweep)
    settings = load(args.settings) if args.settings else None
    seeds = args.seeds if args.seeds is not None else list(sweep.seeds)
    target = sweep.scenario(sweep.fig3_density)
    print(f"sweep {sweep.experiment} (`{sweep.preset}`): {sweep.eval_episodes} evaluation episodes at "
          f"rho = {sweep.fig3_density:g}; DT settings of {(settings or sweep).experiment}: "
          f"{(settings or sweep).algorithm_config('dt')}")
    print(f"{'seed':>4} {'steps':>6} {'peer AoI':>9} {'peer kJ':>8} {'suite DT AoI':>13} {'suite DT kJ':>12} "
          + " ".join(f"{r + ' AoI':>14} {r + ' kJ':>13}" for r in ROWS) + f" {'minutes':>8}")
    found: dict[str, dict[int, float]] = {"peer": {}, "suite DT": {}, **{r: {} for r in ROWS}}
    for seed in seeds:
        start = time.perf_counter()
        files = sweep_datasets(sweep, args.root)
        dt, r1, steps = train(sweep, files, seed, args.steps, settings)
        rows = run_episodes(target, PeerDT(dt, r1, target), sweep.eval_episodes, seed=seed, role="env:eval")
        got = evaluation_summary(rows)
        ours = suite_dt(sweep, files, seed, args.steps, settings)
        suite = suite_runs(args.root, sweep.experiment, sweep.fig3_density, ROWS) if args.db else {}
        found["peer"][seed], found["suite DT"][seed] = got["eval_aoi"], ours["eval_aoi"]
        cells = [f"{ours['eval_aoi']:>13.3f} {ours['eval_energy_kj']:>12.2f}"]
        for r in ROWS:
            theirs = suite.get((r, seed), {})
            if "eval_aoi" in theirs:
                found[r][seed] = theirs["eval_aoi"]
            aoi, kj = theirs.get("eval_aoi", np.nan), theirs.get("eval_energy_kj", np.nan)
            cells.append(f"{aoi:>14.3f} {kj:>13.2f}")
        print(f"{seed:>4} {steps:>6} {got['eval_aoi']:>9.3f} {got['eval_energy_kj']:>8.2f} " + " ".join(cells)
              + f" {(time.perf_counter() - start) / 60:>8.1f}", flush=True)
    for r in ("suite DT", *ROWS):
        if found[r]:
            value, low, high, n = paired_ci(lambda s, r=r: 1.0 - s[(r, 0.0)] / s[("peer", 0.0)],
                                            {("peer", 0.0): found["peer"], (r, 0.0): found[r]})
            print(f"{r}: 1 - suite / peer on the evaluation AoI = {value:.3f} [{low:.3f}, {high:.3f}] over "
                  f"{n} seeds (> 0: the suite's DT ends lower)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
