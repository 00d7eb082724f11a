"""Pre-training to a measured plateau: the learning-rate schedule, the holdout split, a held-out loss that
never moves the training's draws, the curves a run logs, and the plateau read from them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from apdt import registry
from apdt.datasets import Dataset
from apdt.decision import SequenceConfig, holdout_split, lr_factor
from apdt.registry import PretrainSetup
from reports.pretraining import steps_to_plateau
from tests.test_sequence_models import TARGET, TINY, TRAIN, datasets  # noqa: F401  (the fixture)


def test_the_schedule_warms_up_linearly_then_falls_along_a_half_cosine_to_a_tenth():
    c = dataclasses.replace(SequenceConfig(), pretrain_steps=100, warmup_steps=10, lr_decay="cosine")
    assert lr_factor(0, c) == pytest.approx(0.1)   # 1 / 10
    assert lr_factor(9, c) == pytest.approx(1.0)
    assert lr_factor(10, c) == pytest.approx(1.0)  # the decay starts at the top
    assert lr_factor(55, c) == pytest.approx(0.55)  # half-way: 0.1 + 0.9 x 0.5
    assert lr_factor(100, c) == pytest.approx(0.1)
    assert lr_factor(50, SequenceConfig()) == 1.0  # the default: a constant lr


def _dataset(episodes: int, prompts: list[tuple[int, int]]) -> Dataset:
    n, t = episodes, 4
    return Dataset(uav=np.arange(n * t * 2, dtype=np.float32).reshape(n, t, 2),
                   users=np.zeros((n, t, 2, 3), np.float32), mask=np.zeros((n, t, 2), bool),
                   actions=np.zeros((n, t, 3), np.float32),
                   rewards=np.arange(n * t, dtype=np.float32).reshape(n, t),
                   costs=np.zeros((n, t), np.float32), prompts=np.array(prompts, np.int64).reshape(-1, 2),
                   meta={"m": 1, "episode_policy": [f"p{i}" for i in range(n)]})


def test_a_subset_of_episodes_renumbers_its_prompts():
    data = _dataset(4, [(0, 3), (2, 1), (3, 0)])
    part = data.episodes(np.array([2, 3]))
    assert part.num_episodes == 2 and part.rewards[0, 0] == 8.0
    assert part.meta == {"m": 1, "episode_policy": ["p2", "p3"]}
    assert part.prompts.tolist() == [[0, 1], [1, 0]]
    # no prompt falls in episode 1: its first segment stands in
    assert data.episodes(np.array([1])).prompts.tolist() == [[0, 0]]


def test_the_holdout_is_a_disjoint_share_of_episodes_and_nothing_at_zero():
    data = _dataset(10, [(i, 0) for i in range(10)])
    train, held = holdout_split(data, 0.2, np.random.default_rng(0))
    assert held.num_episodes == 2 and train.num_episodes == 8
    starts = {float(e[0]) for e in (*train.rewards, *held.rewards)}
    assert starts == {4.0 * i for i in range(10)}  # every episode once
    same, none = holdout_split(data, 0.0, np.random.default_rng(0))
    assert same is data and none is None
    with pytest.raises(ValueError, match="cannot hold one out"):
        holdout_split(_dataset(1, [(0, 0)]), 0.5, np.random.default_rng(0))


@pytest.mark.parametrize("name", ["dt", "apdt"])
def test_measuring_the_held_out_loss_never_moves_the_training(name, datasets):  # noqa: F811
    def losses(**overrides):
        algo = registry.make(name, {**TINY, "pretrain_steps": 20, **overrides}, scenario=TARGET, seed=0)
        models = {b: _td3() for b in algo.builds_on}
        algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, models=models, log=lambda _: None))
        return algo.progress["losses"], algo.pretrain_curves()

    often, curves = losses(holdout=0.2, eval_every=5)
    rarely, few = losses(holdout=0.2, eval_every=1000)
    assert often == rarely
    assert [s for s, _ in curves["pretrain_curve_heldout"]] == [0, 5, 10, 15, 20]  # 0: untrained
    assert [s for s, _ in few["pretrain_curve_heldout"]] == [0, 20]
    assert curves["pretrain_curve_heldout"][-1] == few["pretrain_curve_heldout"][-1]
    # the training curve is the mean of the steps since the last measurement
    assert curves["pretrain_curve_train"][0][1] == pytest.approx(np.mean(often[:5]))
    whole, nothing = losses()
    assert nothing == {} and whole != often  # the holdout trains on fewer episodes


def _td3():
    from tests.test_sequence_models import td3_model

    return td3_model(0)


def test_a_schedule_changes_the_steps_and_leaves_lr_for_fine_tuning(datasets):  # noqa: F811
    algo = registry.make("apdt", {**TINY, "pretrain_steps": 10, "warmup_steps": 4, "lr_decay": "cosine"},
                         scenario=TARGET, seed=0)
    algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, log=lambda _: None))
    assert algo.optimizer.param_groups[0]["lr"] == algo.config.lr
    with pytest.raises(ValueError, match="lr_decay"):
        registry.make("dt", {"lr_decay": "linear"}, scenario=TARGET, seed=0)
    with pytest.raises(ValueError, match="holdout"):
        registry.make("dt", {"holdout": 1.0}, scenario=TARGET, seed=0)


def test_finetune_lr_is_the_step_of_every_online_fine_tuning_step(datasets):  # noqa: F811
    """DT, the row that fine-tunes online: each of its steps there runs at `finetune_lr` (read inside the
    optimizer's step), 0 keeps lr; the pre-trained weights and the model's key do not depend on it."""
    from apdt.pretrained import ModelSpec

    config = {**TINY, "pretrain_steps": 10, "warmup_steps": 4, "lr_decay": "cosine"}
    pool = Dataset.load(next(iter(datasets.values())))

    def stepped_at(overrides):
        algo = registry.make("dt", {**config, **overrides}, scenario=TARGET, seed=0)
        algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, log=lambda _: None))
        weights, seen, step = dict(algo.state()[0]), [], algo.optimizer.step

        def recording(*args, **kwargs):
            seen.append(algo.optimizer.param_groups[0]["lr"])
            return step(*args, **kwargs)

        algo.optimizer.step = recording
        algo.finetune(pool, 3)
        return algo, weights, seen

    plain, plain_weights, at_lr = stepped_at({})
    _, slow_weights, at_slow = stepped_at({"finetune_lr": 2.5e-5})
    assert at_lr == [plain.config.lr] * 3 and plain.config.lr == 1e-4
    assert at_slow == [2.5e-5] * 3
    assert plain_weights.keys() == slow_weights.keys()
    assert all(np.array_equal(plain_weights[k], slow_weights[k]) for k in plain_weights)
    keys = [ModelSpec("dt", c, 0, TRAIN).key for c in (config, {**config, "finetune_lr": 2.5e-5})]
    assert keys[0] == keys[1]  # online-only: one pre-trained model serves both


def test_the_plateau_is_the_first_measurement_within_two_percent_of_the_lowest():
    curve = np.array([[100, 1.0], [200, 0.5], [300, 0.405], [400, 0.40], [500, 0.406]])
    assert steps_to_plateau(curve) == (300, True)  # 0.405 <= 0.40 x 1.02 = 0.408; 300 <= 0.75 x 500
    falling = np.array([[100, 1.0], [200, 0.8], [300, 0.6], [400, 0.5]])
    assert steps_to_plateau(falling) == (400, False)
    flat = np.array([[0, 0.5], [100, 0.5], [200, 0.499], [300, 0.5], [400, 0.5]])
    assert steps_to_plateau(flat) == (0, False)  # never left its start: no plateau of learning


@pytest.mark.parametrize("name", ["dt", "bc"])
def test_a_model_that_cannot_learn_never_reads_as_at_its_plateau(name, datasets):  # noqa: F811
    """A row built to fail: a learning rate of 0 leaves the model where it started, and the plateau rule,
    which passes a learner of the same data, must not pass it."""
    config = ({**TINY, "pretrain_steps": 160, "holdout": 0.2, "eval_every": 20, "lr_decay": "cosine"}
              if name == "dt" else {"steps": 120, "eval_every": 20, "holdout": 0.2})

    def held(lr):
        algo = registry.make(name, {**config, "lr": lr}, scenario=TARGET, seed=0)
        algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, log=lambda _: None))
        return np.array(algo.pretrain_curves()["pretrain_curve_heldout"])

    still = held(0.0)
    assert np.allclose(still[:, 1], still[0, 1]) and not steps_to_plateau(still)[1]
    assert steps_to_plateau(held(3e-3))[1]


def test_adding_the_pretraining_fields_changed_no_published_run_identity(monkeypatch, tmp_path):
    """The fields added after protocol 6's sweeps (`added_later`) stay out of the hashes at their defaults:
    every row of the published `ablation` record (DT, APDT and their variants among them) has, with
    today's code and sweep file at the record's protocol and budgets, the config hash and model key it was
    published with."""
    import json

    from sweeps import pipeline
    from sweeps.spec import parse, read_table, resolve

    monkeypatch.setattr(pipeline, "expert_sha256", lambda paths: "not read")  # a tag, not in the hash
    record = np.load(Path(__file__).resolve().parents[1] / "docs" / "results" / "ablation" / "runs.npz")
    runs = json.loads(record["runs.json"].tobytes())["runs"]
    # the record predates the measured budgets (`budgets/paper.toml`, which the file reads since): its DT
    # and APDT trained at their defaults and the tuned values, as the file without that key says
    raw = read_table(resolve("ablation"))
    assert raw.pop("budgets") == "budgets/paper.toml"
    sweep, checked = parse(raw, str(resolve("ablation"))), set()
    for run in runs:
        tags = run["tags"]
        if tags["seed"] != "0" or tags["algorithm"] in checked:
            continue
        checked.add(tags["algorithm"])
        digests = {k.removeprefix("dataset_sha256."): v for k, v in tags.items()
                   if k.startswith("dataset_sha256.")}
        cell = pipeline.Cell(tags["algorithm"], float(tags["density"]), 0)
        monkeypatch.setattr(pipeline, "PROTOCOL", tags["protocol"])  # in the hash; raised since (7)
        key, now, _ = pipeline.run_identity(sweep, cell, tmp_path, digests)
        assert (key, now["pretrain_key"]) == (tags["config_hash"], tags["pretrain_key"]), tags["algorithm"]
    assert {"apdt", "dt", "apdt-pointer", "dt-pointer"} <= checked


def test_a_sweep_file_that_sets_the_list_in_view_outside_the_extension_is_refused_before_anything_runs():
    from sweeps.spec import SweepError, parse, read_table, resolve

    raw = read_table(resolve("smoke"))
    raw["config"] = {**raw["config"], "dt": {**raw["config"]["dt"], "list_in_view": True}}
    with pytest.raises(SweepError, match=r"dt.config.list_in_view=True: only with representation ="):
        parse(raw, "smoke.toml")


def test_a_sweep_file_with_an_unknown_schedule_is_refused_before_anything_runs():
    from sweeps.spec import SweepError, parse, read_table, resolve

    raw = read_table(resolve("smoke"))
    raw["config"] = {**raw["config"], "dt": {**raw["config"]["dt"], "lr_decay": "linear"}}
    with pytest.raises(SweepError, match=r"lr_decay='linear': must be one of 'none', 'cosine'"):
        parse(raw, "smoke.toml")
