"""Expert datasets: what is kept, the action encoding, the file format and its refusals, the CLI."""

import json

import numpy as np
import pytest

from apdt import registry
from apdt.checkpoint import IntegrityError
from apdt.datasets import PROMPT_LEN, Dataset, collect
from apdt.env.actions import decode_action
from apdt.env.physics import physics_vector
from apdt.experts import dataset_path, expert_spec
from apdt.scenario import Scenario
from apdt_bench.cli import main

SMALL = Scenario.preset("binding", num_users=4, horizon=20)


def test_random_expert_keeps_only_in_budget_episodes():
    scenario = Scenario.preset("binding", num_users=5)
    data = collect(registry.make("random", scenario=scenario, seed=0), scenario, 3000, seed=0,
                   num_envs=10)
    assert data.meta["collected_episodes"] == 30
    # random flights cost 46.75 kJ on average, exactly the budget: roughly half survive
    assert 0.2 < data.meta["kept_fraction"] < 0.8
    assert data.num_episodes == round(30 * data.meta["kept_fraction"])
    assert (data.costs.sum(axis=1) <= scenario.energy_budget_j + 1e-6).all()


def test_actions_are_stored_at_the_bin_centre_of_the_chosen_row():
    data = collect(registry.make("hover-oldest", scenario=SMALL), SMALL, 200, seed=1, noise_std=0.3)
    phys = physics_vector(SMALL)
    k = data.mask.sum(axis=2)
    bins = 2 * (np.arange(4) + 0.5) / 4 - 1
    assert np.isin(np.round(data.actions[..., 2], 6), np.round(bins, 6)).all()
    first = data.actions[0, 0].astype(float)
    assert decode_action(first, int(k[0, 0]), phys)[2] == 0  # all AoI 1: the oldest is row 0
    assert data.actions.min() >= -1 and data.actions.max() <= 1


def test_returns_and_costs_to_go_by_hand():
    data = collect(registry.make("hover-oldest", scenario=SMALL), SMALL, 40, seed=0, noise_std=0.0)
    np.testing.assert_allclose(data.returns_to_go()[0], np.cumsum(data.rewards[0][::-1])[::-1], rtol=1e-6)
    assert data.costs_to_go()[0, 0] == pytest.approx(20 * 400.0)  # hovering: 400 J a slot
    assert data.costs_to_go()[0, -1] == pytest.approx(400.0)
    assert (data.prompts[:, 1] + PROMPT_LEN <= SMALL.horizon).all()
    assert (data.prompts[:, 0] < data.num_episodes).all() and len(data.prompts) == 1000


def test_file_round_trip_and_refusals(tmp_path):
    data = collect(registry.make("hover-oldest", scenario=SMALL), SMALL, 60, seed=0)
    path = tmp_path / "d.npz"
    digest = data.save(path)
    back = Dataset.load(path, expected_sha256=digest)
    for name in Dataset.ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(data, name))
    assert back.meta == json.loads(json.dumps(data.meta))
    with pytest.raises(IntegrityError, match=f"expected sha256 {'0' * 64}, found {digest}"):
        Dataset.load(path, expected_sha256="0" * 64)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 1
    path.write_bytes(bytes(raw))
    with pytest.raises(IntegrityError, match=rf"{path}: corrupted"):
        Dataset.load(path)


def test_cli_collect_writes_datasets_and_keeps_them(tmp_path, capsys):
    argv = ["--results", str(tmp_path), "collect", "--expert", "hover-oldest", "--users", "3,4",
            "--expert-steps", "300", "--num-envs", "3"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "3/3 episodes kept (100% within the budget)" in out
    for n in (3, 4):
        (path,) = (tmp_path / "datasets").glob(f"binding-u{n}-s0-300-*.npz")
        assert Dataset.load(path).num_episodes == 3 and Dataset.load(path).meta["policy"] == "hover-oldest"
    assert main(argv) == 0
    assert capsys.readouterr().out.count(": intact, kept") == 2


@pytest.mark.parametrize("argv, message", [
    (["collect", "--users", "0"], "scenario.num_users=0"),
    (["collect", "--users", "a,b"], "--users='a,b': expected comma-separated integers"),
    (["collect", "--expert-steps", "5"], "--expert-steps=5: must be at least one episode"),
    (["collect", "--noise", "-1"], "--noise=-1.0: must be >= 0"),
    (["collect", "--expert", "hover-oldest", "--pretrain-episodes", "3"],
     "hover-oldest.config.pretrain_episodes: unknown field"),
    (["collect", "--expert", "nope"], "algorithm='nope': unknown"),
])
def test_cli_collect_bad_input(argv, message, tmp_path, capsys):
    assert main(["--results", str(tmp_path / "r"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not (tmp_path / "r").exists()


def test_dataset_names_tell_experts_apart(tmp_path):
    """Data from another expert budget or noise is never taken for this one's (same preset, users, steps)."""
    default = expert_spec("binding", (11, 13, 15))
    assert default.full_config()["pretrain_episodes"] == 1920  # the DRL rows' budget
    shorter = expert_spec("binding", (11, 13, 15), config={"pretrain_episodes": 240})
    other_users = expert_spec("binding", (11, 13))
    names = {dataset_path(tmp_path, "binding", spec, 11, noise=noise).name
             for spec, noise in [(default, 0.05), (shorter, 0.05), (default, 0.1), (other_users, 0.05)]}
    assert len(names) == 4 and all(n.startswith("binding-u11-s0-100000-") for n in names)
    explicit = expert_spec("binding", (11, 13, 15), config={"pretrain_episodes": 1920})
    assert dataset_path(tmp_path, "binding", explicit, 11).name in names  # the same model, the same data


def test_a_behaviour_mixture_keeps_every_episode_in_equal_shares_and_lists_them():
    """Three behaviours over 9 episodes of 100 slots under `contested` (flying costs, 90 Mb packets): 3
    episodes each, in order, every one kept (fly-oldest's break the 46.75 kJ budget), and the manifest's
    energy per episode is the episode's summed cost. paced-oldest at 0.9 of the budget spends at most
    0.9 x 46.75 = 42.1 kJ, at 1.0 at most 46.75 kJ."""
    from apdt.datasets import collect_mixture

    scenario = Scenario.preset("contested", num_users=6)
    budget = scenario.energy_budget_j
    names = {"paced-0.9": ("paced-oldest", {"budget_scale": 0.9}), "paced-oldest": ("paced-oldest", {}),
             "fly-oldest": ("fly-oldest", {})}
    behaviours = {n: registry.make(a, c or None, scenario=scenario, seed=0) for n, (a, c) in names.items()}
    data = collect_mixture(behaviours, scenario, 900, seed=0, noise_std=0.0, num_envs=3)
    meta = data.meta
    assert data.num_episodes == 9 and meta["mixture"] == list(names) and meta["mixture_episodes_each"] == 3
    assert meta["episode_policy"] == ["paced-0.9"] * 3 + ["paced-oldest"] * 3 + ["fly-oldest"] * 3
    energy = data.costs.sum(axis=1)
    np.testing.assert_allclose(meta["episode_energy_kj"], energy / 1e3, atol=1e-3)
    assert (energy[:3] <= 0.9 * budget + 0.05).all() and (energy[3:6] <= budget + 0.05).all()  # float32
    assert (energy[6:] > budget).all()  # over the budget, and kept
    assert meta["in_budget_fraction"] == pytest.approx(6 / 9) and meta["kept_fraction"] == 1.0
    assert len(data.prompts) == 1000 and data.prompts[:, 0].max() < 9
    with pytest.raises(ValueError, match="fewer episodes"):
        collect_mixture(behaviours, scenario, 200, seed=0)
