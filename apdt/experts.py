"""One expert dataset per training scenario (docs/protocol.md §5): train the expert (resumable), roll it
out with small noise, keep the in-budget episodes. Used by `apdt collect` and by the sweeps.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from apdt import registry
from apdt.checkpoint import IntegrityError, config_hash, sha256_file
from apdt.datasets import Dataset, collect
from apdt.registry import PretrainSetup
from apdt.scenario import Scenario

EXPERT_DEFAULTS: dict[str, dict[str, Any]] = {
    "td3-lag": {"pretrain_episodes": 1920, "pretrain_min_episodes": 1920},
}
"""The expert's training budget unless a profile or `--pretrain-episodes` says otherwise. TD3-Lag's own
convergence rule (on its exploring AoI) stops it at 480 episodes, where its greedy policy, which collects
the data, still re-serves the user it has just served in 40 % of slots (docs/baselines.md)."""


def expert_settings(expert: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    return {**EXPERT_DEFAULTS.get(expert, {}), **(overrides or {})}


def expert_tag(expert: str, expert_config: dict[str, Any] | None, noise: float) -> str:
    """Hash of what makes an expert and its data differ (its full config, the noise); builds only the
    config, not the policy, as every run's identity asks for it."""
    config = registry.build_config(registry.algorithm_class(expert), expert_config or None)
    return config_hash({"expert": expert, "config": dataclasses.asdict(config), "noise": noise})


def dataset_path(root: Path, preset: str, num_users: int, *, expert: str = "td3-lag",
                 expert_config: dict[str, Any] | None = None, steps: int = 100_000, noise: float = 0.05,
                 seed: int = 0) -> Path:
    """Named by what makes it differ (budgets and the expert's tag), so data from another profile or
    expert is never taken for this one's."""
    tag = expert_tag(expert, expert_config, noise)
    return Path(root) / "datasets" / f"{preset}-u{num_users}-s{seed}-{steps}-{tag}.npz"


def expert_dataset(root: Path, preset: str, num_users: int, *, expert: str = "td3-lag",
                   expert_config: dict[str, Any] | None = None, steps: int = 100_000, noise: float = 0.05,
                   seed: int = 0, num_envs: int = 16, log: Callable[[str], None] = print) -> Path:
    """The dataset file of one training scenario, collected unless an intact one is already there.
    `expert_config` overrides `EXPERT_DEFAULTS`."""
    settings = expert_settings(expert, expert_config)
    path = dataset_path(root, preset, num_users, expert=expert, expert_config=settings, steps=steps,
                        noise=noise, seed=seed)
    if path.exists():
        try:
            existing = Dataset.load(path)
            log(f"{path}: exists ({existing.num_episodes} episodes), kept")
            return path
        except IntegrityError as error:
            log(f"{error}; collecting again")
    start = time.perf_counter()
    scenario = Scenario.preset(preset, num_users=num_users)
    policy = registry.make(expert, settings or None, scenario=scenario, seed=seed)
    # the expert's checkpoint is named by its tag too: another budget never resumes from it
    tag = expert_tag(expert, settings, noise)
    summary = policy.pretrain(PretrainSetup(
        (scenario,), seed=seed, log=log,
        checkpoint=Path(root) / "checkpoints" / f"{expert}-expert"
        / f"{preset}-u{num_users}-s{seed}-{tag}.npz"))
    if summary:
        log(f"{expert} on {num_users} users: " + ", ".join(f"{k} {v:.4g}" for k, v in summary.items()))
    policy.learning = False
    data = collect(policy, scenario, steps, seed=seed, noise_std=noise, num_envs=num_envs)
    data.meta["wall_s"] = time.perf_counter() - start  # training and collection (benchmarks read it)
    data.meta.update(expert_tag=tag, expert_config=dataclasses.asdict(policy.config))
    digest = data.save(path)
    log(f"{path}: {data.num_episodes}/{data.meta['collected_episodes']} episodes kept "
        f"({data.meta['kept_fraction']:.0%} within the budget), mean aoi {data.meta['mean_aoi_kept']:.3f}, "
        f"sha256 {digest}")
    return path


def dataset_digests(paths: dict[str, Path]) -> dict[str, str]:
    """SHA-256 of each dataset file, checked against its manifest (a corrupted file is refused)."""
    out = {}
    for name, path in paths.items():
        Dataset.load(path)  # raises IntegrityError naming the path and both hashes
        out[name] = sha256_file(path)
    return out
