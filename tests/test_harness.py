"""The harness without Ray: sweep files, the results DB, online runs, resume, faults, the report."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from apdt.checkpoint import IntegrityError, config_hash
from apdt.results import ResultsDB, check_cluster, flatten_params, tracking_uri
from reports.build import build_report
from reports.claims import _verdict
from reports.data import ReportError
from reports.data import load as load_results
from reports.stats import bootstrap_ci, iqm, slope
from sweeps import pipeline
from sweeps.spec import SweepError, load, parse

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


def tiny_sweep(tmp_path: Path, algorithms=("hover-oldest", "random"), episodes=6, extra="") -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = tmp_path / "tiny.toml"
    text = TINY.format(algorithms=list(algorithms), episodes=episodes, extra=extra)
    path.write_text(text.replace("'", '"'))
    return path


def prepared(tmp_path: Path, **kwargs):
    sweep = load(tiny_sweep(tmp_path, **kwargs))
    root = tmp_path / "results"
    for n in sweep.data.users:
        pipeline.collect_data(sweep, root, n, log=lambda line: None)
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


def test_sqlite_with_a_remote_cluster_is_refused():
    check_cluster("sqlite:////x/mlflow.db", None)
    check_cluster("http://tracking:5000", "ray://head:10001")
    with pytest.raises(ValueError, match="MLFLOW_TRACKING_URI=.*RAY_ADDRESS='ray://head:10001'"):
        check_cluster("sqlite:////x/mlflow.db", "ray://head:10001")


@pytest.mark.parametrize("change, message", [
    ({"preset": "moon"}, "preset='moon': unknown"),
    ({"algorithms": ["apdt", "bogus"]}, "algorithms: 'bogus' unknown"),
    ({"online_episodes": 0}, "online_episodes=0: must be >= 1"),
    ({"densities": [99.0]}, "densities: scenario.density=99.0"),
    ({"config": {"td3-lag": {"gama": 0.9}}}, "config.td3-lag: td3-lag.config.gama: unknown field"),
    ({"colour": "red"}, "unknown field 'colour'"),
    ({"profile": "huge"}, "profile='huge'"),
    ({"seeds": [0, 0]}, "seeds=\\[0, 0\\], densities: distinct values"),
    ({"densities": ["a"]}, "densities=\\['a'\\]: expected a non-empty list of numbers"),
    ({"checkpoint_every": 0}, "checkpoint_every=0: must be an integer >= 1"),
    ({"max_failures": -1}, "max_failures=-1: must be an integer >= 0"),
    ({"fig3_density": 15.0}, "fig3_density=15: must be one of the densities"),
    ({"experiment": "../x"}, "experiment='../x': use letters"),
    ({"data": {"users": [0]}}, "data.users=\\[0\\]: expected a non-empty list of integers >= 1"),
    ({"data": {"expert_steps": "5"}}, "data.expert_steps='5': must be an integer >= 1"),
    ({"plugins": {"x": "no_such_module:X"}}, "plugins.x: cannot import 'no_such_module:X'"),
])
def test_bad_sweep_fields_are_named(change, message):
    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["td3-lag"],
           "densities": [20.0], "seeds": [0], "online_episodes": 2, **change}
    with pytest.raises(SweepError, match=message):
        parse(raw, "f.toml")


def test_the_profiles_sweep_files_parse():
    for name in ("smoke", "quick", "paper", "paper-contested"):
        sweep = load(name)
        assert set(sweep.algorithms) >= {"apdt", "dt", "sac-lag", "td3-lag", "ipo", "hover-oldest",
                                         "fly-oldest", "random"}
    assert load("paper").preset == "binding" and load("paper-contested").preset == "contested"
    assert load("paper").data.expert_steps == 100_000 and len(load("paper").seeds) == 5


def test_iqm_and_bootstrap_against_hand_values():
    assert iqm(np.array([1.0, 2.0, 3.0])) == pytest.approx(2.0)  # < 4 values: the mean
    # 8 values sorted -50, 1, ..., 6, 100: trim 2 at each end -> mean of 2, 3, 4, 5
    assert iqm(np.array([100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -50.0])) == pytest.approx(3.5)
    assert bootstrap_ci(lambda s: s[("a", 1.0)], {("a", 1.0): np.array([2.0, 2.0])}) == (2.0, 2.0)
    low, high = bootstrap_ci(lambda s: s[("a", 1.0)], {("a", 1.0): np.arange(10.0)})
    assert 1.5 < low < 4.5 < high < 7.5
    assert slope([15, 20, 25], [1.0, 2.0, 3.0]) == pytest.approx(0.2)


def test_verdicts():
    def above(v):
        return v >= 2

    def below(v):
        return v < 2

    assert _verdict(2.1, 3.0, above, below) == "holds"
    assert _verdict(0.5, 1.9, above, below) == "does not hold"
    assert _verdict(1.5, 2.5, above, below) == "inconclusive"
    assert _verdict(float("nan"), 2.5, above, below) == "inconclusive"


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
    again = pipeline.online_run(sweep, cell, root, db, log=quiet)
    assert again["skipped"] == 1.0 and again["final_aoi"] == summary["final_aoi"]
    assert len(db.runs("tiny")) == 1


def test_pretrained_models_are_cached_by_content_and_shared_by_densities(tmp_path):
    sweep, root, db = prepared(tmp_path, algorithms=("td3-lag",),
                               extra="[config.td3-lag]\npretrain_episodes = 8\npretrain_min_episodes = 8\n"
                                     "num_envs = 4\n")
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
    extra = "[config.td3-lag]\npretrain_episodes = 8\npretrain_min_episodes = 8\nnum_envs = 4\n"
    sweep, root, db = prepared(tmp_path / "a", algorithms=("td3-lag",), extra=extra)
    cell = pipeline.Cell("td3-lag", 4.0, 0)
    reference = pipeline.online_run(sweep, cell, root, db, log=quiet)
    ref_aoi = db.history(db.runs("tiny")[0].info.run_id, "aoi")

    sweep, root, db = prepared(tmp_path / "b", algorithms=("td3-lag",), extra=extra)
    saved = tmp_path / "ckpt"

    def crash_after_first_checkpoint(progress, algo, row):
        progress.save(saved, algo)
        raise CrashError

    with pytest.raises(CrashError):
        pipeline.online_run(sweep, cell, root, db, checkpoint_out=crash_after_first_checkpoint, log=quiet)
    assert [r.info.status for r in db.client.search_runs([db.experiment_id("tiny")])] == ["FAILED"]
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
    assert [line.split(",")[0] for line in claims[1:]] == ["C1", "C2", "C3", "C4", "C5", "C6"]
    assert "no runs of apdt" in claims[1]


def _synthetic(final: dict[str, tuple[float, float]], convergence: dict[str, float], episodes: int = 50):
    """Results with 2 seeds per (algorithm, density in {15, 20}): final_aoi per seed as given at rho 20
    and 2 more at rho 15."""
    from reports.data import Results, Run

    runs = []
    for algorithm, values in final.items():
        for density, shift in ((15.0, -2.0), (20.0, 0.0)):
            for seed, value in enumerate(values):
                summary = {"final_aoi": value + shift, "final_violation_rate": 0.0,
                           "convergence_episode": convergence[algorithm]}
                curves = {k: np.zeros(episodes) for k in ("aoi", "energy_kj", "lower_bound_aoi", "violation")}
                runs.append(Run(f"{algorithm}{density}{seed}", algorithm, density, seed, "h", "sha", summary,
                                curves, {"energy_budget_kj": 46.75}, {}))
    return Results("synthetic", runs)


def test_claims_against_hand_values():
    from reports.claims import claims

    results = _synthetic({"apdt": (8.0, 8.0), "dt": (10.0, 10.0), "td3-lag": (12.0, 12.0),
                          "sac-lag": (11.0, 11.0), "ipo": (14.0, 14.0)},
                         {"apdt": 4.0, "dt": 20.0, "td3-lag": 30.0, "sac-lag": 25.0, "ipo": 49.0})
    table = {c.id: c for c in claims(results, 20.0)}
    assert "sac-lag" in table["C1"].measured_as  # best DRL: the lowest final AoI at rho = 20
    # episodes to settle counting the first: (25 + 1) / (4 + 1)
    assert table["C1"].value == pytest.approx(26.0 / 5.0) and table["C1"].verdict == "holds"
    assert table["C2"].value == pytest.approx(1 - 8.0 / 11.0) and table["C2"].verdict == "holds"
    assert table["C3"].value == pytest.approx(0.2) and table["C3"].verdict == "holds"
    assert table["C4"].value == pytest.approx(21.0 / 5.0) and table["C4"].verdict == "holds"
    assert table["C5"].value == 0.0 and table["C5"].verdict == "holds"
    # the gap is the same at both densities: slope 0, "grows" does not hold
    assert table["C6"].value == pytest.approx(0.0) and table["C6"].verdict == "does not hold"


def test_a_method_that_never_settles_makes_the_speed_claims_inconclusive():
    from reports.claims import claims

    results = _synthetic({"apdt": (8.0, 8.0), "dt": (10.0, 10.0), "td3-lag": (12.0, 12.0),
                          "sac-lag": (11.0, 11.0), "ipo": (14.0, 14.0)},
                         {"apdt": 48.0, "dt": 49.0, "td3-lag": 30.0, "sac-lag": 25.0, "ipo": 49.0})
    table = {c.id: c for c in claims(results, 20.0)}
    assert table["C1"].verdict == table["C4"].verdict == "inconclusive"
    assert "did not settle" in table["C4"].note


def test_tuning_objective_and_tuned_values_reach_the_sweep(tmp_path, monkeypatch):
    from sweeps import spec, tuning

    assert tuning.objective({"final_aoi": 10.0, "final_violation_rate": 0.05}) == 10.0
    assert tuning.objective({"final_aoi": 10.0, "final_violation_rate": 0.30}) == pytest.approx(30.0)
    assert set(tuning.SPACES) == {"apdt", "dt", "td3-lag", "sac-lag", "ipo"}
    base = load("quick")
    tuned = tmp_path / "tuned" / "t.toml"
    tuning.write_tuned(tuned, {"td3-lag": {"actor_lr": 2e-4}, "apdt": {"lr": 5e-5}},
                       {"td3-lag": 12.0, "apdt": 9.0}, base, 3)
    monkeypatch.setattr(spec, "SWEEPS_DIR", tmp_path)
    raw = {"experiment": "x", "profile": "paper", "preset": "binding", "algorithms": ["td3-lag", "apdt"],
           "densities": [20.0], "seeds": [0], "online_episodes": 2, "tuned": "tuned/t.toml",
           "config": {"apdt": {"lr": 7e-5}}}
    sweep = parse(raw, "f.toml")
    assert sweep.config["td3-lag"] == {"actor_lr": 2e-4}
    assert sweep.config["apdt"] == {"lr": 7e-5}  # the sweep's own value wins over the tuned one
    trial = tuning.trial_sweep(base, "ipo", {"lr": 1e-4})
    assert trial.seeds == (tuning.TUNING_SEED,) and trial.densities == (20.0,)
    assert trial.algorithms == ("ipo",)
    assert trial.config["ipo"]["lr"] == 1e-4 and trial.experiment == "quick-tuning"
