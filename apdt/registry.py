"""One interface and one registry for every method the suite compares (docs/protocol.md §4).

The harness drives every algorithm through the same life cycle and never branches on its name:

    algo = make(name, config, scenario=target, seed=seed)
    algo.pretrain(setup)                   # once per (algorithm, seed); no-op for heuristics
    for each online episode:
        obs = env.reset(); algo.begin_episode(obs)
        until truncated: a = algo.act(obs); obs = env.step(a); algo.observe(transition)
        metrics = algo.end_episode()       # online learners update here or in observe
    algo.save(path) / algo.load(path)

Observations and actions carry a leading batch axis (one row per env of a `BatchedUavAoi`).
"""

from __future__ import annotations

import abc
import contextlib
import dataclasses
import importlib
import json
import math
import os
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, NamedTuple

import numpy as np

from apdt.checkpoint import load_arrays, manifest_path, save_arrays
from apdt.scenario import Scenario, preset_of

Observation = dict[str, np.ndarray]


@dataclass(frozen=True)
class Transition:
    """One slot of a batch of envs, as the rollout hands it to `Algorithm.observe`."""

    obs: Observation
    action: np.ndarray
    reward: np.ndarray
    cost: np.ndarray
    next_obs: Observation
    truncated: np.ndarray
    info: dict[str, np.ndarray]


@dataclass(frozen=True)
class PretrainSetup:
    """What pre-training may use: the training scenarios, the run seed, and offline datasets."""

    scenarios: tuple[Scenario, ...]
    seed: int
    datasets: dict[str, Path] = field(default_factory=dict)
    """Training-scenario name -> dataset file (for the offline sequence models)."""
    models: dict[str, Path] = field(default_factory=dict)
    """Algorithm -> its pre-trained model at this seed, for each name in `builds_on` (DT's helper)."""
    checkpoint: Path | None = None
    """Where pre-training saves its progress, and resumes from if a checkpoint is already there."""
    log: Callable[[str], None] = print
    """Where progress lines go (one per batched episode)."""


@dataclass(frozen=True)
class NoConfig:
    """For algorithms without settings."""


def clock_path(checkpoint: str | Path) -> Path:
    """Where a progress checkpoint's clock lies (`Algorithm.checkpoint`)."""
    return Path(f"{checkpoint}.clock.json")


class Algorithm(abc.ABC):
    """Base class of every method. Subclasses set `name` and `config_cls` and implement `act`."""

    name: ClassVar[str]
    config_cls: ClassVar[type] = NoConfig
    resumed_from: Path | None = None
    """Set by `resume` when a checkpoint was loaded."""
    earlier_wall_s: float = 0.0
    """Seconds the legs before `resume` spent on the progress it loaded (0 when nothing was loaded)."""
    learning: bool = False
    """Whether episodes update the method; learners start True, the harness turns it off to evaluate
    or to collect data."""
    uses_datasets: ClassVar[bool] = False
    """Whether `pretrain` reads `PretrainSetup.datasets` (the harness then waits for the expert data and
    keys the cached model by the datasets' hashes)."""
    builds_on: ClassVar[tuple[str, ...]] = ()
    """Algorithms whose pre-trained model (same seed, same sweep config) `pretrain` starts from; the
    harness trains those first and passes them in `PretrainSetup.models`."""
    frozen: bool = False
    """The frozen control (config `online_learning = False`, set by `begin_online`): deployed as it was
    pre-trained, acting as its learning row acts online, but nothing it meets online changes it."""

    choices: ClassVar[dict[str, tuple[str, ...]]] = {}
    """Config fields that take one of a few values: field -> the values (`check_config`)."""
    shares: ClassVar[tuple[str, ...]] = ()
    """Config fields that are a share of something, in [0, 1) (`check_config`)."""

    def __init__(self, config: Any, scenario: Scenario, seed: int) -> None:
        self.check_config(config)  # a config instance given directly is checked too
        self.config = config
        self.scenario = scenario
        self.seed = seed

    def pretrain(self, setup: PretrainSetup) -> dict[str, float]:
        """Learn before deployment; returns summary metrics. Methods with nothing to learn keep this."""
        return {}

    def begin_episode(self, obs: Observation) -> None:
        """Called after every env reset, before the first `act`."""

    @abc.abstractmethod
    def act(self, obs: Observation) -> np.ndarray:
        """Actions in [-1, 1]^3, shape (num_envs, 3)."""

    def observe(self, transition: Transition) -> None:
        """Called after every slot; sequence models extend their context, online learners store it."""

    def end_episode(self) -> dict[str, float]:
        """Called when the episode is truncated; returns per-episode metrics (e.g. `lambda`, `loss`)."""
        return {}

    def use_recordings(self, recordings: dict[str, list[Any]]) -> None:
        """The online episodes, as recorded (one-episode Datasets), of the algorithms in `builds_on` at this
        run's density and seed, which a method may take in place of playing them itself (DT's helper);
        the default ignores them."""

    @classmethod
    def check_config(cls, config: Any) -> None:
        """Refuse (ValueError, naming the field) a config whose values are of the right type but not
        among the field's `choices` or not a share in [0, 1) (`shares`): called by `build_config`, so a
        sweep file's typo stops the sweep before any trial runs. A class may refuse more."""
        for name, allowed in cls.choices.items():
            if getattr(config, name) not in allowed:
                raise ValueError(f"{cls.name}.config.{name}={getattr(config, name)!r}: must be one of "
                                 f"{', '.join(map(repr, allowed))}")
        for name in cls.shares:
            if not 0.0 <= getattr(config, name) < 1.0:
                raise ValueError(f"{cls.name}.config.{name}={getattr(config, name)!r}: must be in [0, 1)")

    def pretrain_curves(self) -> dict[str, list[tuple[int, float]]]:
        """Metric histories of the pre-training, (step, value) by name, which every run deploying the
        model logs beside its episodes: `pretrain_curve_<name>` for each (step, value) list under
        `self.progress["curves"]` (DT, APDT, BC: training and held-out loss); none by default."""
        progress = getattr(self, "progress", None)
        curves = progress.get("curves", {}) if isinstance(progress, dict) else {}
        return {f"pretrain_curve_{name}": [(int(s), float(v)) for s, v in points]
                for name, points in curves.items() if points}

    def artifacts(self, folder: Path) -> list[Path]:
        """Extra files a finished run keeps beside its checkpoint (e.g. APDT's attention weights)."""
        return []

    def begin_online(self) -> None:
        """Called by the harness once the online phase's starting state (the pre-trained model) is
        loaded, before any checkpoint is restored or saved: a learner marks its replay buffer, so that
        online checkpoints hold only what the run adds (and need that model to be restored). A config
        with `online_learning = False` makes the run the frozen control (`frozen`); subclasses that
        override this call it first."""
        self.frozen = not getattr(self.config, "online_learning", True)

    @property
    def episodes_independent(self) -> bool:
        """Whether no episode changes what the method does in the next (learning off, or the frozen
        control): the harness may then play its episodes side by side in one batch, where each meets the
        users it would meet alone, from the same model."""
        return self.frozen or not self.learning

    def online_clocks(self) -> dict[str, float]:
        """Seconds this process has spent so far in named parts of the online phase (DT and APDT's
        fine-tuning variant: 'finetune'). The harness logs each part's seconds per episode (`<part>_s`)
        and their sum over the run (`<part>_wall_s`, a resumed run included), which
        benchmarks/estimate_profile.py scales by that part's own budget."""
        return {}

    # ------------------------------------------------------------------ persistence
    def state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Arrays and JSON-able values that `restore` needs; stateless methods keep the default."""
        return {}, {}

    def restore(self, arrays: dict[str, np.ndarray], values: dict[str, Any]) -> None:
        """Inverse of `state`."""

    def save(self, path: str | Path, replay: bool = True) -> str:
        """`replay=False` leaves out every replay buffer (arrays named `replay.*`, a helper's too): a
        policy to deploy, a fraction of the size, that cannot learn on from where it was."""
        arrays, values = self.state()
        if not replay:
            arrays = {k: v for k, v in arrays.items() if not (k.startswith("replay.") or ".replay." in k)}
        meta = {"algorithm": self.name, "config": dataclasses.asdict(self.config), "seed": self.seed,
                "values": values, "replay": replay, "preset": preset_of(self.scenario)}
        return save_arrays(path, arrays, meta)

    def resume(self, checkpoint: str | Path | None) -> Path | None:
        """The checkpoint path of an interruptible phase; loads it first if one was saved there."""
        self.resumed_from, self.earlier_wall_s = None, 0.0
        if checkpoint is None:
            return None
        path = Path(checkpoint)
        if path.exists() and manifest_path(path).exists():
            self.load(path)
            self.resumed_from = path
            with contextlib.suppress(OSError, ValueError, KeyError, TypeError):  # a lost clock counts 0 s
                self.earlier_wall_s = float(json.loads(clock_path(path).read_text())["wall_s"])
        return path

    def wall_s(self, started: float) -> float:
        """Seconds of an interruptible phase over all its legs (`started`: this leg's `perf_counter()`)."""
        return self.earlier_wall_s + time.perf_counter() - started

    def checkpoint(self, path: Path, started: float) -> None:
        """Save an interruptible phase's progress, and beside it the seconds its legs have spent on it
        (`wall_s`), so that a resumed phase reports its whole time. The clock stays out of the checkpoint
        itself: the finished model's file is the same for the same seed."""
        self.save(path)
        clock = clock_path(path)
        partial = clock.with_name(clock.name + ".tmp")  # replaced whole: a kill never leaves half a clock
        partial.write_text(json.dumps({"wall_s": self.wall_s(started)}))
        os.replace(partial, clock)

    def load(self, path: str | Path) -> None:
        arrays, meta = load_arrays(path)
        if meta["algorithm"] != self.name:
            raise ValueError(f"{path}: checkpoint of {meta['algorithm']!r}, not {self.name!r}")
        self.seed = meta["seed"]  # streams derived from it later (episode seeds) continue the same way
        self.restore(arrays, meta["values"])


#: Built-in algorithms: name -> "module:Class", imported on first use.
_REGISTRY: dict[str, str] = {
    "hover-oldest": "baselines.heuristics:HoverOldest",
    "fly-oldest": "baselines.heuristics:FlyOldest",
    "paced-oldest": "baselines.heuristics:PacedOldest",
    "random": "baselines.heuristics:RandomPolicy",
    "td3-lag": "baselines.td3_lag:TD3Lag",
    "sac-lag": "baselines.sac_lag:SACLag",
    "ipo": "baselines.ipo:IPO",
    "dt": "baselines.dt:DT",
    "apdt": "apdt.prompt_dt:APDT",
    "bc": "apdt.imitation:BehaviourCloning",
    "bc-cost": "apdt.imitation:CostConditionedCloning",
}


#: Built-in variants: name -> (algorithm it is a setting of, config overrides). `apdt` and `dt` are the
#: paper's; the pointer head and `-ext` (the representation) are this suite's extensions;
#: `<method>-frozen` is a learned method's frozen control (learning off online, from the same pre-trained
#: model: docs/protocol.md §5.3).
_VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "apdt-pointer": ("apdt", {"user_head": "pointer"}),
    "dt-pointer": ("dt", {"user_head": "pointer"}),
    # the representation extension (apdt/extension.py), the method unchanged: read beside the paper's rows
    "dt-ext": ("dt", {"representation": "extension"}),
    "apdt-ext": ("apdt", {"representation": "extension"}),
    # positive controls (docs/sequence_models.md): a cloner of one behaviour, in this suite's stack and
    # in the paper's, each read against its teacher
    "bc-paced": ("bc", {"behaviour": "paced-oldest", "teacher": "paced-oldest"}),
    "bc-paced-paper": ("bc", {"behaviour": "paced-oldest", "teacher": "paced-oldest", "stack": "paper"}),
    "bc-expert": ("bc", {"behaviour": "td3-lag", "teacher": "td3-lag-frozen"}),
    "bc-expert-paper": ("bc", {"behaviour": "td3-lag", "teacher": "td3-lag-frozen", "stack": "paper"}),
    # DT on the whole mixture, frozen, deployed at one behaviour's return: does return conditioning select
    # the behaviour? (the representation extension's and the paper's)
    "dt-ext-paced": ("dt-ext", {"target_behaviour": "paced-oldest", "teacher": "paced-oldest",
                                "online_learning": False}),
    "dt-paced": ("dt", {"target_behaviour": "paced-oldest", "teacher": "paced-oldest",
                        "online_learning": False}),
}
LEARNED = ("td3-lag", "sac-lag", "ipo", "dt", "apdt")
"""The paper's learned methods (each has a frozen control)."""
DRL = ("td3-lag", "sac-lag", "ipo")
FROZEN_SUFFIX = "-frozen"
SCRATCH_SUFFIX = "-scratch"
for _name in DRL:  # untrained DRL rows: the paper's "retrained from scratch" premise
    _VARIANTS[_name + SCRATCH_SUFFIX] = (_name, {"from_scratch": True})
for _name in DRL:  # the representation extension for the DRL methods (apdt/extension.py's ranked view)
    _VARIANTS[_name + "-ext"] = (_name, {"representation": "extension"})
EXTENSIONS = ("apdt-pointer", "dt-pointer", "dt-ext", "apdt-ext", *(d + "-ext" for d in DRL))
for _name in (*LEARNED, *EXTENSIONS, *(d + SCRATCH_SUFFIX for d in DRL)):
    _VARIANTS[_name + FROZEN_SUFFIX] = (_name, {"online_learning": False})


class FrontierKnob(NamedTuple):
    """A deployment target a frontier sweeps, described once for the sweep files, the rows and the report."""

    letter: str
    """Of the row name: `<row>-<letter><target>`."""
    target: str
    """The token it sets at slot 1."""
    unit: str
    """What a target value is a multiple of, as the frontier figure labels it."""
    meaning: str
    """What the sweep file's values are, in words."""
    rows: str
    """The algorithm whose config has the field (its variants have it too)."""
    panel: str
    """The frontier figure's panel title."""


FRONTIER_KNOBS = {
    "target_cost": FrontierKnob("c", "C(1)", "x budget", "fractions of the budget", "apdt",
                                "cost targets (APDT's token)"),
    "target_return": FrontierKnob("r", "R(1)", "x its rule's", "multiples of the rule's R(1)", "dt",
                                  "return targets (DT: no cost token)")}
"""The deployment targets a frontier sweeps, by config field: APDT's cost-to-go C(1) as a fraction of the
budget (a sweep's `target_costs`), DT's return-to-go R(1) as a multiple of its rule's (`target_returns`)."""


def frontier_row(row: str, target: float, knob: str = "target_cost") -> str:
    """The name of `row` deployed at `target` of `knob` (the frontier, C9): `<row>-c0.9`, `<row>-r1.1`."""
    return f"{row}-{FRONTIER_KNOBS[knob].letter}{target:g}"


ONLINE_ONLY_FIELDS = "online_only"
"""Name of a config class's tuple of fields that act only online: a variant that sets nothing else
deploys its parent's pre-trained model (`pretrains_as`)."""


def register_variant(name: str, algorithm: str, overrides: dict[str, Any]) -> None:
    """Add a row that is `algorithm` with config `overrides` under its own name (an ablation, say);
    `algorithm` may itself be a variant. The same definition again is a no-op; a taken name is refused."""
    if name in _REGISTRY:
        raise ValueError(f"variant {name!r}: already the name of an algorithm")
    if _VARIANTS.get(name, (algorithm, overrides)) != (algorithm, overrides):
        raise ValueError(f"variant {name!r}: already defined as {_VARIANTS[name]!r}")
    if algorithm not in _REGISTRY and algorithm not in _VARIANTS:
        raise ValueError(f"variant {name!r}: algorithm={algorithm!r} unknown")
    build_config(algorithm_class(algorithm), {**variant_overrides(algorithm), **overrides})  # refuses typos
    _VARIANTS[name] = (algorithm, dict(overrides))


def parent(name: str) -> str:
    """The name a variant modifies, one step up its chain (`apdt-pointer-frozen` -> `apdt-pointer`); a
    registered algorithm or an unknown name is its own."""
    return _VARIANTS[name][0] if name in _VARIANTS else name


def base_algorithm(name: str) -> str:
    """The registered algorithm a name runs: itself, or what its variant chain ends at."""
    while name in _VARIANTS:
        name = _VARIANTS[name][0]
    return name


def online_only(name: str) -> frozenset[str]:
    """The config fields of a name's class that change only what it does online."""
    return frozenset(getattr(algorithm_class(name).config_cls, ONLINE_ONLY_FIELDS, ()))


def pretrains_as(name: str, extra: Callable[[str], dict[str, Any]] | None = None) -> str:
    """The row whose pre-trained model `name` deploys: itself, or, up its variant chain, the first
    ancestor reached through variants whose own overrides (and `extra(link)`, a sweep's `[config.link]`)
    touch only online fields (the frozen controls: one pre-training serves both rows)."""
    online = online_only(name)
    extra = extra or (lambda link: {})
    while name in _VARIANTS and set(_VARIANTS[name][1]) | set(extra(name)) <= online:
        name = _VARIANTS[name][0]
    return name


def lineage(name: str) -> list[tuple[str, dict[str, Any]]]:
    """(name, its own overrides) from the base algorithm (with {}) down to `name`."""
    chain = [(name, {})]
    while chain[-1][0] in _VARIANTS:
        parent, overrides = _VARIANTS[chain[-1][0]]
        chain[-1] = (chain[-1][0], overrides)
        chain.append((parent, {}))
    return chain[::-1]


def variant_overrides(name: str) -> dict[str, Any]:
    """The config overrides a name applies on top of its base algorithm's defaults ({} for an algorithm)."""
    merged: dict[str, Any] = {}
    for _, overrides in lineage(name):
        merged.update(overrides)
    return merged


def register(name: str, target: str) -> None:
    """Add an algorithm: `target` is "module:Class" of an `Algorithm` subclass. Registering a name again
    with the same target is a no-op; a name that already names another target is refused."""
    if name in _VARIANTS:
        raise ValueError(f"algorithm {name!r}: already the name of a variant")
    if _REGISTRY.get(name, target) != target:
        raise ValueError(f"algorithm {name!r}: already registered as {_REGISTRY[name]!r}, not {target!r}")
    _REGISTRY[name] = target


def names() -> list[str]:
    """Every name `make` accepts: the algorithms, then the variants."""
    return [*_REGISTRY, *_VARIANTS]


def builtin_names() -> list[str]:
    """The names this package defines itself (not a plugin's or a sweep file's)."""
    return list(_BUILTIN)


def with_helpers(names: list[str] | tuple[str, ...]) -> list[str]:
    """`names` and, after them, the algorithms they build on (`Algorithm.builds_on`), each once."""
    out = list(dict.fromkeys(names))
    for name in out:  # grows while it is read: helpers of helpers too
        out += [b for b in algorithm_class(name).builds_on if b not in out]
    return out


def algorithm_class(name: str) -> type[Algorithm]:
    """The class a name (algorithm or variant) runs."""
    base = base_algorithm(name)
    if base not in _REGISTRY:
        raise ValueError(f"algorithm={name!r}: unknown, choose one of {', '.join(names())}")
    module, _, attr = _REGISTRY[base].partition(":")
    return getattr(importlib.import_module(module), attr)


MAX_COUNT = 10_000_000
"""The largest integer setting accepted (episodes, steps, sizes): more is a typo, not a budget."""


def check_setting(where: str, value: Any, hint: Any, may_be_zero: bool, may_be_negative: bool) -> None:
    """One config value against its field's type: ints are counts (>= 1, or >= 0 where a field says so,
    at most MAX_COUNT), floats finite and >= 0 unless the field may be negative; raises ValueError."""
    if hint is bool:
        ok, expected = isinstance(value, bool), "true or false"
    elif hint is int:
        low = 0 if may_be_zero else 1
        ok = isinstance(value, int) and not isinstance(value, bool) and low <= value <= MAX_COUNT
        expected = f"an integer in [{low}, {MAX_COUNT}]"
    elif hint is float:
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
              and (may_be_negative or value >= 0))
        expected = "a finite number" + ("" if may_be_negative else " >= 0")
    elif hint is str:
        ok, expected = isinstance(value, str), "a string"
    else:
        return
    if not ok:
        raise ValueError(f"{where}={value!r}: expected {expected}")


def identity_fields(cls: type[Algorithm], config: dict[str, Any], *attributes: str) -> dict[str, Any]:
    """`config` (a config as a dict) without the fields that the config class names under any of
    `attributes` and that hold their default: `added_later` (fields added after runs were published, so
    that adding one changes no run's or model's identity) and, for the model key, `keyed_when_set`."""
    names = {n for a in attributes for n in getattr(cls.config_cls, a, ())}
    defaults = {f.name: f.default for f in dataclasses.fields(cls.config_cls) if f.name in names}
    return {k: v for k, v in config.items() if not (k in defaults and v == defaults[k])}


def build_config(cls: type[Algorithm], config: Any = None) -> Any:
    """A config dataclass from None (defaults), a dict of overrides (each checked against its field's
    type and range), or an instance. A config class may name `may_be_zero` and `may_be_negative` fields."""
    if config is None:
        return cls.config_cls()
    if isinstance(config, cls.config_cls):
        return config
    if not isinstance(config, dict):
        raise ValueError(f"{cls.name}.config: expected a dict or {cls.config_cls.__name__}")
    hints = typing.get_type_hints(cls.config_cls)
    zero = getattr(cls.config_cls, "may_be_zero", ())
    negative = getattr(cls.config_cls, "may_be_negative", ())
    known = {f.name for f in dataclasses.fields(cls.config_cls)}
    for key, value in config.items():
        if key not in known:
            raise ValueError(f"{cls.name}.config.{key}: unknown field")
        check_setting(f"{cls.name}.config.{key}", value, hints[key], key in zero, key in negative)
    built = cls.config_cls(**config)
    cls.check_config(built)
    return built


def make(name: str, config: Any = None, *, scenario: Scenario, seed: int = 0) -> Algorithm:
    """Instantiate a registered algorithm or variant for the scenario it will be deployed in; a dict
    `config` overrides the variant's own overrides, a config instance is taken as it is."""
    return algorithm_class(name)(resolve_config(name, config), scenario, seed)


def resolve_config(name: str, config: Any = None) -> Any:
    """The config dataclass `make(name, config)` builds, without building the algorithm (its networks):
    the variant's overrides under a dict `config`; a config instance as it is."""
    cls = algorithm_class(name)
    overrides = variant_overrides(name)
    if overrides and (config is None or isinstance(config, dict)):
        config = {**overrides, **(config or {})}
    return build_config(cls, config)


_BUILTIN = tuple(names())
