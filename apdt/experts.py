"""The expert datasets (docs/protocol.md §5): one expert, pre-trained in all training scenarios together
exactly as that algorithm's own row is (the same cached model, apdt/pretrained.py), rolled out with small
noise in each training scenario; the in-budget episodes are kept. Used by `apdt collect` and the sweeps.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from apdt import registry
from apdt.checkpoint import config_hash, intact_or_aside, read_meta, recorded_sha256, verify
from apdt.datasets import collect, collect_mixture
from apdt.pretrained import ModelSpec, pretrained_model
from apdt.scenario import Scenario

Log = Callable[[str], None]


def expert_spec(preset: str, users: tuple[int, ...], *, expert: str = "td3-lag",
                config: dict[str, Any] | None = None, seed: int = 0) -> ModelSpec:
    """The expert's model: `expert` pre-trained with `config` in the fixed populations `users`."""
    training = tuple(Scenario.preset(preset, num_users=n) for n in users)
    return ModelSpec(expert, dict(config or {}), seed, training)


Mixture = dict[str, dict[str, Any]]
"""A behaviour mixture: name (a heuristic or variant of one, or the expert) -> its config overrides."""


def dataset_path(root: Path, preset: str, spec: ModelSpec, num_users: int, *, steps: int = 100_000,
                 noise: float = 0.05, mixture: Mixture | None = None) -> Path:
    """Named by what makes it differ (the expert model's key, the budgets, the noise, the mixture), so
    data from another profile or expert is never taken for this one's."""
    order = [[name, config] for name, config in (mixture or {}).items()]  # the order decides the contents
    tag = config_hash({"expert_model": spec.key, "noise": noise, **({"mixture": order} if mixture else {})})
    return Path(root) / "datasets" / f"{preset}-u{num_users}-s{spec.seed}-{steps}-{tag}.npz"


def intact(path: Path, log: Log) -> bool:
    """Whether a dataset is there and matches its manifest; a corrupted one is moved aside, said in one
    line naming the file and both hashes, to be collected again."""
    return path.exists() and intact_or_aside(path, log, "collecting it again")


def expert_datasets(root: Path, preset: str, spec: ModelSpec, *, steps: int = 100_000, noise: float = 0.05,
                    num_envs: int = 16, mixture: Mixture | None = None, log: Log = print) -> dict[str, Path]:
    """name (u<n>) -> dataset file of each training scenario of `spec`, collected unless intact ones
    are there. The expert model is made sure of either way (verified, or trained if it is missing or was
    moved aside): other trials of the sweep reuse it and must not train it side by side. With a
    `mixture`, each file holds equal shares of its behaviours' episodes, none filtered (the expert
    among them plays its trained model)."""
    paths = {f"u{s.num_users}": dataset_path(root, preset, spec, s.num_users, steps=steps, noise=noise,
                                             mixture=mixture)
             for s in spec.training}
    missing = {name: p for name, p in paths.items() if not intact(p, log)}
    for path in paths.values():
        if path not in missing.values():
            log(f"{path}: intact, kept")
    start = time.perf_counter()
    model, summary = pretrained_model(spec, root, spec.training[0], log=log)
    if not missing:
        return paths
    digest = recorded_sha256(model)  # verified by pretrained_model
    if summary:
        log(f"{spec.algorithm} expert {model.name}: " + ", ".join(f"{k} {v:.4g}" for k, v in summary.items()))
    for scenario, (name, path) in zip(spec.training, paths.items(), strict=True):
        if name not in missing:
            continue
        policy = registry.make(spec.algorithm, spec.config or None, scenario=scenario, seed=spec.seed)
        policy.load(model)
        policy.learning = False
        if mixture:
            behaviours = {name: policy if name == spec.algorithm else
                          registry.make(name, config or None, scenario=scenario, seed=spec.seed)
                          for name, config in mixture.items()}
            data = collect_mixture(behaviours, scenario, steps, seed=spec.seed, noise_std=noise,
                                   num_envs=num_envs)
        else:
            data = collect(policy, scenario, steps, seed=spec.seed, noise_std=noise, num_envs=num_envs)
        data.meta["wall_s"] = time.perf_counter() - start  # since the expert was asked for (benchmarks)
        data.meta.update(expert_model=model.name, expert_model_key=spec.key, expert_sha256=digest,
                         expert_config=spec.full_config(), expert_summary=summary)
        file_digest = data.save(path)
        meta = data.meta
        kept = (f"{meta['mixture_episodes_each']} of each of {', '.join(meta['mixture'])}, all kept "
                f"({meta['in_budget_fraction']:.0%} within the budget)" if mixture else
                f"{data.num_episodes}/{meta['collected_episodes']} episodes kept "
                f"({meta['kept_fraction']:.0%} within the budget)")
        log(f"{path}: {kept}, mean aoi {meta['mean_aoi_kept']:.3f}, sha256 {file_digest}")
    return paths


def dataset_digests(paths: dict[str, Path]) -> dict[str, str]:
    """SHA-256 of each dataset file, checked against its manifest (a corrupted file is refused, naming the
    path and both hashes); one pass over each file, none of it loaded."""
    for path in paths.values():
        verify(path)
    return {name: recorded_sha256(path) for name, path in paths.items()}


def expert_sha256(paths: dict[str, Path]) -> str:
    """The expert model's content hash the datasets' manifests name (one expert made them all)."""
    found = {read_meta(p).get("expert_sha256", "") for p in paths.values()}  # the files: verified before
    return found.pop() if len(found) == 1 else "none"
