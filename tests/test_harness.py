"""The harness without Ray: sweep files, the results DB, online runs, resume, faults, the report."""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import pytest

from apdt import pretrained, registry
from apdt.checkpoint import IntegrityError, config_hash, load_arrays
from apdt.datasets import Dataset
from apdt.results import ResultsDB, check_cluster, flatten_params, tracking_uri
from apdt.rollout import run_episodes
from reports.build import build_report
from reports.claims import Reading, at_most, one_sided, within
from reports.data import ReportError
from reports.data import load as load_results
from reports.stats import bootstrap_ci, iqm, paired_ci, slope
from sweeps import pipeline
from sweeps.spec import SWEEPS_DIR, SweepError, load, parse

TINY = """
experiment = "tiny"
profile = "smoke"
preset = "binding"
algorithms = {algorithms}
densities = [4.0]
fig3_density = 4.0
seeds = [0]
online_episodes = {episodes}
checkpoint_every = 2
{top}
[plugins]
crash-once = "tests.plugins:CrashOnce"
nan-loss = "tests.plugins:NanLoss"
slow = "tests.plugins:Slow"

[data]
users = [3, 4]
expert = "hover-oldest"
expert_steps = 200

{extra}
"""


def tiny_sweep(tmp_path: Path, algorithms=("hover-oldest", "random"), episodes=6, extra="", top="") -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "tiny.toml"
    text = TINY.format(algorithms=list(algorithms), episodes=episodes, extra=extra, top=top)
    path.write_text(text.replace("'", '"'))
    return path


def prepared(tmp_path: Path, **kwargs):
    sweep = load(tiny_sweep(tmp_path, **kwargs))
    root = tmp_path / "results"
    pipeline.collect_data(sweep, root, log=lambda line: None)
    db = ResultsDB.at(root)
    db.experiment_id(sweep.experiment)
    return sweep, root, db


def quiet(line: str) -> None:
    pass


# ---------------------------------------------------------------------------------------------- plumbing
def test_config_hash_is_order_free_and_params_flatten():
    assert config_hash({"a": 1, "b": [1, 2]}) == config_hash({"b": [1, 2], "a": 1})
    assert config_hash({"a": 1}) != config_hash({"a": 2})
    assert flatten_params({"a": {"b": 1, "c": [1, 2]}, "d": "x"}) == {"a.b": "1", "a.c": "[1, 2]", "d": "x"}


def test_tracking_uri_defaults_to_sqlite_under_results_and_honours_the_env(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert tracking_uri(tmp_path) == f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5000")
    assert tracking_uri(tmp_path) == "http://127.0.0.1:5000"


def test_sqlite_with_a_remote_cluster_is_refused_naming_where_the_uri_came_from(monkeypatch):
    check_cluster("sqlite:////x/mlflow.db", None)
    check_cluster("http://tracking:5000", "ray://head:10001")
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    with pytest.raises(ValueError, match=r"the results DB 'sqlite:////x/mlflow.db' \(the default without "
                                         r"MLFLOW_TRACKING_URI\): .*RAY_ADDRESS='ray://head:10001'"):
        check_cluster("sqlite:////x/mlflow.db", "ray://head:10001")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "sqlite:////x/mlflow.db")
    with pytest.raises(ValueError, match="MLFLOW_TRACKING_URI='sqlite:////x/mlflow.db': .*RAY_ADDRESS="):
        check_cluster("sqlite:////x/mlflow.db", "ray://head:10001")


@pytest.mark.parametrize("change, message", [
    ({"preset": "moon"}, "preset='moon': unknown"),
    ({"algorithms": ["apdt", "bogus"]}, "algorithms: 'bogus' unknown"),
    ({"online_episodes": 0}, "online_episodes=0: must be in \\[1, 100000\\]"),
    ({"online_episodes": 1_000_000_000}, "online_episodes=1000000000: must be in \\[1, 100000\\]"),
    ({"pretrain_episodes": "24"}, "pretrain_episodes='24': expected int"),
    ({"pretrain_episodes": -5}, "pretrain_episodes=-5: must be in \\[1, 100000\\]"),
    ({"config": {"ipo": {"epochs": "10"}}}, "config.ipo: ipo.config.epochs='10': expected an integer"),
    ({"config": {"apdt": {"lr": -1.0}}}, "apdt.config.lr=-1.0: expected a finite number >= 0"),
    ({"config": {"apdt": {"prompt": 1}}}, "apdt.config.prompt=1: expected true or false"),
    ({"config": {"nope": {"lr": 1.0}}}, "config.nope: unknown algorithm"),
    ({"seeds": [99999999999999999999]}, "seeds=.*seeds integers in \\[0, 2147483647\\]"),
    ({"seeds": list(range(20_000))}, "20000 seeds = 20000 runs, more than 10000"),
    ({"data": {"users": [100000000]}}, "data.users: scenario.num_users=100000000"),
    ({"data": {"seed": -1}}, "data.seed=-1: must be in"),
    ({"densities": [99.0]}, "densities: scenario.density=99.0"),
    ({"config": {"td3-lag": {"gama": 0.9}}}, "config.td3-lag: td3-lag.config.gama: unknown field"),
    ({"colour": "red"}, "unknown field 'colour'"),
    ({"profile": "huge"}, "profile='huge'"),
    ({"seeds": [0, 0]}, "seeds=\\[0, 0\\], densities: distinct values"),
    ({"densities": ["a"]}, "densities=\\['a'\\]: expected a non-empty list of numbers"),
    ({"checkpoint_every": 0}, "checkpoint_every=0: must be an integer in \\[1, 100000\\]"),
    ({"max_failures": -1}, "max_failures=-1: must be an integer in \\[0, 100\\]"),
    ({"fig3_density": 15.0}, "fig3_density=15: must be one of the densities"),
    ({"experiment": "../x"}, "experiment='../x': use letters"),
    ({"data": {"users": [0]}}, "data.users=\\[0\\]: expected a non-empty list of distinct integers >= 1"),
    ({"data": {"expert_steps": "5"}}, "data.expert_steps='5': must be an integer in"),
    ({"data": {"expert_steps": 5}}, "data.expert_steps=5: must be at least one episode"),
    ({"plugins": {"x": "no_such_module:X"}}, "plugins.x: cannot import 'no_such_module:X'"),
    ({"eval_episodes": -1}, "eval_episodes=-1: must be in \\[0, 100000\\]"),
    ({"variants": {"v": {"algorithm": "nope"}}}, "variants.v: variant 'v': algorithm='nope' unknown"),
    ({"variants": {"v": {"algorithm": "apdt", "config": {"promt": False}}}}, "variants.v: .*promt: unknown"),
    ({"variants": {"v": {"config": {}}}}, "variants.v: expected a table with algorithm"),
    ({"variants": {"apdt-pointer": {"algorithm": "dt"}}}, "variants.apdt-pointer: variant 'apdt-pointer': "
                                                          "already defined"),
    ({"variants": {"v": {"algorithm": "apdt", "densities": [15.0]}}}, "variants.v.densities: must be among"),
    ({"budgets": "budgets/none.toml"}, "budgets='budgets/none.toml': no such file"),
    ({"runs_after": "frontier"}, "runs_after='frontier': expected list"),
    ({"runs_after": ["a", "a"]}, "runs_after=\\['a', 'a'\\]: expected distinct sweep-file names"),
    ({"runs_after": ["../x"]}, "runs_after=\\['../x'\\]: expected distinct sweep-file names"),
    ({"algorithms": ["apdt", "apdt-c0.55"], "target_costs": [0.55, 1.0],
      "variants": {"apdt-c0.55": {"algorithm": "apdt", "config": {"target_cost": 0.55}}}},
     "algorithms: apdt-c0.55 is also the name of apdt's frontier target at target_cost = 0.55"),
])
def test_bad_sweep_fields_are_named(change, message):
    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["td3-lag"],
           "densities": [20.0], "seeds": [0], "online_episodes": 2, **change}
    with pytest.raises(SweepError, match=message):
        parse(raw, "f.toml")


def test_the_profiles_sweep_files_parse():
    paper_rows = {"apdt", "dt", "sac-lag", "td3-lag", "ipo", "hover-oldest", "fly-oldest", "paced-oldest",
                  "random"}
    for name in ("smoke", "quick", "paper", "paper-contested"):
        assert set(load(name).algorithms) >= paper_rows
    for name in ("smoke", "ablation"):  # the pointer extension: not in the paper profile
        assert {"apdt-pointer", "dt-pointer"} <= set(load(name).algorithms)
    assert {"apdt-ext", "dt-ext"} <= set(load("quick").algorithms) & set(load("quick-contested").algorithms)
    for name in ("paper", "paper-contested"):
        assert not {"apdt-pointer", "dt-pointer"} & set(load(name).algorithms)
    quick = load("quick")
    assert not {"apdt-flat", "apdt-no-prompt", "dt-pointer"} & set(quick.algorithms)  # in `ablation`
    contested = set(load("quick-contested").algorithms)
    assert {"bc-cost-c0.9", "apdt-ext-c1.1", "dt-r0.8"} <= contested  # the frontier's rows ...
    controls = ("bc-paced-c", "dt-paced-r", "dt-ext-paced-r")  # ... but no positive control's
    assert not {r for r in contested if r.startswith(controls)}
    extension = {c for c in quick.cells() if c[0] == "apdt-ext"}
    assert extension == {("apdt-ext", 20.0, 0), ("apdt-ext", 20.0, 1)}  # rho = 20 only: the time
    ablation, sensitivity = load("ablation"), load("sensitivity")
    assert len(ablation.seeds) == len(sensitivity.seeds) == 5 and ablation.densities == (20.0,)
    assert sensitivity.data.expert == "hover-oldest"
    assert load("paper").preset == "binding" and load("paper-contested").preset == "contested"
    assert load("paper").data.expert_steps == 100_000 and len(load("paper").seeds) == 5


def test_ablation_apdt_is_the_part_of_ablation_that_decides_c7_and_c8_with_the_same_models():
    part, whole = load("ablation-apdt"), load("ablation")
    assert {"apdt", "apdt-flat", "apdt-no-prompt"} <= set(part.algorithms) < set(whole.algorithms)
    same = ("preset", "data", "seeds", "densities", "online_episodes", "checkpoint_every", "tuned", "budgets")
    assert all(getattr(part, f) == getattr(whole, f) for f in same)
    digests = {"u11": "a", "u13": "b", "u15": "c"}  # any datasets, the same for both
    for row in ("apdt", "apdt-flat", "apdt-no-prompt"):
        keys = {pipeline.model_spec(s, row, 0, Path("r"), digests).key for s in (part, whole)}
        assert len(keys) == 1, row  # one model file, whichever sweep trains it first
    # the ablations train at `paper`'s measured budgets: in `paper`'s folder its `apdt`, `dt` and cloners
    # are theirs, so C7 and C8 read the very models (and positive controls) C2 and C3 read
    for row in ("apdt", "dt", "bc-expert", "bc-expert-paper", "td3-lag-frozen"):
        keys = {pipeline.model_spec(s, row, 0, Path("r"), digests).key for s in (load("paper"), part, whole)
                if row in s.algorithms}
        assert len(keys) == 1, row
    assert {"td3-lag-frozen", "bc-expert", "bc-expert-paper"} <= set(part.algorithms)
    assert registry.parent("apdt-pointer-frozen") == "apdt-pointer" and registry.parent("apdt") == "apdt"


@pytest.mark.parametrize("name", ["paper", "paper-contested", "paper-scratch", "ablation", "ablation-apdt",
                                  "ablation-contested", "frontier", "quick", "quick-contested"])
def test_every_sweep_reading_a_sequence_model_measures_its_held_out_loss_beside_a_paper_stack_control(name):
    """A verdict on DT or APDT needs the evidence that the model learned: each DT/APDT model a published
    or main-job sweep trains holds episodes out (its pre-training curves) and a cloner in the paper's
    stack runs beside it (its positive control, read against its teacher, which the sweep also runs)."""
    sweep = load(name)
    trained = [a for a in sweep.algorithms if registry.base_algorithm(a) in ("dt", "apdt")
               and sweep.pretrains_as(a) == a]
    assert trained, name
    assert all(sweep.algorithm_config(a).get("holdout", 0.0) > 0.0 for a in trained), name
    controls = [a for a in sweep.algorithms if registry.base_algorithm(a) == "bc"
                and sweep.algorithm_config(a).get("stack") == "paper"]
    assert controls, name
    assert all(sweep.algorithm_config(a)["teacher"] in sweep.algorithms for a in controls), name


def test_a_resume_starts_a_stage_afresh_when_a_budgets_file_it_names_changed(tmp_path):
    """The sweep file's text does not show a change of the budgets file it names; the stage's fingerprint
    holds the config it resolves to, so a resume does not restore trials made under the budget before."""
    from sweeps.launcher import stage_fingerprint

    budgets = tmp_path / "budgets.toml"
    budgets.write_text("[dt]\npretrain_steps = 8000\n")
    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["dt"],
           "densities": [20.0], "seeds": [0], "online_episodes": 2, "budgets": str(budgets)}
    grid = [{"algorithm": "dt", "seed": 0}]
    first = stage_fingerprint(parse(raw, "f.toml"), raw, grid)
    assert stage_fingerprint(parse(raw, "f.toml"), raw, grid) == first
    budgets.write_text("[dt]\npretrain_steps = 12000\n")
    assert stage_fingerprint(parse(raw, "f.toml"), raw, grid) != first


def test_a_budgets_file_is_merged_over_the_tuned_values_and_under_the_files_own_config():
    """`budgets/paper.toml` is the one place of the measured paper-scale budgets: the tuned file's values
    give way to the budgets' (lr, and DT's dropout), stay where the budgets say nothing (APDT's dropout), and
    a sweep's own `[config]` wins over both."""
    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["dt", "apdt"],
           "densities": [20.0], "seeds": [0], "online_episodes": 2, "tuned": "tuned/binding.toml",
           "budgets": "budgets/paper.toml", "config": {"apdt": {"lr": 1e-3}}}
    sweep = parse(raw, "f.toml")
    assert sweep.algorithm_config("dt") == {"lr": 1.6e-2, "target_quantile": 0.694625, "dropout": 0.0,
                                            "pretrain_steps": 12000, "finetune_lr": 3e-4, "warmup_steps": 200,
                                            "lr_decay": "cosine", "holdout": 0.1}
    assert sweep.algorithm_config("apdt")["lr"] == 1e-3 and sweep.algorithm_config("apdt")["holdout"] == 0.1
    assert sweep.algorithm_config("apdt")["dropout"] == 0.0466264
    assert sweep.budgets == "budgets/paper.toml" and sweep.config["bc"] == {"steps": 6000}


def test_a_variant_takes_its_algorithms_config_then_its_overrides_then_its_own_table():
    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["apdt", "a-v"],
           "densities": [15.0, 20.0], "seeds": [0], "online_episodes": 2,
           "variants": {"a-v": {"algorithm": "apdt-pointer", "config": {"prompt": False, "lr": 1.0},
                                "densities": [20.0]}},
           "config": {"apdt": {"lr": 0.5, "pretrain_steps": 7}, "a-v": {"context": 3}}}
    sweep = parse(raw, "f.toml")
    assert sweep.algorithm_config("a-v") == {"lr": 1.0, "pretrain_steps": 7, "user_head": "pointer",
                                             "prompt": False, "context": 3}
    algo = registry.make("a-v", sweep.algorithm_config("a-v"), scenario=sweep.scenario(20.0))
    assert (algo.config.user_head, algo.config.prompt, algo.config.lr) == ("pointer", False, 1.0)
    assert registry.base_algorithm("a-v") == "apdt" and "a-v" in registry.names()
    assert sweep.cells() == [("apdt", 15.0, 0), ("apdt", 20.0, 0), ("a-v", 20.0, 0)]


def test_iqm_and_bootstrap_against_hand_values():
    assert iqm(np.array([1.0, 2.0, 3.0])) == pytest.approx(2.0)  # < 4 values: the mean
    # 8 values sorted -50, 1, ..., 6, 100: trim 2 at each end -> mean of 2, 3, 4, 5
    assert iqm(np.array([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -50.0])) == pytest.approx(3.5)
    assert bootstrap_ci(lambda s: s[("a", 1.0)], {("a", 1.0): np.array([2.0, 2.0])}) == (2.0, 2.0)
    low, high = bootstrap_ci(lambda s: s[("a", 1.0)], {("a", 1.0): np.arange(10.0)})
    assert 1.5 < low < 4.5 < high < 7.5
    assert slope([15, 20, 25], [1.0, 2.0, 3.0]) == pytest.approx(0.2)


def test_verdict_rules():
    def r(low, high):
        return Reading(0.5 * (low + high), low, high, 5)

    assert one_sided(2.0)(r(2.0, 3.0)) == "holds"           # ">= 2": the CI's low end on the bar
    assert one_sided(2.0, strict=True)(r(2.0, 3.0)) == "inconclusive"
    assert one_sided(2.0)(r(0.5, 1.9)) == "does not hold"
    assert one_sided(2.0)(r(1.5, 2.5)) == "inconclusive"
    assert at_most(0.1)(r(0.0, 0.1)) == "holds" and at_most(0.1)(r(0.2, 0.3)) == "does not hold"
    about = within(0.04, 0.16)  # C3, "about 8 %", read two-sided
    assert about(r(0.05, 0.12)) == "holds"
    assert about(r(0.45, 0.60)) == "does not hold"  # a 52 % gap is not "about 8 %"
    assert about(r(0.00, 0.03)) == "does not hold"
    assert about(r(0.10, 0.20)) == "inconclusive"


def test_paired_ci_is_the_jackknife_t_interval_by_hand():
    """1 - mean(a) / mean(b) with a = (8, 9, 10), b = (10, 11, 12): value 1 - 9 / 11 = 0.181818. Leaving
    seed 0, 1, 2 out gives 1 - 9.5 / 11.5, 1 - 9 / 11, 1 - 8.5 / 10.5; the pseudo-values 3 * value - 2 *
    those are 0.197628, 0.181818, 0.164502, sd 0.016568, se 0.016568 / sqrt(3) = 0.009566; t(2) = 4.3027:
    [0.1407, 0.2230]. A percentile bootstrap of the same 3 seeds spans at most [1 - 10 / 12, 1 - 8 / 10]
    = [0.167, 0.200], and in practice less: too narrow for 3 (or 5) seeds."""
    strata = {("a", 1.0): {0: 8.0, 1: 9.0, 2: 10.0}, ("b", 1.0): {0: 10.0, 1: 11.0, 2: 12.0}}
    value, low, high, seeds = paired_ci(lambda s: 1.0 - s[("a", 1.0)] / s[("b", 1.0)], strata)
    assert seeds == 3 and value == pytest.approx(1 - 9 / 11)
    assert (low, high) == (pytest.approx(0.1407, abs=1e-4), pytest.approx(0.2230, abs=1e-4))
    # a difference of means: the paired t interval, mean(d) +- t(n - 1) sd(d) / sqrt(n)
    d = {0: 1.0, 1: 3.0, 2: 2.0, 3: 6.0}
    value, low, high, _ = paired_ci(lambda s: s[("b", 1.0)] - s[("a", 1.0)],
                                    {("a", 1.0): {k: 0.0 for k in d}, ("b", 1.0): d})
    half = 3.1824 * np.std(list(d.values()), ddof=1) / 2.0
    assert value == 3.0
    assert (low, high) == (pytest.approx(3.0 - half, abs=1e-3), pytest.approx(3.0 + half, abs=1e-3))
    assert np.isnan(paired_ci(lambda s: s[("a", 1.0)], {("a", 1.0): {0: 1.0}})[1])  # one seed: no spread


def test_the_largest_of_several_keeps_each_side_of_its_interval_at_its_level():
    """max of two strata, a = (0, 0, 0) and b = (0.1, 0.2, 0.3): value 0.2. Its high is the largest
    95 % upper bound (every part must be below a bar for `max <= bar`): b's 0.2 + 4.3027 x 0.1 / sqrt 3
    = 0.4484. Its low is the largest lower bound at 97.5 % (one part above a bar suffices, Bonferroni
    over 2): a's 0 against b's 0.2 - 6.2053 x 0.0577 = -0.1583, so 0."""
    from reports.stats import extreme_ci

    parts = [(lambda s: s[("a", 1.0)], {("a", 1.0): {0: 0.0, 1: 0.0, 2: 0.0}}),
             (lambda s: s[("b", 1.0)], {("b", 1.0): {0: 0.1, 1: 0.2, 2: 0.3}})]
    value, low, high, seeds = extreme_ci(parts, largest=True)
    assert (value, low, high, seeds) == (pytest.approx(0.2), 0.0, pytest.approx(0.4484, abs=1e-4), 3)
    value, low, high, _ = extreme_ci(parts, largest=False)  # the smallest: the other way round, low
    assert (value, low, high) == (0.0, pytest.approx(0.2 - 0.2484, abs=1e-4), 0.0)  # b's 95 % low


def test_paired_ci_keeps_the_seeds_together():
    """Seed s of both methods meets the same users: with b = a + 1 per seed, every paired resample has
    IQM(b) - IQM(a) = 1 exactly, so the CI has no width, although each method alone varies a lot."""
    a = {s: float(v) for s, v in enumerate([10.0, 20.0, 30.0, 40.0, 50.0])}
    strata = {("a", 1.0): a, ("b", 1.0): {s: v + 1.0 for s, v in a.items()}}
    value, low, high, seeds = paired_ci(lambda s: s[("b", 1.0)] - s[("a", 1.0)], strata)
    assert (value, low, high, seeds) == (pytest.approx(1.0), pytest.approx(1.0), pytest.approx(1.0), 5)
    unpaired = bootstrap_ci(lambda s: s[("b", 1.0)] - s[("a", 1.0)],
                            {k: np.array(list(v.values())) for k, v in strata.items()})
    assert unpaired[1] - unpaired[0] > 10  # resampled apart, the same data say almost nothing
    only_common = paired_ci(lambda s: s[("a", 1.0)], {("a", 1.0): {0: 1.0, 1: 3.0},
                                                             ("b", 1.0): {1: 5.0}})
    assert only_common[0] == 3.0 and only_common[3] == 1  # seeds that not every stratum has are left out


def test_the_plan_gives_a_cached_models_own_clock_and_a_variants_parent_to_the_eta(tmp_path):
    """What a sweep finds made (a model of another sweep in the same folder) is a skip whose own clock
    estimates the same work still to do; a variant's pre-training is estimated from its parent's."""
    from sweeps.launcher import plan
    from sweeps.progress import JobProgress

    sweep = load(tiny_sweep(tmp_path, algorithms=("td3-lag", "td3-lag-x", "td3-lag-s"), extra=(
        "[variants.td3-lag-x]\nalgorithm = 'td3-lag'\nconfig = { exploration_noise = 0.2 }\n"
        "[variants.td3-lag-s]\nalgorithm = 'td3-lag'\nconfig = { from_scratch = true }\n")))
    root = tmp_path / "results"
    made = pretrained.model_path(root, pipeline.model_spec(sweep, "td3-lag", 0, root))
    made.parent.mkdir(parents=True)
    made.write_bytes(b"")
    made.with_suffix(".summary.json").write_text(json.dumps({"pretrain_wall_s": 123.0}))
    job = JobProgress(cpus=2)
    plan(job, sweep, root)
    assert dict(job.recorded) == {"pretrain td3-lag": [123.0]}
    assert job.related == {"pretrain td3-lag-x": "pretrain td3-lag"}  # a from-scratch row trains nothing
    assert job.estimate("pretrain td3-lag-x") == 123.0


# ---------------------------------------------------------------------------------------------- online runs
def test_online_run_logs_one_run_with_tags_params_metrics_and_is_never_redone(tmp_path):
    sweep, root, db = prepared(tmp_path)
    cell = pipeline.Cell("random", 4.0, 0)
    summary = pipeline.online_run(sweep, cell, root, db, log=quiet)
    runs = db.runs("tiny")
    assert len(runs) == 1
    run = runs[0]
    for tag in ("algorithm", "density", "seed", "profile", "git_sha", "config_hash", "dataset_sha256",
                "version.torch", "version.mlflow"):
        assert tag in run.data.tags
    assert run.data.tags["algorithm"] == "random" and run.data.tags["density"] == "4"
    assert run.data.params["online_episodes"] == "6" and run.data.params["algorithm"] == "random"
    aoi = db.history(run.info.run_id, "aoi")
    assert [s for s, _ in aoi] == list(range(6))
    assert run.data.metrics["final_aoi"] == pytest.approx(np.mean([v for _, v in aoi][-1:]))
    assert summary["final_aoi"] == pytest.approx(run.data.metrics["final_aoi"])
    artifacts = {a.path for a in db.client.list_artifacts(run.info.run_id)}
    assert {"config.json", "episodes.csv", "checkpoint.npz"} <= artifacts
    assert run.data.tags["base_algorithm"] == "random"
    # the evaluation episodes: after the 6 online ones, on their own users (role env:eval), 10 by default;
    # a policy whose episodes are independent plays a checkpoint's worth of them, and the 10, side by side
    twin = registry.make("random", scenario=sweep.scenario(4.0), seed=0)
    run_episodes(sweep.scenario(4.0), twin, 6, seed=0, num_envs=sweep.checkpoint_every)
    evaluation = run_episodes(sweep.scenario(4.0), twin, 10, seed=0, role="env:eval", num_envs=10)
    assert run.data.metrics["eval_aoi"] == pytest.approx(np.mean([r["aoi"] for r in evaluation]))
    assert run.data.metrics["eval_aoi"] != pytest.approx(run.data.metrics["final_aoi"])
    again = pipeline.online_run(sweep, cell, root, db, log=quiet)
    assert again["skipped"] == 1.0 and again["final_aoi"] == summary["final_aoi"]
    assert len(db.runs("tiny")) == 1


def test_a_sweep_where_no_row_learns_from_the_datasets_collects_none(tmp_path):
    from sweeps.launcher import _grid

    sweep = load(tiny_sweep(tmp_path, algorithms=("hover-oldest", "random")))
    assert not pipeline.uses_data(sweep)
    assert _grid(sweep, "prepare") == [{"algorithm": "hover-oldest", "seed": 0},
                                       {"algorithm": "random", "seed": 0}]  # no {"data": ...} trial
    root = tmp_path / "results"
    db = ResultsDB.at(root)
    db.experiment_id(sweep.experiment)
    pipeline.online_run(sweep, pipeline.Cell("random", 4.0, 0), root, db, log=quiet)
    assert not any(p.exists() for p in pipeline.data_paths(sweep, root).values())
    assert pipeline.finished_cells(sweep, root, db) == {pipeline.Cell("random", 4.0, 0)}  # found without data
    assert db.runs("tiny")[0].data.tags["expert_sha256"] == "none"
    with_dt = load(tiny_sweep(tmp_path / "dt", algorithms=("dt", "random")))
    assert pipeline.uses_data(with_dt) and _grid(with_dt, "prepare")[0] == {"data": "hover-oldest"}


def test_an_online_run_goes_into_the_first_stage_after_what_it_reads(tmp_path):
    """Worked out by hand for DT (its model reads the datasets; it reads `td3-lag`'s recorded runs),
    TD3-Lag (its model needs no datasets) and a heuristic: nothing waits for a stage it does not read."""
    from sweeps.launcher import _grid, online_stage

    sweep = load(tiny_sweep(tmp_path, algorithms=("dt", "td3-lag", "hover-oldest")))
    assert sweep.data.expert == "hover-oldest" and sweep.data.seed == 0  # the data trial makes its model
    assert _grid(sweep, "prepare") == [{"data": "hover-oldest"}, {"algorithm": "td3-lag", "seed": 0}]
    assert _grid(sweep, "pretrain") == [{"algorithm": "dt", "seed": 0},
                                        {"algorithm": "td3-lag", "density": 4.0, "seed": 0},
                                        {"algorithm": "hover-oldest", "density": 4.0, "seed": 0}]
    assert _grid(sweep, "online") == [{"algorithm": "dt", "density": 4.0, "seed": 0}]
    assert _grid(sweep, "online-after") == []
    assert [online_stage(sweep, a) for a in ("dt", "td3-lag", "hover-oldest")] == [2, 1, 1]


@pytest.mark.parametrize("name", sorted(p.stem for p in SWEEPS_DIR.glob("*.toml")))
def test_every_shipped_sweep_runs_each_cell_once_after_all_it_reads(name):
    from sweeps.launcher import STAGES, _grid

    sweep = load(name)
    stage_of = {json.dumps(c, sort_keys=True): i for i, s in enumerate(STAGES) for c in _grid(sweep, s)}
    assert sum(len(_grid(sweep, s)) for s in STAGES) == len(stage_of)  # no trial twice
    cells = [{"algorithm": a, "density": d, "seed": s} for a, d, s in sweep.cells()]
    assert all(json.dumps(c, sort_keys=True) in stage_of for c in cells)
    for cell in cells:
        here = stage_of[json.dumps(cell, sort_keys=True)]
        for helper in registry.with_helpers([sweep.pretrains_as(cell["algorithm"])]):  # its model's chain
            model = {"algorithm": helper, "seed": cell["seed"]}
            key = json.dumps(model, sort_keys=True)
            if (helper, cell["seed"]) == (sweep.data.expert, sweep.data.seed) and pipeline.uses_data(sweep):
                key = json.dumps({"data": sweep.data.expert})  # the data trial makes the expert's model
            assert stage_of[key] < here, (cell, helper)
        for base in pipeline.recorded_bases(sweep, cell["algorithm"]):
            if cell["density"] in sweep.densities_of(base):
                assert stage_of[json.dumps({**cell, "algorithm": base}, sort_keys=True)] < here, cell


def test_pretrained_models_are_cached_by_content_and_shared_by_densities(tmp_path):
    sweep, root, db = prepared(tmp_path, algorithms=("td3-lag",),
                               top="pretrain_episodes = 8", extra="[config.td3-lag]\nnum_envs = 4\n")
    first, _ = pipeline.pretrained_model(sweep, "td3-lag", 0, root, log=quiet)
    stamp = first.stat().st_mtime_ns
    again, _ = pipeline.pretrained_model(sweep, "td3-lag", 0, root, log=quiet)
    assert again == first and first.stat().st_mtime_ns == stamp
    other, _ = pipeline.pretrained_model(sweep, "td3-lag", 1, root, log=quiet)
    assert other != first
    a = pipeline.run_identity(sweep, pipeline.Cell("td3-lag", 4.0, 0), root)
    b = pipeline.run_identity(sweep, pipeline.Cell("td3-lag", 3.0, 0), root)
    assert a[1]["pretrain_key"] == b[1]["pretrain_key"] and a[0] != b[0]


class CrashError(RuntimeError):
    pass


def test_an_interrupted_run_resumes_from_its_checkpoint_to_the_same_numbers(tmp_path):
    """td3-lag learns online: resuming reproduces the uninterrupted run exactly, episodes logged once."""
    kw = {"algorithms": ("td3-lag",), "extra": "[config.td3-lag]\nnum_envs = 4\n",
          "top": "pretrain_episodes = 8"}
    sweep, root, db = prepared(tmp_path / "a", **kw)
    cell = pipeline.Cell("td3-lag", 4.0, 0)
    reference = pipeline.online_run(sweep, cell, root, db, log=quiet)
    ref_aoi = db.history(db.runs("tiny")[0].info.run_id, "aoi")

    sweep, root, db = prepared(tmp_path / "b", **kw)
    saved = tmp_path / "ckpt"

    def crash_after_first_checkpoint(progress, algo, row):
        progress.save(saved, algo)
        raise CrashError

    with pytest.raises(CrashError):
        pipeline.online_run(sweep, cell, root, db, checkpoint_out=crash_after_first_checkpoint, log=quiet)
    assert [r.info.status for r in db.client.search_runs([db.experiment_id("tiny")])] == ["FAILED"]
    arrays, _ = load_arrays(saved / "model.npz")  # only what the online phase added to the model's buffer
    base_size, _, added = arrays["replay.base"]
    assert len(arrays["replay.obs"]) == added < base_size
    resumed = pipeline.online_run(sweep, cell, root, db, checkpoint_in=saved, log=quiet)
    runs = db.runs("tiny")
    assert len(runs) == 1
    assert db.history(runs[0].info.run_id, "aoi") == ref_aoi
    assert resumed["final_aoi"] == reference["final_aoi"]


def test_a_nan_loss_fails_the_run_and_keeps_it_out_of_the_report(tmp_path):
    sweep, root, db = prepared(tmp_path, algorithms=("nan-loss", "hover-oldest"))
    with pytest.raises(pipeline.NonFiniteError, match="nan-loss-rho4-s0 episode 1: non-finite loss=nan"):
        pipeline.online_run(sweep, pipeline.Cell("nan-loss", 4.0, 0), root, db, log=quiet)
    failed = db.runs("tiny", "FAILED")
    assert len(failed) == 1 and failed[0].data.tags["algorithm"] == "nan-loss"
    with pytest.raises(ReportError, match="no FINISHED runs"):
        build_report(root, "tiny", log=quiet)
    pipeline.online_run(sweep, pipeline.Cell("hover-oldest", 4.0, 0), root, db, log=quiet)
    assert load_results(db, "tiny").algorithms() == ["hover-oldest"]


def test_a_corrupted_dataset_is_refused_with_path_and_both_hashes(tmp_path):
    sweep, root, db = prepared(tmp_path)
    path = pipeline.data_paths(sweep, root)["u3"]
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 1
    path.write_bytes(bytes(raw))
    found = hashlib.sha256(bytes(raw)).hexdigest()
    expected = rf"{path}: corrupted, expected sha256 [0-9a-f]{{64}}, found {found}"
    with pytest.raises(IntegrityError, match=expected):
        pipeline.online_run(sweep, pipeline.Cell("random", 4.0, 0), root, db, log=quiet)
    assert db.runs("tiny") == [] and db.runs("tiny", "FAILED") == []


def test_the_report_is_built_from_the_db_and_byte_identical_when_rebuilt(tmp_path):
    sweep, root, db = prepared(tmp_path)
    for algorithm in ("hover-oldest", "random"):
        pipeline.online_run(sweep, pipeline.Cell(algorithm, 4.0, 0), root, db, log=quiet)
    pdf = build_report(root, "tiny", log=quiet)
    folder = pdf.parent
    names = {p.name for p in folder.iterdir()}
    assert {"report.pdf", "claims.csv", "claims.md", "fig3.png", "fig4.png", "energy.png",
            "per_density.csv"} <= names
    first = {p.name: p.read_bytes() for p in folder.iterdir()}
    (root / "datasets").rename(root / "moved")  # the report needs the DB only
    build_report(root, "tiny", log=quiet)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == first
    claims = (folder / "claims.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in claims[1:]] == ["C1", "C2", "C3", "C4", "C5a", "C5b", "C6", "C7",
                                                           "C8", "C9"]
    assert "no runs of apdt" in claims[1]


def test_a_stage_clock_records_while_the_stage_runs_and_adds_on_resume(tmp_path):
    """A driver killed mid-stage runs no `finally`: the clock has written the time so far already."""
    from apdt.results import StageClock, stage_times

    begun = time.monotonic()
    with StageClock(tmp_path, "tiny", "online", every=0.05):
        time.sleep(0.3)
        during = stage_times(tmp_path)["tiny"]["online"]  # what a SIGKILL here would leave
        assert 0.0 < during <= time.monotonic() - begun
    first = stage_times(tmp_path)["tiny"]["online"]
    assert 0.3 <= first <= time.monotonic() - begun
    with StageClock(tmp_path, "tiny", "online", every=10.0):  # the resumed call adds its own time
        time.sleep(0.1)
    assert first + 0.1 <= stage_times(tmp_path)["tiny"]["online"] < first + 1.0


def test_publish_copies_the_tables_and_figures_with_provenance_and_refuses_another_protocol(tmp_path):
    from apdt.results import PROTOCOL, add_stage_time, machine
    from reports.publish import publish, readme_table

    sweep, root, db = prepared(tmp_path)
    for algorithm in ("hover-oldest", "random"):
        pipeline.online_run(sweep, pipeline.Cell(algorithm, 4.0, 0), root, db, log=quiet)
    add_stage_time(root, "tiny", "online", 1800.0)
    add_stage_time(root, "tiny", "online", 1800.0)  # a resumed call adds to it
    dest = publish(root, "tiny", tmp_path / "published", log=quiet)
    assert {p.name for p in dest.iterdir()} == {"claims.md", "per_density.md", "fig3.png", "energy.png",
                                               "fig4.png", "provenance.md", "runs.csv", "runs.npz",
                                               "runs.npz.json"}
    text = (dest / "provenance.md").read_text()
    assert "runs: 2 FINISHED" in text and f"protocol {PROTOCOL}" in text and "online 1.00 h" in text
    assert f"- machine: {machine()}\n" in text and "git " in text  # where the runs ran, from their tags
    flags = {r.data.tags["git_dirty"] for r in db.runs("tiny")}  # the test's own checkout, clean or not
    assert flags <= {"0", "1"} and ("uncommitted changes: none" in text) == (flags == {"0"})
    table = readme_table(dest).splitlines()
    assert table[0] == "| id | claim | claimed | value | 95 % CI | verdict |" and len(table) == 2 + 10
    assert table[2].startswith("| C1 | APDT converges 4.5x faster than conventional DRL | ")
    run = db.runs("tiny")[0]
    db.client.set_tag(run.info.run_id, "machine", "elsewhere")  # a sweep resumed on another machine
    text = (publish(root, "tiny", tmp_path / "resumed", log=quiet) / "provenance.md").read_text()
    first, second = sorted(["elsewhere", machine()])
    assert f"- machines: {first} (1 run); {second} (1 run) (the same seed" in text
    assert pipeline.machines_elsewhere(db, "tiny") == ["elsewhere"]  # what a resumed sweep warns of
    assert f"- code: git {run.data.tags['git_sha']}; uncommitted" in text  # one commit: named once
    later = next(r for r in db.runs("tiny") if r.info.run_id != run.info.run_id)
    db.client.set_tag(later.info.run_id, "git_sha", "f" * 40)  # a part made at a later commit
    text = (publish(root, "tiny", tmp_path / "parts", log=quiet) / "provenance.md").read_text()
    first_sha = min(run.data.tags["git_sha"], "f" * 40)
    assert f"- code: git {first_sha} (seeds 0); " in text and f"one protocol ({PROTOCOL})" in text
    db.client.set_tag(run.info.run_id, "protocol", "2")
    with pytest.raises(ReportError, match=f"runs of protocol 2, {PROTOCOL}, not {PROTOCOL}"):
        publish(root, "tiny", tmp_path / "again", log=quiet)
    assert not (tmp_path / "again").exists()


def test_a_report_shows_the_rows_of_its_sweep_file_and_names_the_runs_it_leaves_out(tmp_path):
    from apdt_bench.cli import _sweep_rows
    from reports.publish import publish

    sweep, root, db = prepared(tmp_path)
    for algorithm in ("hover-oldest", "random"):
        pipeline.online_run(sweep, pipeline.Cell(algorithm, 4.0, 0), root, db, log=quiet)
    assert load_results(db, "tiny").left_out == {}
    results = load_results(db, "tiny", rows=("hover-oldest", "dt"))  # `random` dropped, `dt` not run
    assert [r.algorithm for r in results.runs] == ["hover-oldest"] and results.left_out == {"random": 1}
    dest = publish(root, "tiny", tmp_path / "published", log=quiet, rows=("hover-oldest",))
    text = (dest / "provenance.md").read_text()
    assert "runs: 1 FINISHED" in text and "random (1 runs)" in text
    assert "random" not in (dest / "per_density.md").read_text()
    with open(dest / "runs.csv", newline="") as handle:  # what scripts/rerun_cell.py compares against
        (published,) = list(csv.DictReader(handle))
    assert (published["algorithm"], published["density"], published["seed"]) == ("hover-oldest", "4", "0")
    assert float(published["final_aoi"]) == results.runs[0].summary["final_aoi"]
    assert published["git_sha"] == results.runs[0].git_sha and published["sweep_file"] == "tiny.toml"
    with pytest.raises(ReportError, match="no FINISHED runs of its sweep file's rows"):
        load_results(db, "tiny", rows=("dt",))
    assert _sweep_rows("paper") == load("paper").algorithms and _sweep_rows("tiny") is None


def test_two_sweep_files_that_name_one_experiment_leave_its_rows_undecided(tmp_path, monkeypatch):
    from apdt_bench.cli import UsageError, _sweep_rows
    from sweeps.spec import SWEEPS_DIR

    for name in ("smoke.toml", "smoke-copy.toml"):
        (tmp_path / name).write_text((SWEEPS_DIR / "smoke.toml").read_text())
    (tmp_path / "notes.toml").write_text("not = [toml")  # not a sweep file: names nothing
    monkeypatch.setattr("sweeps.spec.SWEEPS_DIR", tmp_path)
    with pytest.raises(UsageError, match="smoke-copy.toml, .*smoke.toml: each names experiment 'smoke'"):
        _sweep_rows("smoke")
    assert _sweep_rows("quick") is None


def test_the_help_lists_the_sweep_files_and_a_file_that_is_not_one_breaks_only_the_profile(
        tmp_path, monkeypatch):
    """Every verb's help names the sweep files in sweeps/ and each profile's; a file there that does not
    parse is left out of the help (`apdt --version` still works) but stops `reproduce` of a profile."""
    from apdt_bench.cli import build_parser
    from sweeps.spec import SWEEPS_DIR, SweepError, profile_sweeps

    (tmp_path / "smoke.toml").write_text((SWEEPS_DIR / "smoke.toml").read_text())
    (tmp_path / "notes.toml").write_text("not = [toml")
    monkeypatch.setattr("sweeps.spec.SWEEPS_DIR", tmp_path)
    parser = build_parser()
    helps = {a.dest: a for a in parser._subparsers._group_actions[0].choices["reproduce"]._actions}
    assert "smoke: smoke; quick: ;" in " ".join(helps["profile"].help.split())
    assert "notes, smoke;" in parser._subparsers._group_actions[0].choices["sweep"].description
    with pytest.raises(SweepError, match="notes.toml: not valid TOML"):
        profile_sweeps("smoke")


def test_a_profile_runs_each_file_after_those_its_runs_after_names(tmp_path, monkeypatch):
    """File-name order, the profile's namesake first, except that a file runs after those it reuses
    (`ablation-contested` after `frontier`, whose data and 4 of its 10 models per seed it takes); a name
    that is no file of the profile, a value that is no list of names, or a cycle stops `reproduce` with the
    file named; the CLI's help then keeps what order it can."""
    from sweeps.spec import SweepError, profile_sweeps

    assert profile_sweeps("ablation") == ["ablation", "ablation-apdt", "frontier", "ablation-contested"]

    def write(stem: str, after: list[str]) -> None:
        (tmp_path / f"{stem}.toml").write_text(f'profile = "quick"\nruns_after = {after!r}\n')
    monkeypatch.setattr("sweeps.spec.SWEEPS_DIR", tmp_path)
    for stem, after in (("quick", []), ("a", ["c"]), ("b", []), ("c", ["b"])):
        write(stem, after)
    assert profile_sweeps("quick") == ["quick", "b", "c", "a"]
    write("b", ["a"])
    with pytest.raises(SweepError, match=r"a\.toml: runs_after: a cycle \(a -> c -> b -> a\)"):
        profile_sweeps("quick")
    assert profile_sweeps("quick", strict=False) == ["quick", "a", "b", "c"]  # the CLI's help: file order
    write("b", ["paper"])
    with pytest.raises(SweepError, match=r"b\.toml: runs_after: 'paper' is no sweep file of profile 'quick'"):
        profile_sweeps("quick")
    assert profile_sweeps("quick", strict=False) == ["quick", "b", "c", "a"]
    (tmp_path / "b.toml").write_text('profile = "quick"\nruns_after = "c"\n')
    with pytest.raises(SweepError, match=r"b\.toml: runs_after='c': expected a list of sweep-file names"):
        profile_sweeps("quick")
    assert profile_sweeps("quick", strict=False) == ["quick", "b", "c", "a"]


def test_two_copies_of_a_results_folder_rebuild_the_same_report_with_every_page(tmp_path):
    """Artifacts are found under the results folder, not at the absolute path the DB recorded: a copy
    elsewhere (and the original, moved) rebuild byte-identical reports, APDT's attention page included."""
    import shutil

    extra = "[config.apdt]\npretrain_steps = 3\nd_model = 16\nlayers = 1\ncontext = 4\nbatch_size = 4"
    sweep, root, db = prepared(tmp_path / "a", algorithms=("hover-oldest", "apdt-pointer"), episodes=2,
                               extra=extra)
    for algorithm in sweep.algorithms:
        pipeline.online_run(sweep, pipeline.Cell(algorithm, 4.0, 0), root, db, log=quiet)
    lines: list[str] = []
    original = build_report(root, "tiny", log=lines.append).read_bytes()
    assert not any("no attention" in line for line in lines)
    copy = tmp_path / "b" / "results"
    shutil.copytree(root, copy)
    moved = tmp_path / "c" / "results"
    moved.parent.mkdir()
    root.rename(moved)
    for where in (copy, moved):
        lines.clear()
        assert build_report(where, "tiny", log=lines.append).read_bytes() == original, where
        assert not any("no attention" in line for line in lines), lines


def _synthetic(final: dict[str, tuple[float, ...]], convergence: dict[str, float], episodes: int = 50):
    """Results with a run per seed of every (algorithm, density in {15, 20}): final_aoi per seed as
    given at rho 20, one less at rho 15; a run improves when its convergence episode is above 0."""
    from reports.data import Results, Run

    runs = []
    for algorithm, values in final.items():
        for density, shift in ((15.0, -1.0), (20.0, 0.0)):
            for seed, value in enumerate(values):
                summary = {"final_aoi": value + shift, "final_violation_rate": 0.0,
                           "convergence_episode": convergence[algorithm],
                           "improved": float(convergence[algorithm] > 0)}  # a run that settles later learnt
                curves = {k: np.zeros(episodes)
                          for k in ("aoi", "energy_kj", "oldest_first_aoi", "violation")}
                runs.append(Run(f"{algorithm}{density}{seed}", algorithm, density, seed, "h", "sha", summary,
                                curves, {"energy_budget_kj": 46.75}, {}))
    return Results("synthetic", runs)


FINAL = {"apdt": (8.0, 9.0, 10.0), "dt": (10.0, 11.0, 12.0), "sac-lag": (10.0, 10.0, 11.5),
         "td3-lag": (14.0, 15.0, 16.0), "ipo": (13.0, 14.0, 15.0)}
SETTLE = {"apdt": 4.0, "dt": 9.0, "sac-lag": 24.0, "td3-lag": 30.0, "ipo": 40.0}


def _five(final: dict[str, tuple[float, ...]]) -> dict[str, tuple[float, ...]]:
    """The 3 seeds of FINAL and the first two again: 5 seeds."""
    return {k: (*v, *v[:2]) for k, v in final.items()}


def _with_frozen(final: dict, settle: dict, worse_by: dict[str, float]) -> tuple[dict, dict]:
    """Frozen controls `<m>-frozen` that end `worse_by[m]` above m at every seed (learning online pays
    that much) and settle at once."""
    frozen = {f"{m}-frozen": tuple(v + worse_by[m] for v in final[m]) for m in worse_by}
    return {**final, **frozen}, {**settle, **{m: 0.0 for m in frozen}}


LEARNING = {"apdt": 2.0, "dt": 2.0, "sac-lag": 1.0, "td3-lag": 1.0, "ipo": 1.0}


def test_claims_end_to_end_on_a_real_db(tmp_path):
    """Runs with spread logged through the results DB (3 seeds, 2 densities, one superseded duplicate),
    the report built, claims.csv against values and verdicts worked out by hand (FINAL, SETTLE):
    C1 (24 + 1) / (4 + 1) = 5, every resample the same, but no frozen control ran: not testable. C2
    1 - 9 / 10.5 = 0.1429 with per-seed ratios 0.2, 0.1, 0.13: the CI straddles 0.15. C3 1 - 9 / 11 =
    0.1818 with the jackknife-t CI [0.141, 0.223] (test_paired_ci_is_the_jackknife_t_interval_by_hand),
    which straddles the band's 0.16: inconclusive. C4 10 / 5 = 2: not testable either. C5a violation 0:
    holds; C5b: does not hold. C6 the relative gaps shrink from rho 15 to 20 (DT: 0.2 -> 0.1818): the
    slope (0.1818 - 0.2) / 5 = -0.00364, does not hold. With 3 seeds every verdict reads preliminary and
    the note says what it would read."""
    import csv

    from reports.claims import COLUMNS

    root = tmp_path / "results"
    db = ResultsDB.at(root)
    db.experiment_id("e2e")
    config = {"energy_budget_kj": 46.75, "fig3_density": 20.0, "data": {"expert": "td3-lag"}}

    def log(algorithm, density, seed, final):
        tags = {"algorithm": algorithm, "base_algorithm": algorithm, "density": f"{density:g}",
                "seed": str(seed), "config_hash": f"{algorithm}{density}{seed}{final}"}
        run = db.start_run("e2e", f"{algorithm}-{density}-{seed}", tags, {"config_full": json.dumps(config)})
        db.log_rows(run, [(j, {"aoi": final, "energy_kj": 40.0, "oldest_first_aoi": 5.0,
                               "lower_bound_aoi": 4.0, "violation": 0.0}) for j in range(50)])
        db.log_summary(run, {"final_aoi": final, "final_violation_rate": 0.0, "improved": 1.0,
                             "convergence_episode": SETTLE[algorithm], "eval_aoi": final})
        db.finish(run)

    log("apdt", 20.0, 0, 100.0)  # superseded by the run of the same cell logged after it
    for algorithm, values in FINAL.items():
        for density, shift in ((15.0, -1.0), (20.0, 0.0)):
            for seed, value in enumerate(values):
                log(algorithm, density, seed, value + shift)
    build_report(root, "e2e", log=quiet)
    with open(root / "reports" / "e2e" / "claims.csv") as handle:
        reader = csv.DictReader(handle)
        assert tuple(reader.fieldnames) == COLUMNS
        rows = {row["id"]: row for row in reader}
    assert list(rows) == ["C1", "C2", "C3", "C4", "C5a", "C5b", "C6", "C7", "C8", "C9"]
    expected = {"C1": (5.0, "not testable"), "C2": (1 - 9 / 10.5, "inconclusive"),
                "C3": (1 - 9 / 11, "inconclusive"), "C4": (2.0, "not testable"), "C5a": (0.0, "holds"),
                "C5b": (0.0, "does not hold"), "C6": ((1 - 9 / 11 - 0.2) / 5, "does not hold")}
    for cid, (value, would) in expected.items():
        row = rows[cid]
        assert float(row["value"]) == pytest.approx(value, abs=1e-3), cid
        assert row["verdict"] == "preliminary" and row["seeds"] == "3", cid
        assert f"would read '{would}'" in row["note"], (cid, row["note"])
    assert float(rows["C2"]["low"]) < 0.15 < float(rows["C2"]["high"])  # straddles its threshold
    # the jackknife-t interval worked out in test_paired_ci_is_the_jackknife_t_interval_by_hand
    assert (float(rows["C3"]["low"]), float(rows["C3"]["high"])) == (pytest.approx(0.141, abs=1e-3),
                                                                     pytest.approx(0.223, abs=1e-3))
    assert rows["C1"]["direction"] == "APDT better" and rows["C6"]["direction"] == "APDT worse"
    assert rows["C7"]["verdict"] == "inconclusive" and "no runs of apdt and apdt-flat" in rows["C7"]["note"]


def test_claims_with_five_seeds_give_verdicts():
    """With frozen controls 2 (APDT, DT) and 1 (the DRL rows) above every seed, each method learns online:
    C0-apdt = 1 - 9 / 11 (means over 5 seeds: 8.8 / 10.8), C0-sac-lag = 1 - 10.3 / 11.3; C1 = 25 / 5."""
    from reports.claims import claims

    final, settle = _with_frozen(_five(FINAL), SETTLE, LEARNING)
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert [c for c in table if c.startswith("C0")] == [f"C0-{m}" for m in ("td3-lag", "sac-lag", "ipo", "dt",
                                                                          "apdt")]
    assert table["C0-apdt"].value == pytest.approx(1 - 8.8 / 10.8) and table["C0-apdt"].verdict == "holds"
    assert table["C0-sac-lag"].value == pytest.approx(1 - 10.3 / 11.3)
    assert table["C1"].verdict == "holds" and table["C1"].seeds == 5 and table["C1"].value == 5.0
    assert table["C1"].note.startswith("rule: threshold")
    assert table["C3"].verdict == "does not hold" and table["C3"].note.startswith("rule: band")
    assert table["C5b"].verdict == "does not hold"


def test_the_extension_rows_are_read_beside_the_paper_rows_in_the_notes():
    """With apdt-ext and dt-ext holding apdt's and dt's numbers, C2, C3 and C5 read the same on them, in the
    note (C3: 1 - 8.8 / 10.8 over 5 seeds); without them, the notes say nothing of the extension."""
    from reports.claims import claims

    final, settle = _with_frozen(_five(FINAL), SETTLE, LEARNING)
    plain = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert not any("extension" in c.note for c in plain.values())
    final = {**final, "apdt-ext": final["apdt"], "dt-ext": final["dt"]}
    settle = {**settle, "apdt-ext": settle["apdt"], "dt-ext": settle["dt"]}
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    c3 = table["C3"]
    assert c3.value == pytest.approx(1 - 8.8 / 10.8)
    reading = f"{c3.value:.3f} [{c3.low:.3f}, {c3.high:.3f}]"
    assert f"on the extension (apdt-ext against dt-ext): {reading}" in c3.note
    assert "on the extension (apdt-ext against sac-lag)" in table["C2"].note
    # C5a over apdt-ext and every DRL method, each in its paper row where its extension row did not run
    assert "on the extension (apdt-ext, td3-lag, sac-lag, ipo): 0.000" in table["C5a"].note
    assert "on the extension (dt-ext): 0.000" in table["C5b"].note
    # a DRL method's extension row, where it ran, is what the extension's reading compares with
    final = {**final, "sac-lag-ext": final["sac-lag"]}
    settle = {**settle, "sac-lag-ext": settle["sac-lag"]}
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert "on the extension (apdt-ext against sac-lag-ext)" in table["C2"].note
    assert "on the extension (apdt-ext, td3-lag, sac-lag-ext, ipo): 0.000" in table["C5a"].note
    # with two DRL extension rows, C2's reads the one that ends lower: td3-lag-ext, given sac-lag's
    # 10-11.5, against sac-lag-ext, given td3-lag's 14-16
    final = {**final, "td3-lag-ext": final["sac-lag"], "sac-lag-ext": final["td3-lag"]}
    settle = {**settle, "td3-lag-ext": settle["sac-lag"]}
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert "on the extension (apdt-ext against td3-lag-ext)" in table["C2"].note


def test_the_extension_readings_skip_rows_that_cannot_learn_and_report_a_row_built_to_fail():
    """C2's extension reading compares with a DRL method's learning extension row, never its frozen
    control (here ending lower, at 1-2: it would win a plain minimum) nor a heuristic; in a scratch
    experiment (no pre-trained DRL rows, no DRL extension rows) it falls back to the scratch row; and a DRL
    extension row built to break the budget (violation rate 0.5 at every seed) is what C5a's extension
    note reads, not a 0."""
    from reports.claims import claims
    from reports.data import Results

    final, settle = _with_frozen(_five(FINAL), SETTLE, LEARNING)
    final = {**final, "apdt-ext": final["apdt"], "dt-ext": final["dt"], "sac-lag-ext": final["sac-lag"],
             "sac-lag-ext-frozen": (1.0, 2.0, 1.0, 2.0, 1.0), "hover-oldest": (0.5,) * 5}
    settle = {**settle, "apdt-ext": 4.0, "dt-ext": 9.0, "sac-lag-ext": 24.0, "sac-lag-ext-frozen": 0.0,
              "hover-oldest": 0.0}
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert "on the extension (apdt-ext against sac-lag-ext)" in table["C2"].note
    assert "on the extension (apdt-ext, td3-lag, sac-lag-ext, ipo): 0.000" in table["C5a"].note

    results = _synthetic(final, settle)
    broken = [dataclasses.replace(run, summary={**run.summary, "final_violation_rate": 0.5})
              if run.algorithm == "sac-lag-ext" else run for run in results.runs]
    table = {c.id: c for c in claims(Results("synthetic", broken), 20.0)}
    assert "on the extension (apdt-ext, td3-lag, sac-lag-ext, ipo): 0.500" in table["C5a"].note

    scratch = {("td3-lag-scratch" if k == "td3-lag" else k): v for k, v in final.items()
               if k in ("apdt", "dt", "td3-lag", "apdt-ext", "dt-ext")}
    scratch_settle = {("td3-lag-scratch" if k == "td3-lag" else k): v for k, v in settle.items()}
    table = {c.id: c for c in claims(_synthetic(scratch, scratch_settle), 20.0)}
    assert "on the extension (apdt-ext against td3-lag-scratch)" in table["C2"].note


def test_a_method_that_never_settles_makes_the_speed_claims_inconclusive():
    from reports.claims import claims

    final, settle = _with_frozen(_five(FINAL), {**SETTLE, "apdt": 48.0, "dt": 49.0}, LEARNING)
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert table["C1"].verdict == table["C4"].verdict == "inconclusive"
    assert "did not settle" in table["C4"].note and "rule: never settles" in table["C4"].note


def test_a_speed_claim_is_not_testable_where_a_compared_method_does_not_learn_online():
    """APDT's frozen control ends where APDT does (C0-apdt = 0 at every seed: does not hold): C1 and C4
    read 'not testable' whatever the ratio (here 25 / 5 and 10 / 5), and the note says who learns: DT
    lowers its AoI by 1 - 10.8 / 12.8 = 0.156 against its control. Without DT's control C4 is not testable
    either, and says so."""
    from reports.claims import claims

    final, settle = _with_frozen(_five(FINAL), SETTLE, {**LEARNING, "apdt": 0.0})
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert table["C0-apdt"].verdict == "does not hold" and table["C0-apdt"].value == 0.0
    for cid in ("C1", "C4"):
        assert table[cid].verdict == "not testable", cid
        assert table[cid].note.startswith("rule: not learning; apdt does not learn online (C0 0.000"), cid
    assert "dt learns online (C0 0.156" in table["C4"].note
    final = {k: v for k, v in final.items() if k != "dt-frozen"}
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert "C0-dt" not in table and "dt: no frozen control ran" in table["C4"].note


def test_settling_sooner_at_a_worse_level_is_speed_and_a_shrinking_disadvantage_is_no_growing_advantage():
    """APDT settles at episode 4 where the others take 9-40, but at twice their AoI. C1 is about speed
    alone (25 / 5 = 5: holds, its note gives the final-AoI gap); C2 says the level. Its relative gap grows
    with rho (from 1 - 19/9.5 = -1.0 at rho 15 to 1 - 20/10.5 = -0.90 at 20 against sac-lag): that is a
    shrinking disadvantage."""
    from reports.claims import claims

    worse = {**_five(FINAL), "apdt": (20.0, 20.0, 20.0, 20.0, 20.0)}
    final, settle = _with_frozen(worse, SETTLE, LEARNING)
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert table["C1"].value == pytest.approx(5.0) and table["C1"].verdict == "holds"
    assert "final AoI 1 - APDT / sac-lag: -0.942" in table["C1"].note
    assert table["C2"].verdict == "does not hold"
    assert table["C6"].value > 0 and table["C6"].verdict == "does not hold"
    assert "no advantage to grow" in table["C6"].note and "rule: no advantage" in table["C6"].note


def test_a_missing_cell_or_a_gap_does_not_void_a_claim():
    """A seed with a missing value is left out of the pairing (not resampled around); a method missing at
    one density leaves C5a and C6 to the densities where the methods they compare all ran."""
    from reports.claims import claims

    value, low, high, seeds = paired_ci(lambda s: s[("a", 1.0)] - s[("b", 1.0)],
                                               {("a", 1.0): {0: 3.0, 1: float("nan"), 2: 5.0},
                                                ("b", 1.0): {0: 1.0, 1: 1.0, 2: 1.0}})
    assert (value, seeds) == (pytest.approx(3.0), 2) and low <= 3.0 <= high
    results = _synthetic(_five(FINAL), SETTLE)
    results.runs = [r for r in results.runs if not (r.algorithm == "ipo" and r.density == 15.0)]
    table = {c.id: c for c in claims(results, 20.0)}
    assert table["C5a"].verdict == "holds" and table["C5a"].seeds == 5
    assert np.isfinite(table["C6"].value)


# ---------------------------------------------------------------------------------------------- one expert
def test_the_expert_is_the_rows_own_model_at_the_data_seed_and_its_runs_carry_its_hash(tmp_path):
    """The datasets come from the cached model of `[data] expert` at the data seed, the same file the
    row of that algorithm and seed starts from; the run's tags name it and the manifest's hash."""
    sweep, root, db = prepared(tmp_path, algorithms=("hover-oldest", "random"))
    expert_model = pipeline.model_spec(sweep, "hover-oldest", sweep.data.seed, root)
    assert pipeline.expert_model_spec(sweep).key == expert_model.key
    pipeline.online_run(sweep, pipeline.Cell("hover-oldest", 4.0, 0), root, db, log=quiet)
    tags = db.runs("tiny")[0].data.tags
    manifest = Dataset.load(pipeline.data_paths(sweep, root)["u3"]).meta
    assert tags["pretrained_sha256"] == tags["expert_sha256"] == manifest["expert_sha256"]
    assert manifest["expert_model"] == pipeline.pretrained_model(sweep, "hover-oldest", 0, root)[0].name


def test_one_pretraining_budget_for_every_drl_method(tmp_path):
    sweep, root, _ = prepared(tmp_path, algorithms=("td3-lag", "sac-lag", "ipo", "dt"),
                              top="pretrain_episodes = 8")
    budgets = {a: pipeline.model_spec(sweep, a, 0, root).full_config().get("pretrain_episodes")
               for a in ("td3-lag", "sac-lag", "ipo")}
    assert budgets == {"td3-lag": 8, "sac-lag": 8, "ipo": 8}
    # DT builds on the td3-lag model of its seed: DT's model key names that model's
    dt = pipeline.model_spec(sweep, "dt", 1, root)
    assert dt.builds_on == {"td3-lag": pipeline.model_spec(sweep, "td3-lag", 1, root).key}
    with pytest.raises(SweepError, match=r"config.sac-lag.pretrain_episodes: set the top-level"):
        load(tiny_sweep(tmp_path / "bad", algorithms=("sac-lag",),
                        extra="[config.sac-lag]\npretrain_episodes = 8\n"))


def test_dt_reads_the_td3_lag_rows_recording_to_the_same_numbers_as_its_live_helper(tmp_path):
    """The recording's lever: the `td3-lag` run records its episodes; DT's run at the same density
    and seed takes them instead of playing its helper, and logs what a live helper gives."""
    extra = ("[config.td3-lag]\nnum_envs = 4\nhidden = 16\nwarmup_steps = 200\n"
             "[config.dt]\npretrain_steps = 3\nd_model = 16\nlayers = 1\ncontext = 4\nbatch_size = 4\n"
             "finetune_steps = 2\n")
    histories = {}
    for name, cells in (("replayed", ("td3-lag", "dt")), ("live", ("dt",))):
        sweep, root, db = prepared(tmp_path / name, algorithms=("td3-lag", "dt"), episodes=4, extra=extra,
                                   top="pretrain_episodes = 8")
        lines: list[str] = []
        for algorithm in cells:
            pipeline.online_run(sweep, pipeline.Cell(algorithm, 4.0, 0), root, db, log=lines.append)
        (run,) = [r for r in db.runs("tiny") if r.data.tags["algorithm"] == "dt"]
        histories[name] = [db.history(run.info.run_id, k) for k in ("aoi", "loss", "helper_aoi")]
        recorded = any("td3-lag's 4 recorded online episodes" in line for line in lines)
        assert recorded == (name == "replayed")
        tuning = [v for _, v in db.history(run.info.run_id, "clock_finetune_s")]  # seconds per episode
        assert len(tuning) == 4 and all(s > 0 for s in tuning)
        assert run.data.metrics["finetune_wall_s"] == pytest.approx(sum(tuning))
        assert run.data.metrics["finetune_wall_s"] < run.data.metrics["run_wall_s"]
    assert histories["replayed"] == histories["live"]


def test_the_runs_keep_the_datasets_energy_and_the_data_page_draws_it(tmp_path):
    """`datasets.json` holds each training scenario's per-episode energy from its manifest and the budget;
    the data page's panel titles give the share within the budget, counted here by hand."""
    from reports.data import Results
    from reports.data_page import figure_datasets

    sweep, root, _ = prepared(tmp_path)
    kept = json.loads(pipeline.datasets_artifact(sweep, root, tmp_path).read_text())
    paths = pipeline.data_paths(sweep, root)
    assert sorted(kept) == sorted(paths)
    for name, path in paths.items():
        meta = json.loads(Path(f"{path}.json").read_text())["meta"]
        assert kept[name]["episode_energy_kj"] == meta["episode_energy_kj"]
        assert kept[name]["budget_kj"] == meta["scenario"]["energy_budget_j"] / 1e3
    data = {"u3": {"budget_kj": 10.0, "policy": "mixture", "episode_energy_kj": [9.0, 9.5, 10.0, 12.0],
                   "episode_aoi": [1.0] * 4, "episode_policy": ["hover-oldest"] * 3 + ["fly-oldest"]}}
    fig = figure_datasets(data, Results("e", []))
    assert fig.axes[0].get_title() == "u3: 4 episodes, 75% in budget"  # 9, 9.5, 10 of 4


def test_a_part_by_rows_has_the_whole_sweeps_cells_and_run_identities(tmp_path):
    """`apdt sweep FILE --rows dt,dt-frozen` (the rows whose budget changed, run beside an imported record
    of the rest): the part's cells are the whole sweep's for those rows, in the file's order, with the
    same run identities, though the part lacks the row whose recordings DT replays (it plays its helper
    live, to the same numbers); a frontier's targets come with their row, and a frontier setting that no
    chosen row has is left out; a row the file lacks, or a frontier target named alone, is refused in one
    line."""
    import tomllib

    from apdt_bench.cli import UsageError, only_rows

    whole, root, _ = prepared(tmp_path, algorithms=("hover-oldest", "td3-lag", "dt", "dt-frozen", "apdt"),
                              top="target_returns = [0.8, 1.2]\ntarget_costs = [0.9, 1.1]")
    raw = tomllib.loads(Path(whole.source).read_text())
    part, part_raw = only_rows(whole, raw, ("dt-frozen", "dt"))
    assert part.algorithms == ("dt", "dt-frozen", "dt-r0.8", "dt-r1.2")
    assert part.target_returns == (0.8, 1.2) and part.target_costs == () and "target_costs" not in part_raw
    cells = part.cells()
    assert cells == [c for c in whole.cells() if c[0] in part.algorithms] and len(cells) == 4

    def identities(sweep) -> list[str]:
        return [pipeline.run_identity(sweep, pipeline.Cell(a, d, s), root)[0] for a, d, s in cells]

    assert identities(part) == identities(whole)
    assert pipeline.recorded_bases(whole, "dt") == ["td3-lag"] and pipeline.recorded_bases(part, "dt") == []
    with pytest.raises(UsageError, match=r"^--rows dt,sac-lag: .*tiny.toml has no row sac-lag \(its rows: "
                                         r"hover-oldest, td3-lag, dt, dt-frozen, apdt\)$"):
        only_rows(whole, raw, ("dt", "sac-lag"))
    with pytest.raises(UsageError, match=r"^--rows apdt-c0.9: apdt-c0.9 comes with its row apdt: give the "
                                         r"row alone$"):
        only_rows(whole, raw, ("apdt-c0.9",))


def test_a_sweep_split_over_two_results_folders_and_joined_by_export_and_import_reports_as_one(tmp_path):
    """Seed 0 in one folder (`--seeds 0`: the whole sweep's cells), exported; imported into a second
    folder, which then runs seed 1: the same claims and per-density tables as one folder that ran both,
    the imported cells never redone, their artifacts and re-logged metrics carried, the stage clocks added
    once, and the record refused when it is corrupted or of another protocol."""
    import tomllib

    from apdt.results import add_stage_time, stage_times
    from apdt.transfer import TransferError, read_record
    from apdt_bench.cli import _only_seeds, main
    from scripts.check_results import main as check_main
    from scripts.check_results import problems

    extra = "[config.apdt]\npretrain_steps = 3\nd_model = 16\nlayers = 1\ncontext = 4\nbatch_size = 4"
    algorithms = ("hover-oldest", "random", "apdt-pointer")

    def folder(name: str):
        sweep, root, db = prepared(tmp_path / name, algorithms=algorithms, episodes=4, extra=extra)
        text = Path(sweep.source).read_text().replace("seeds = [0]", "seeds = [0, 1]")
        Path(sweep.source).write_text(text)
        return load(sweep.source), root, db

    def run(sweep, root, db, seeds) -> list[float]:
        return [pipeline.online_run(sweep, pipeline.Cell(a, 4.0, s), root, db, log=quiet).get("skipped", 0.0)
                for s in seeds for a in algorithms]

    whole, root_whole, db_whole = folder("whole")
    run(whole, root_whole, db_whole, (0, 1))
    part, root_a, db_a = folder("a")
    part, _ = _only_seeds(part, tomllib.loads(Path(part.source).read_text()), (0,))
    assert part.seeds == (0,) and part.cells() == [c for c in whole.cells() if c[2] == 0]
    def identities(sweep_file) -> list[str]:  # of the part's cells, as `sweep_file` defines them
        return [pipeline.run_identity(sweep_file, pipeline.Cell(a, d, s), root_whole)[0]
                for a, d, s in part.cells()]

    assert identities(part) == identities(whole)  # the part's cells are the whole sweep's
    run(part, root_a, db_a, (0,))
    retried = next(r for r in db_a.runs("tiny") if r.info.run_name == "random-rho4-s0").info.run_id
    db_a.log_summary(retried, {"run_wall_s": 99.0})  # a retried finish logs its summary again at step 0
    add_stage_time(root_a, "tiny", "online", 60.0)
    record = tmp_path / "tiny-s0.npz"
    assert main(["--results", str(root_a), "export", "--experiment", "tiny", str(record)]) == 0

    second, root_b, db_b = folder("b")
    assert main(["--results", str(root_b), "import", str(record)]) == 0
    assert stage_times(root_b)["tiny"] == {"online": 60.0}
    assert run(second, root_b, db_b, (0, 1)) == [1.0, 1.0, 1.0, 0.0, 0.0, 0.0]  # seed 0 is there already
    assert main(["--results", str(root_b), "import", str(record)]) == 0  # nothing twice, clocks once
    assert stage_times(root_b)["tiny"] == {"online": 60.0}
    imported = {r.info.run_name: r for r in db_b.runs("tiny") if "imported_from" in r.data.tags}
    assert sorted(imported) == ["apdt-pointer-rho4-s0", "hover-oldest-rho4-s0", "random-rho4-s0"]
    assert len(db_b.runs("tiny")) == 6
    copy = imported["random-rho4-s0"]
    assert copy.data.metrics["run_wall_s"] == 99.0 and len(db_b.history(copy.info.run_id, "run_wall_s")) == 2
    assert "attention.npz" in db_b.artifact_names("tiny", imported["apdt-pointer-rho4-s0"].info.run_id)
    reports = [build_report(root, "tiny", log=quiet).parent for root in (root_b, root_whole)]
    assert (reports[0] / "claims.csv").read_bytes() == (reports[1] / "claims.csv").read_bytes()
    tables = [(r / "per_density.csv").read_text().splitlines() for r in reports]
    assert tables[0][0].endswith(",wall s")  # the one column that differs: two executions' own clocks
    assert [line.rsplit(",", 1)[0] for line in tables[0]] == [line.rsplit(",", 1)[0] for line in tables[1]]

    def numbers(summary: dict[str, float]) -> dict[str, float]:
        return {k: v for k, v in summary.items() if not k.endswith("wall_s")}

    joined, alone = load_results(db_b, "tiny"), load_results(db_whole, "tiny")
    for a, b in zip(joined.runs, alone.runs, strict=True):
        assert (a.algorithm, a.seed, a.config) == (b.algorithm, b.seed, b.config)
        assert numbers(a.summary) == numbers(b.summary)
        assert all(np.array_equal(a.curves[k], b.curves[k]) for k in a.curves)
    assert problems(root_b, second.source) == [] and problems(root_a, part.source, (0,)) != []  # no report
    moved = next(r for r in db_b.runs("tiny") if r.info.run_name == "hover-oldest-rho4-s1")
    db_b.client.set_tag(moved.info.run_id, "config_hash", "oldbudget")  # a run the file no longer makes
    assert any(line.startswith("hover-oldest-rho4-s1: config_hash oldbudget is not ")
               for line in problems(root_b, second.source))
    db_b.client.set_tag(moved.info.run_id, "config_hash", moved.data.tags["config_hash"])
    reader = next(r for r in db_b.runs("tiny") if r.info.run_name == "apdt-pointer-rho4-s1")
    db_b.client.set_tag(reader.info.run_id, "dataset_sha256", "elsewhere")  # a part that read other data
    assert any("2 sets of datasets" in line for line in problems(root_b, second.source))
    assert pipeline.other_datasets(second, root_b, db_b) == {"elsewhere": 1}  # what a sweep here notes
    twin = next(r for r in db_b.runs("tiny") if r.info.run_name == "random-rho4-s1")
    db_b.client.set_tag(twin.info.run_id, "config_hash", reader.data.tags["config_hash"])  # one config twice
    twice = f"config_hash {reader.data.tags['config_hash']}: FINISHED 2 times"
    assert twice in problems(root_b, second.source)
    # a part by rows, in a folder of its own, checks as that part (and not as the whole grid)
    rows, root_r, db_r = folder("r")
    for seed in (0, 1):
        for algorithm in ("hover-oldest", "random"):
            pipeline.online_run(rows, pipeline.Cell(algorithm, 4.0, seed), root_r, db_r, log=quiet)
    build_report(root_r, "tiny", log=quiet)
    assert problems(root_r, rows.source, rows=("hover-oldest", "random")) == []
    assert check_main([str(root_r), rows.source, "--rows", "random,hover-oldest"]) == 0
    assert check_main([str(root_r), rows.source]) == 1  # as the whole grid: apdt-pointer's cells lack
    assert any(line.startswith("FINISHED runs ") for line in problems(root_r, rows.source))
    [missing] = problems(root_r, rows.source, rows=("random", "dt"))
    assert missing.startswith("--rows random,dt: ") and "has no row dt" in missing

    payload = read_record(record)
    assert payload.experiment == "tiny" and len(payload.runs) == 3
    arrays = dict(np.load(record))
    runs = json.loads(arrays["runs.json"].tobytes())
    runs["runs"][0]["tags"]["protocol"] = "0"
    arrays["runs.json"] = np.frombuffer(json.dumps(runs).encode(), np.uint8)
    other = tmp_path / "other.npz"
    from apdt.checkpoint import save_arrays

    save_arrays(other, arrays, {})
    with pytest.raises(TransferError, match="runs of protocol 0, .*this code is protocol"):
        read_record(other)
    record.write_bytes(record.read_bytes()[:-10])
    with pytest.raises(TransferError, match="not a readable run record"):
        read_record(record)


def test_tuning_leaves_the_sequence_models_lr_to_the_curves_and_names_a_random_search(tmp_path):
    """DT's and APDT's lr comes from the held-out pre-training curves (the sweep files), not from `apdt
    tune`; a run of at most TPE's 10 start-up trials says in its tuned file that it was a random search."""
    import tomllib

    from sweeps import tuning
    from sweeps.spec import load

    assert set(tuning.space("dt")) == set(tuning.space("apdt-ext")) == {"target_quantile", "dropout"}
    assert tuning.space("td3-lag-ext") == tuning.SPACES["td3-lag"]  # a variant: its algorithm's space
    assert "random search" in tuning.search_kind(4) and tuning.search_kind(11) == ""
    path = tmp_path / "tuned.toml"
    tuning.write_tuned(path, {"ipo": {"lr": 3e-4}}, {"ipo": 15.0}, load("quick"), 4)
    header = path.read_text().splitlines()[2]
    assert header.endswith("4 trials are within TPE's 10 random start-up trials: a seeded random search.")
    # tuning DT again keeps the lr the previous file gave it (the paper sweeps read it), and IPO's table
    quick = load("quick")
    tuning.write_tuned(path, {"dt": {"dropout": 0.05, "target_quantile": 0.7}}, {"dt": 22.0}, quick, 4)
    assert tomllib.loads(path.read_text())["ipo"] == {"lr": 3e-4}
    path.write_text(path.read_text().replace("[dt]", "[dt]\nlr = 3.3e-5", 1))
    tuning.write_tuned(path, {"dt": {"dropout": 0.1, "target_quantile": 0.8}}, {"dt": 21.0}, quick, 4)
    assert tomllib.loads(path.read_text())["dt"] == {"dropout": 0.1, "target_quantile": 0.8, "lr": 3.3e-5}
