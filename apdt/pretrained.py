"""Pre-trained models, cached by content hash: one file per (algorithm, config, seed, training scenarios,
datasets, models built on), shared by everything that asks for the same one. The `td3-lag` row of a seed,
the expert whose rollouts make the datasets (at the datasets' seed) and DT's online helper are one such
model, trained once (docs/protocol.md §5).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apdt import registry
from apdt.checkpoint import config_hash, intact_or_aside
from apdt.registry import PretrainSetup
from apdt.scenario import Scenario
from apdt.seeding import seed_everything

Log = Callable[[str], None]


@dataclass(frozen=True)
class ModelSpec:
    """Everything a pre-trained model depends on; its `key` names the cached file."""

    algorithm: str
    config: dict[str, Any]
    """Config overrides of `algorithm` (a sweep's, tuned values included)."""
    seed: int
    training: tuple[Scenario, ...]
    """The training scenarios pre-training cycles through."""
    datasets: dict[str, str] = field(default_factory=dict)
    """Dataset name -> SHA-256, for the methods that learn from the expert data."""
    builds_on: dict[str, str] = field(default_factory=dict)
    """Algorithm -> key of the pre-trained model it starts from (DT's helper: `td3-lag`'s)."""

    def full_config(self) -> dict[str, Any]:
        config = registry.build_config(registry.algorithm_class(self.algorithm),
                                       {**registry.variant_overrides(self.algorithm), **self.config} or None)
        return dataclasses.asdict(config)

    @property
    def key(self) -> str:
        """The target density is not part of it: one model serves every density; nor are the config
        fields that act only online (`online_only`: the frozen switch, APDT's cost target), so adding one
        never retrains a model."""
        online = registry.online_only(self.algorithm)
        config = registry.identity_fields(registry.algorithm_class(self.algorithm), self.full_config(),
                                          "keyed_when_set", "added_later")
        config = {k: v for k, v in config.items() if k not in online}
        return config_hash({"algorithm": self.algorithm, "config": config, "seed": self.seed,
                            "training": [s.config_hash() for s in self.training],
                            "datasets": self.datasets, "builds_on": self.builds_on})


def model_path(root: Path, spec: ModelSpec) -> Path:
    return Path(root) / "models" / f"{spec.algorithm}-{spec.key}.npz"


def verified_summary(path: Path, log: Log) -> dict[str, float] | None:
    """The summary of an intact cached model; a corrupted one is moved aside (said in one line, naming
    the file and both hashes) and None returned, so that it is trained again."""
    summary_file = path.with_suffix(".summary.json")
    if not (path.exists() and summary_file.exists()):
        return None
    return json.loads(summary_file.read_text()) if intact_or_aside(path, log, "training it again") else None


def pretrained_model(spec: ModelSpec, root: Path, scenario: Scenario, *,
                     datasets: dict[str, Path] | None = None, models: dict[str, Path] | None = None,
                     log: Log = print) -> tuple[Path, dict[str, float]]:
    """The cached model of `spec`, trained (resumably) if it is not there or not intact. `scenario`: what
    the model is built for (its observation width); `datasets` and `models`: the files behind the
    hashes in `spec`."""
    path = model_path(root, spec)
    summary = verified_summary(path, log)
    if summary is not None:
        return path, summary
    seed_everything(spec.seed)
    algo = registry.make(spec.algorithm, spec.config or None, scenario=scenario, seed=spec.seed)
    start = time.perf_counter()
    summary = algo.pretrain(PretrainSetup(spec.training, seed=spec.seed, datasets=datasets or {},
                                          models=models or {}, checkpoint=path.with_suffix(".partial.npz"),
                                          log=log))
    summary = {f"pretrain_{k}" if not k.startswith("pretrain") else k: float(v) for k, v in summary.items()}
    summary["pretrain_wall_s"] = algo.wall_s(start)  # every leg's, and loading
    check_finite(summary, f"{spec.algorithm} seed {spec.seed} pre-training")
    algo.save(path)
    path.with_suffix(".summary.json").write_text(json.dumps(summary, sort_keys=True))
    for partial in path.parent.glob(f"{path.stem}.partial*"):  # progress checkpoints, now superseded
        partial.unlink()
    return path, summary


class NonFiniteError(RuntimeError):
    """A NaN or infinite loss or metric: the run fails loudly and never counts as a result."""


def check_finite(values: dict[str, float], where: str) -> None:
    bad = [k for k, v in values.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise NonFiniteError(f"{where}: non-finite {', '.join(f'{k}={values[k]}' for k in bad)}")
