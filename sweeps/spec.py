"""A sweep definition: one TOML file in `sweeps/` per experiment and profile (docs/protocol.md §5, §6).

The file is the whole experiment: scenarios, the (algorithm, density, seed) grid, the budgets of the
profile, the expert data, and per-algorithm config overrides (plus an optional file of tuned values).
Everything is validated here, before any work starts, so bad input fails with one line naming the field.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from apdt import registry
from apdt.scenario import PRESETS, Scenario

SWEEPS_DIR = Path(__file__).resolve().parent
PROFILES = ("smoke", "quick", "paper", "ablation", "sensitivity")
TUNED_AT = "# tuned at: "
"""The line of a tuned file that states the budgets its values were tuned at (the report shows it)."""


class SweepError(ValueError):
    """A sweep file that cannot run; the message names the file and the field."""


MAX_SEED = 2**31 - 1
"""Seeds are 31-bit (derive_seed's range): a larger one is refused, not wrapped."""
MAX_CELLS = 10_000
"""The most online runs one sweep file may define (the paper profile has 385)."""
MAX_EPISODES = 100_000
"""The most online or evaluation episodes per run (the paper's runs have 200)."""
MAX_EXPERT_STEPS = 10_000_000
"""The most slots of expert data per training scenario (the paper's: 100 000)."""
MAX_FILE_BYTES = 1 << 20
"""A sweep file larger than this is refused before it is parsed."""
NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]*"
"""What an experiment name (and so a report folder) and a sweep file's name may be."""


@dataclass(frozen=True)
class DataSpec:
    users: tuple[int, ...] = (11, 13, 15)
    """Fixed populations of the training scenarios (the paper's)."""
    expert: str = "td3-lag"
    """Algorithm whose pre-trained model (the sweep's config for it, at `seed`) is rolled out in each
    training scenario to collect the datasets; `td3-lag`: the `td3-lag` row's model at that seed."""
    expert_steps: int = 100_000
    """Slots collected per training scenario (the paper: 100 000)."""
    noise: float = 0.05
    """Std of the Gaussian action noise while collecting."""
    seed: int = 0
    """Seed of the expert data; the same datasets serve every run seed."""
    mixture: tuple[str, ...] = ()
    """A behaviour mixture in place of the expert's in-budget episodes: heuristics (or variants of them)
    and the expert itself, equal shares of `expert_steps`, every episode kept (docs/baselines.md)."""


@dataclass(frozen=True)
class Sweep:
    experiment: str
    """MLflow experiment (and report folder) name."""
    profile: str
    """smoke | quick | paper: which `apdt reproduce --profile` runs this file."""
    preset: str
    """Scenario preset of training and target scenarios."""
    algorithms: tuple[str, ...]
    densities: tuple[float, ...]
    seeds: tuple[int, ...]
    online_episodes: int
    """Online episodes per run (the x-axis of Fig. 3)."""
    data: DataSpec = DataSpec()
    config: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per-algorithm config overrides (tuned values merged in, file values win)."""
    tuned: str | None = None
    """TOML of tuned per-algorithm values, relative to `sweeps/` (written by `apdt tune`)."""
    tuned_at: str = ""
    """What the tuned file says its values were tuned at (its `# tuned at:` line); set by parsing."""
    budgets: str | None = None
    """TOML of per-algorithm budgets shared by several sweep files, relative to `sweeps/` (the measured
    pre-training budgets of the paper-scale files: `budgets/paper.toml`): merged over the tuned values,
    under the file's own `[config]`."""
    fig3_density: float = 20.0
    """The density of Fig. 3 (the paper's rho = 20)."""
    checkpoint_every: int = 10
    """Online episodes between trial checkpoints (and metric batches)."""
    max_failures: int = 2
    """Retries of a crashed trial (from its last checkpoint)."""
    plugins: dict[str, str] = field(default_factory=dict)
    """Extra algorithms: name -> "module:Class", registered in the driver and in every trial."""
    variants: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Extra rows: name -> {algorithm = "...", config = {...}, densities = [...]}, registered like the
    plugins; a variant takes its algorithm's `[config.<algorithm>]`, then its own overrides, then
    `[config.<name>]`; `densities` (default: all of the sweep's) restricts where it runs."""
    eval_episodes: int = 10
    """Episodes after the online phase with learning off and deterministic actions (0: none)."""
    pretrain_episodes: int | None = None
    """One pre-training budget for every DRL method (each algorithm whose config has this field: TD3-Lag,
    SAC-Lag, IPO, the expert); None: their default, 1 920."""
    target_costs: tuple[float, ...] = ()
    """The frontier (C9): APDT's initial cost-to-go C(1) as fractions of the budget; every row of
    `algorithms` with a `target_cost` setting (frozen and positive controls aside: a row with a `teacher`)
    also runs once per target as `<row>-c<target>`, deploying the row's own pre-trained model."""
    target_returns: tuple[float, ...] = ()
    """The same for DT's return-to-go R(1), as multiples of its rule's value: every row with a
    `target_return` setting (DT and its variants) also runs as `<row>-r<target>`."""
    runs_after: tuple[str, ...] = ()
    """Sweep files of the same profile (names in `sweeps/`) that `apdt reproduce` runs before this one:
    in one results folder it reuses their data and models, so its stage clocks hold only its own work."""
    source: str = ""
    """The file this came from."""

    def densities_of(self, algorithm: str) -> tuple[float, ...]:
        only = self.variants.get(algorithm, {}).get("densities")
        return self.densities if only is None else tuple(d for d in self.densities if d in only)

    def cells(self) -> list[tuple[str, float, int]]:
        """The online grid: (algorithm, density, seed) of every run."""
        return [(a, d, s) for a in self.algorithms for d in self.densities_of(a) for s in self.seeds]

    def scenario(self, density: float) -> Scenario:
        return Scenario.preset(self.preset, density=density)

    def training_scenarios(self) -> tuple[Scenario, ...]:
        return tuple(Scenario.preset(self.preset, num_users=n) for n in self.data.users)

    def algorithm_config(self, name: str) -> dict[str, Any]:
        """The overrides `registry.make(name, ...)` gets: down the variant chain from the base algorithm,
        each name's `[config.<name>]` after that variant's own overrides."""
        merged: dict[str, Any] = {}
        for link, own in registry.lineage(name):
            merged.update(own)
            merged.update(self.config.get(link, {}))
        if self.pretrain_episodes is not None and has_drl_budget(name):
            merged["pretrain_episodes"] = self.pretrain_episodes
        return merged

    def pretrains_as(self, name: str) -> str:
        """The row whose pre-trained model `name` deploys in this sweep (`registry.pretrains_as`, with the
        sweep's own `[config.<variant>]` counted): a frozen control shares its method's."""
        return registry.pretrains_as(name, lambda link: self.config.get(link, {}))

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def has_drl_budget(name: str) -> bool:
    """Whether an algorithm pre-trains for a number of episodes (the DRL methods), which the sweep's one
    `pretrain_episodes` then sets."""
    fields = dataclasses.fields(registry.algorithm_class(name).config_cls)
    return any(f.name == "pretrain_episodes" for f in fields)


def register_plugins(plugins: dict[str, str]) -> None:
    for name, target in plugins.items():
        registry.register(name, target)


def plugin_files(sweep: Sweep) -> tuple[str, ...]:
    """The source files of the modules a sweep file's `[plugins]` loads: code the commit may not hold."""
    files = (getattr(importlib.import_module(t.partition(":")[0]), "__file__", None)
             for t in sweep.plugins.values())
    return tuple(sorted({f for f in files if f}))


def sweep_names() -> list[str]:
    """The names of the sweep files in `sweeps/`, in file-name order."""
    return sorted(path.stem for path in SWEEPS_DIR.glob("*.toml"))


def profile_sweeps(profile: str, strict: bool = True) -> list[str]:
    """The sweep files of a profile, by name: the one named like the profile first (`quick`, `paper`),
    then the others in file-name order (`quick-contested`, `paper-contested`), each moved after the files
    its `runs_after` names. A file in `sweeps/` that cannot be read, a `runs_after` that is not a list of
    the profile's file names, or a cycle of them is a SweepError; with `strict=False` (the CLI's help) an
    unreadable file is left out and the order is kept as far as it can be."""
    after: dict[str, list[str]] = {}
    for stem in sweep_names():
        try:
            table = read_table(SWEEPS_DIR / f"{stem}.toml")
        except SweepError:
            if strict:
                raise
            continue
        if table.get("profile") == profile:
            names = table.get("runs_after", [])
            if not isinstance(names, list) or not all(isinstance(name, str) for name in names):
                if strict:
                    raise SweepError(f"{SWEEPS_DIR / stem}.toml: runs_after={names!r}: expected a list of "
                                     "sweep-file names")
                names = []
            after[stem] = names
    for stem, names in after.items():
        for name in names:
            if name not in after and strict:
                raise SweepError(f"{SWEEPS_DIR / stem}.toml: runs_after: {name!r} is no sweep file of "
                                 f"profile {profile!r} ({', '.join(after)})")
    base = sorted(after, key=lambda stem: (stem != profile, stem))
    order: list[str] = []
    try:
        for stem in base:
            _place(stem, after, order, ())
    except SweepError:
        if strict:
            raise
        return base
    return order


def _place(stem: str, after: dict[str, list[str]], order: list[str], path: tuple[str, ...]) -> None:
    """Append `stem` to `order` once, after the files it runs after (depth first; a cycle is refused)."""
    if stem in order or stem not in after:
        return
    if stem in path:
        raise SweepError(f"{SWEEPS_DIR / stem}.toml: runs_after: a cycle ({' -> '.join((*path, stem))})")
    for name in after[stem]:
        _place(name, after, order, (*path, stem))
    order.append(stem)


def resolve(name_or_path: str | Path) -> Path:
    """A sweep file given as a path (with or without `.toml`), a name in `sweeps/` (`smoke`), or
    `sweeps/NAME` from anywhere."""
    given = Path(name_or_path)
    stem = given.name.removesuffix(".toml")
    candidates = [given, given.with_name(f"{given.name}.toml"), SWEEPS_DIR / f"{stem}.toml"]
    if given.parent != Path(".") and given.parent.name != SWEEPS_DIR.name:
        candidates.pop()  # another folder's file is not looked for in sweeps/
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    names = ", ".join(sweep_names())
    raise SweepError(f"{name_or_path}: no such sweep file; give a path or one of the names in "
                     f"{SWEEPS_DIR}: {names}")


def read_table(path: Path) -> dict[str, Any]:
    """The TOML table of a sweep file, or a SweepError naming it: too large, not UTF-8, not TOML."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise SweepError(f"{path}: {size} bytes, more than a sweep file can be ({MAX_FILE_BYTES})")
        return tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as error:
        raise SweepError(f"{path}: not UTF-8 text (byte {error.start})") from None
    except tomllib.TOMLDecodeError as error:
        raise SweepError(f"{path}: not valid TOML ({error})") from None
    except OSError as error:
        raise SweepError(f"{path}: cannot read ({error.strerror})") from None


def load(name_or_path: str | Path) -> Sweep:
    path = resolve(name_or_path)
    return parse(read_table(path), str(path))


def _int_at_least(value: Any, low: int) -> bool:
    """TOML integers only (a bool is an int to Python, not to a sweep file)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _typed(raw: dict, key: str, kind: type | tuple[type, ...], where: str, default: Any = ...) -> Any:
    if key not in raw:
        if default is ...:
            raise SweepError(f"{where}.{key}: missing")
        return default
    value = raw[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise SweepError(f"{where}.{key}={value!r}: expected {getattr(kind, '__name__', kind)}")
    return value


def parse(raw: dict[str, Any], source: str = "<sweep>") -> Sweep:
    """Validate a parsed TOML table; every error names `source`, then the field (`FILE: data.seed=-1:
    must be in ...`)."""
    try:
        return _parse(raw, source)
    except SweepError as error:
        text = str(error)
        if text.startswith(source + "."):  # the file, then its field, apart
            raise SweepError(f"{source}: {text[len(source) + 1:]}") from None
        raise


def _parse(raw: dict[str, Any], source: str) -> Sweep:
    where = source
    known = {f.name for f in dataclasses.fields(Sweep)} - {"source", "tuned_at"}
    for key in raw:
        if key not in known:
            raise SweepError(f"{where}: unknown field {key!r}")
    experiment = _typed(raw, "experiment", str, where)
    if not re.fullmatch(NAME, experiment):
        raise SweepError(f"{where}.experiment={experiment!r}: use letters, digits, '_', '.', '-' only")
    plugins = {str(k): str(v) for k, v in _typed(raw, "plugins", dict, where, {}).items()}
    beside = Path(source).resolve().parent
    if plugins and Path(source).is_file() and str(beside) not in sys.path:
        sys.path.append(str(beside))  # a plugin module beside its sweep file; Ray's workers get sys.path
    for name, target in plugins.items():  # importable before anything is registered
        module, _, attr = target.partition(":")
        try:
            getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError, ValueError) as error:
            raise SweepError(f"{where}.plugins.{name}: cannot import {target!r} ({error})") from None
    register_plugins(plugins)
    known = {*registry.builtin_names(), *plugins}  # what this file may name: not another file's rows
    variants = _variants(_typed(raw, "variants", dict, where, {}), f"{where}.variants", known)
    known |= set(variants)
    profile = _typed(raw, "profile", str, where)
    if profile not in PROFILES:
        raise SweepError(f"{where}.profile={profile!r}: choose one of {', '.join(PROFILES)}")
    preset = _typed(raw, "preset", str, where)
    if preset not in PRESETS:
        raise SweepError(f"{where}.preset={preset!r}: unknown, choose one of {', '.join(PRESETS)}")
    algorithms = tuple(_typed(raw, "algorithms", list, where))
    for name in algorithms:
        if name not in known:
            raise SweepError(f"{where}.algorithms: {name!r} unknown, choose from {', '.join(sorted(known))} "
                             "(or declare it in [variants])")
    if not algorithms or len(set(algorithms)) != len(algorithms):
        raise SweepError(f"{where}.algorithms: give each algorithm once, at least one")
    densities = _typed(raw, "densities", list, where)
    if not densities or not all(isinstance(d, (int, float)) and not isinstance(d, bool) for d in densities):
        raise SweepError(f"{where}.densities={densities!r}: expected a non-empty list of numbers")
    densities = tuple(float(d) for d in densities)
    seeds = tuple(_typed(raw, "seeds", list, where))
    if (not seeds or not all(_int_at_least(s, 0) and s <= MAX_SEED for s in seeds)
            or len(set(seeds)) != len(seeds) or len(set(densities)) != len(densities)):
        shown = repr(list(seeds)) if len(seeds) <= 8 else f"[{len(seeds)} values]"
        raise SweepError(f"{where}.seeds={shown}, densities: distinct values, seeds integers in "
                         f"[0, {MAX_SEED}]")
    if len(seeds) * len(densities) * len(algorithms) > MAX_CELLS:
        raise SweepError(f"{where}: {len(algorithms)} algorithms x {len(densities)} densities x "
                         f"{len(seeds)} seeds = {len(seeds) * len(densities) * len(algorithms)} runs, "
                         f"more than {MAX_CELLS}")
    for density in densities:
        try:
            Scenario.preset(preset, density=density)
        except ValueError as error:
            raise SweepError(f"{where}.densities: {error}") from None
    episodes = _typed(raw, "online_episodes", int, where)
    if not 1 <= episodes <= MAX_EPISODES:
        raise SweepError(f"{where}.online_episodes={episodes}: must be in [1, {MAX_EPISODES}]")
    eval_episodes = _typed(raw, "eval_episodes", int, where, 10)
    if not 0 <= eval_episodes <= MAX_EPISODES:
        raise SweepError(f"{where}.eval_episodes={eval_episodes}: must be in [0, {MAX_EPISODES}]")
    data = _data(_typed(raw, "data", dict, where, {}), f"{where}.data", preset)
    tuned = _typed(raw, "tuned", str, where, None)
    budgets = _typed(raw, "budgets", str, where, None)
    config, tuned_at = _merged_config(raw, tuned, budgets, where)
    for key, low, high in (("checkpoint_every", 1, MAX_EPISODES), ("max_failures", 0, 100)):
        if key in raw and not (_int_at_least(raw[key], low) and raw[key] <= high):
            raise SweepError(f"{where}.{key}={raw[key]!r}: must be an integer in [{low}, {high}]")
    for name, spec in variants.items():
        if set(spec.get("densities", densities)) - set(densities):
            raise SweepError(f"{where}.variants.{name}.densities: must be among the densities "
                             f"{list(densities)}")
    budget = _typed(raw, "pretrain_episodes", int, where, None)
    if budget is not None and not 1 <= budget <= MAX_EPISODES:
        raise SweepError(f"{where}.pretrain_episodes={budget}: must be in [1, {MAX_EPISODES}]")
    for name, values in config.items():
        if name not in known:
            raise SweepError(f"{where}.config.{name}: unknown algorithm, choose from "
                             f"{', '.join(sorted(known))}")
        if "pretrain_episodes" in values and has_drl_budget(name):
            raise SweepError(f"{where}.config.{name}.pretrain_episodes: set the top-level pretrain_episodes "
                             "instead (one budget for every DRL method)")
    for name, spec in variants.items():
        if "pretrain_episodes" in spec["config"] and has_drl_budget(name):
            raise SweepError(f"{where}.variants.{name}.config.pretrain_episodes: set the top-level "
                             "pretrain_episodes instead (one budget for every DRL method)")
    frontiers = {knob: _targets(raw, knob, where) for knob in registry.FRONTIER_KNOBS}
    tables = _typed(raw, "config", dict, where, {})

    def control(row: str) -> bool:  # a positive control (a row with a teacher) keeps its one deployment
        return bool({**registry.variant_overrides(row), **tables.get(row, {})}.get("teacher"))

    for knob, targets in frontiers.items():
        rows = [a for a in algorithms if targets and not a.endswith(registry.FROZEN_SUFFIX) and not control(a)
                and knob in {f.name for f in dataclasses.fields(registry.algorithm_class(a).config_cls)}]
        if targets and not rows:
            raise SweepError(f"{where}.{knob}s: no row of `algorithms` has a {knob} setting "
                             f"({registry.FRONTIER_KNOBS[knob].rows} and its variants do)")
        for row in rows:
            for target in targets:
                name = registry.frontier_row(row, target, knob)
                if name in algorithms:  # a listed row, or a variant, would be made twice
                    raise SweepError(f"{where}.algorithms: {name} is also the name of {row}'s frontier "
                                     f"target at {knob} = {target:g}: rename it")
                variants[name] = {"algorithm": row, "config": {knob: target},
                                  **({"densities": variants[row]["densities"]}
                                     if "densities" in variants.get(row, {}) else {})}
                registry.register_variant(name, row, {knob: target})
                algorithms += (name,)
    runs_after = tuple(_typed(raw, "runs_after", list, where, []))
    if not all(isinstance(name, str) and re.fullmatch(NAME, name)
               for name in runs_after) or len(set(runs_after)) != len(runs_after):
        raise SweepError(f"{where}.runs_after={list(runs_after)!r}: expected distinct sweep-file names")
    fig3 = float(_typed(raw, "fig3_density", (int, float), where, 20.0))
    if fig3 not in densities:
        raise SweepError(f"{where}.fig3_density={fig3:g}: must be one of the densities {list(densities)}")
    sweep = Sweep(
        experiment=experiment, profile=profile, preset=preset,
        algorithms=algorithms, densities=densities, seeds=seeds, online_episodes=episodes, data=data,
        config=config, tuned=tuned, budgets=budgets, fig3_density=fig3,
        checkpoint_every=_typed(raw, "checkpoint_every", int, where, 10),
        max_failures=_typed(raw, "max_failures", int, where, 2), plugins=plugins, variants=variants,
        eval_episodes=eval_episodes, pretrain_episodes=budget, tuned_at=tuned_at, source=source,
        target_costs=frontiers["target_cost"], target_returns=frontiers["target_return"],
        runs_after=runs_after)
    _check_mixture(data, f"{where}.data")
    needed = {*registry.with_helpers(algorithms), data.expert, *data.mixture, *config}
    for name in sorted(needed):  # every config builds, or the sweep does not start
        overrides = sweep.algorithm_config(name)
        try:
            registry.build_config(registry.algorithm_class(name), overrides or None)
        except (ValueError, TypeError) as error:
            raise SweepError(f"{where}.config.{name}: {error}") from None
    return sweep


def _variants(raw: dict[str, Any], where: str, known: set[str]) -> dict[str, dict[str, Any]]:
    """`[variants.NAME]` tables of `algorithm = "..."` and optional `config = {...}`, `densities = [...]`,
    checked whole, then registered, bases first (a variant may build on another of the file's)."""
    out = {}
    for name, spec in raw.items():
        if not isinstance(spec, dict) or set(spec) - {"algorithm", "config", "densities"} \
                or "algorithm" not in spec:
            raise SweepError(f"{where}.{name}: expected a table with algorithm = \"...\" and optional "
                             "config = {...}, densities = [...]")
        if not isinstance(spec["algorithm"], str) or not isinstance(spec.get("config", {}), dict):
            raise SweepError(f"{where}.{name}: algorithm must be a string and config a table")
        densities = spec.get("densities")
        if densities is not None and (not isinstance(densities, list) or not densities or not all(
                isinstance(d, (int, float)) and not isinstance(d, bool) for d in densities)):
            raise SweepError(f"{where}.{name}.densities={densities!r}: expected a non-empty list of numbers")
        out[name] = {"algorithm": spec["algorithm"], "config": dict(spec.get("config", {}))}
        if densities is not None:
            out[name]["densities"] = [float(d) for d in densities]
    pending = dict(out)
    while pending:
        ready = [n for n, spec in pending.items() if spec["algorithm"] in known or spec["algorithm"] in out
                 and spec["algorithm"] not in pending]
        if not ready:
            name, spec = next(iter(pending.items()))
            raise SweepError(f"{where}.{name}: variant {name!r}: algorithm={spec['algorithm']!r} unknown")
        for name in ready:
            try:
                registry.register_variant(name, pending[name]["algorithm"], pending[name]["config"])
            except (ValueError, TypeError) as error:
                raise SweepError(f"{where}.{name}: {error}") from None
            del pending[name]
    return out


def _data(raw: dict[str, Any], where: str, preset: str) -> DataSpec:
    known = {f.name for f in dataclasses.fields(DataSpec)}
    for key in raw:
        if key not in known:
            raise SweepError(f"{where}: unknown field {key!r}")
    users = raw.get("users", list(DataSpec.users))
    if (not isinstance(users, list) or not users or len(users) > 100
            or not all(_int_at_least(n, 1) for n in users) or len(set(users)) != len(users)):
        raise SweepError(f"{where}.users={users!r}: expected a non-empty list of distinct integers >= 1")
    for n in users:
        try:
            Scenario.preset(preset, num_users=n)
        except ValueError as error:
            raise SweepError(f"{where}.users: {error}") from None
    steps, noise = raw.get("expert_steps", DataSpec.expert_steps), raw.get("noise", DataSpec.noise)
    if not _int_at_least(steps, 1) or steps > MAX_EXPERT_STEPS:
        raise SweepError(f"{where}.expert_steps={steps!r}: must be an integer in [1, {MAX_EXPERT_STEPS}]")
    if steps < Scenario.preset(preset).horizon:
        raise SweepError(f"{where}.expert_steps={steps}: must be at least one episode "
                         f"({Scenario.preset(preset).horizon} slots)")
    if not isinstance(noise, (int, float)) or isinstance(noise, bool) or not 0 <= noise <= 10:
        raise SweepError(f"{where}.noise={noise!r}: must be a number in [0, 10]")
    for key, kind in (("expert", str), ("seed", int)):
        if key in raw:
            _typed(raw, key, kind, where)
    if not 0 <= raw.get("seed", 0) <= MAX_SEED:
        raise SweepError(f"{where}.seed={raw['seed']}: must be in [0, {MAX_SEED}]")
    mixture = raw.get("mixture", [])
    if not isinstance(mixture, list) or not all(isinstance(m, str) for m in mixture) \
            or len(set(mixture)) != len(mixture) or len(mixture) == 1:
        raise SweepError(f"{where}.mixture={mixture!r}: expected a list of 2 or more distinct names")
    spec = DataSpec(**{**raw, "users": tuple(users), "mixture": tuple(mixture)})
    if spec.expert not in registry.names():
        raise SweepError(f"{where}.expert={spec.expert!r}: unknown algorithm")
    return spec


def _targets(raw: dict[str, Any], knob: str, where: str) -> tuple[float, ...]:
    """A frontier's targets of `knob` (the sweep file's `<knob>s`: `registry.FRONTIER_KNOBS`), 2 or more
    distinct values in (0, 5]."""
    key = f"{knob}s"
    targets = _typed(raw, key, list, where, [])
    if not all(isinstance(t, (int, float)) and not isinstance(t, bool) and 0 < t <= 5 for t in targets) \
            or len(set(targets)) != len(targets) or len(targets) == 1:
        raise SweepError(f"{where}.{key}={targets!r}: expected 2 or more distinct "
                         f"{registry.FRONTIER_KNOBS[knob].meaning} in (0, 5]")
    return tuple(float(t) for t in targets)


def _check_mixture(data: DataSpec, where: str) -> None:
    """Every behaviour of the mixture plays without a model of its own: a heuristic, or the expert."""
    for name in data.mixture:
        if name not in registry.names():
            raise SweepError(f"{where}.mixture: {name!r} unknown (declare it in [variants])")
        if name != data.expert and registry.base_algorithm(name) in registry.LEARNED:
            raise SweepError(f"{where}.mixture: {name!r} needs a trained model; only heuristics and the "
                             f"expert ({data.expert!r}) can be in the mixture")


def _merged_config(raw: dict[str, Any], tuned: str | None, budgets: str | None, where: str
                   ) -> tuple[dict[str, dict[str, Any]], str]:
    """The per-algorithm config: the tuned file's values, then the budgets file's, then the sweep's own
    `[config]` (a later one wins), and the tuned file's `# tuned at:` line."""
    merged: dict[str, dict[str, Any]] = {}
    tuned_at = ""
    for key, name in (("tuned", tuned), ("budgets", budgets)):
        if name is None:
            continue
        path = SWEEPS_DIR / name
        if not path.is_file():
            raise SweepError(f"{where}.{key}={name!r}: no such file {path}")
        text = path.read_text()
        try:
            table = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise SweepError(f"{where}.{key}: {path} is not valid TOML ({error})") from None
        if key == "tuned":
            lines = [line for line in text.splitlines() if line.startswith(TUNED_AT)]
            tuned_at = lines[0][len(TUNED_AT):] if lines else "not stated"
        for algorithm, values in table.items():
            if not isinstance(values, dict):
                raise SweepError(f"{where}.{key}: {path}: {algorithm!r} is not a table")
            merged.setdefault(algorithm, {}).update(values)
    for name, values in _typed(raw, "config", dict, where, {}).items():
        if not isinstance(values, dict):
            raise SweepError(f"{where}.config.{name}: expected a table of field = value")
        merged.setdefault(name, {}).update(values)
    return merged, tuned_at
