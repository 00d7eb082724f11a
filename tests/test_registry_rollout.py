"""The algorithm interface, the shared rollout, the metrics and checkpoints."""

import json

import numpy as np
import pytest

from apdt import registry
from apdt.checkpoint import IntegrityError, load_arrays, save_arrays
from apdt.env.physics import physics_vector, serves
from apdt.metrics import convergence_episode, episode_metrics, final_aoi, run_summary
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from baselines.heuristics import shortest_serving_flight


def test_registry_lists_the_heuristics_and_refuses_unknowns():
    assert {"hover-oldest", "fly-oldest", "random"} <= set(registry.names())
    with pytest.raises(ValueError, match=r"algorithm='nope': unknown"):
        registry.make("nope", scenario=Scenario.preset("paper"))
    with pytest.raises(ValueError, match=r"fly-oldest.config.speed: unknown field"):
        registry.make("fly-oldest", {"speed": 3}, scenario=Scenario.preset("paper"))
    algo = registry.make("fly-oldest", {"step_m": 0.5}, scenario=Scenario.preset("paper"))
    assert algo.config.step_m == 0.5


def test_register_refuses_a_name_taken_by_another_class():
    registry.register("random", "baselines.heuristics:RandomPolicy")  # the same target again: a no-op
    with pytest.raises(ValueError, match=r"algorithm 'random': already registered as "
                                         r"'baselines.heuristics:RandomPolicy'"):
        registry.register("random", "baselines.heuristics:HoverOldest")
    assert registry.algorithm_class("random").name == "random"


def test_episode_metrics_by_hand():
    # three slots (rows) of two envs (columns), passed as (env, slot)
    mean_aoi = np.array([[1.0, 2.0], [2.0, 2.0], [3.0, 5.0]])
    energy = np.array([[400.0, 535.0], [400.0, 535.0], [400.0, 535.0]])
    served = np.array([[1, 0], [0, 0], [1, 1]])
    users = np.array([[2, 0], [2, 3], [0, 3]])
    bound = np.array([[1.0, 0.0], [1.5, 2.0], [0.0, 2.0]])
    target = np.array([[0, -1], [0, 2], [-1, 2]])
    oldest = np.array([[1, 0], [0, 1], [0, 1]])
    a, b = episode_metrics(mean_aoi.T, energy.T, served.T, users.T, bound.T, budget_j=1500.0,
                           target=target.T, target_oldest=oldest.T, lower_bound_aoi=bound.T)
    assert a["aoi"] == pytest.approx(2.0) and b["aoi"] == pytest.approx(3.0)
    assert a["energy_kj"] == pytest.approx(1.2) and b["energy_kj"] == pytest.approx(1.605)
    assert (a["violation"], b["violation"]) == (0.0, 1.0)
    assert b["energy_excess_kj"] == pytest.approx(0.105) and a["energy_excess_kj"] == 0.0
    assert a["served_fraction"] == pytest.approx(2 / 2)  # env a had users in 2 slots, served both
    assert b["served_fraction"] == pytest.approx(1 / 2)
    assert a["oldest_first_aoi"] == pytest.approx(2.5 / 3) and b["num_users_mean"] == pytest.approx(2.0)
    # a: the oldest chosen in 1 of its 2 occupied slots; slot 1 re-chose user 0, served in slot 0
    assert (a["oldest_choice_fraction"], a["repeat_choice_fraction"]) == (0.5, 1.0)
    # b: slot 2 chose user 2 again, but slot 1 had not served it (a retry, not a repeat)
    assert (b["oldest_choice_fraction"], b["repeat_choice_fraction"]) == (1.0, 0.0)


def test_convergence_episode_and_final_window():
    aoi = np.array([10.0] * 20 + [5.0] * 80)
    assert final_aoi(aoi) == 5.0  # mean of the last 10 episodes
    # trailing 10-episode means reach 5 +- 5 % only once the window holds no 10: window ending at 29
    assert convergence_episode(aoi) == 29
    assert convergence_episode(np.full(30, 7.0)) == 0
    # convergence is read on aoi / lower bound: a lower bound of 2.5 throughout gives the same episode,
    # and the run improves: its first 10 episodes (4.0) against its last (2.0), 4 / 2 - 1 = 1
    summary = run_summary(aoi, np.r_[np.ones(90), np.zeros(10)], np.full(100, 2.5))
    assert {k: summary[k] for k in ("final_aoi", "final_violation_rate", "convergence_episode")} == {
        "final_aoi": 5.0, "final_violation_rate": 0.0, "convergence_episode": 29.0}
    assert summary["improved"] == 1.0 and summary["improvement"] == pytest.approx(1.0)


def test_convergence_sees_learning_not_noise():
    """i.i.d. noise around a constant settles within the first 10 % of the run; a run that improves
    for half its episodes and then stays flat (with the same noise) settles near the half."""
    for seed in range(5):
        noise = np.random.default_rng(seed).normal(0.0, 0.15, 200)
        assert convergence_episode(1.4 + noise) <= 20, seed
        improving = np.r_[np.linspace(3.0, 1.4, 100), np.full(100, 1.4)] + noise
        assert 80 <= convergence_episode(improving) <= 110, (seed, convergence_episode(improving))


@pytest.mark.parametrize("density", [15.0, 20.0, 25.0])
def test_hover_oldest_settles_at_once(density):
    """Stationary and at the floor under `binding`: its ratio to the lower bound settles at episode 0,
    although its AoI varies with the users of each episode."""
    scenario = Scenario.preset("binding", density=density)
    rows = run_episodes(scenario, registry.make("hover-oldest", scenario=scenario), 40, seed=0, num_envs=8)
    aoi = np.array([r["aoi"] for r in rows])
    assert aoi.std() / aoi.mean() > 0.02  # the population's noise is there ...
    summary = run_summary(aoi, np.array([r["violation"] for r in rows]),
                          np.array([r["oldest_first_aoi"] for r in rows]))
    assert summary["convergence_episode"] == 0  # ... and the ratio sees through it


def test_hover_oldest_is_round_robin_at_the_floor_under_paper_physics():
    scenario = Scenario.preset("paper")
    rows = run_episodes(scenario, registry.make("hover-oldest", scenario=scenario), 8, seed=3,
                        num_envs=8)
    for row in rows:
        assert row["aoi"] == pytest.approx(row["oldest_first_aoi"])
        assert row["energy_kj"] == pytest.approx(40.0) and row["served_fraction"] == 1.0
        assert row["oldest_choice_fraction"] == 1.0 and row["repeat_choice_fraction"] == 0.0


def test_every_policy_meets_the_same_users():
    scenario = Scenario.preset("binding")
    runs = {name: run_episodes(scenario, registry.make(name, scenario=scenario, seed=1), 6, seed=5,
                               num_envs=3)
            for name in ("hover-oldest", "fly-oldest", "random")}
    for name, rows in runs.items():
        assert [r["env_seed"] for r in rows] == [r["env_seed"] for r in runs["random"]], name
        assert [r["oldest_first_aoi"] for r in rows] == [r["oldest_first_aoi"] for r in runs["random"]]
    # the batch size does not change which users episode j meets
    one_by_one = run_episodes(scenario, registry.make("hover-oldest", scenario=scenario), 6, seed=5)
    assert [r["aoi"] for r in one_by_one] == [r["aoi"] for r in runs["hover-oldest"]]


def test_fly_oldest_flies_the_shortest_distance_that_serves():
    # a steep channel where flying closer can win back the hover time it costs (rarely so: under
    # `paper` and `contested` physics a user out of hover reach is never served within the slot)
    phys = physics_vector(Scenario.preset("paper", channel="alhourani_highrise", packet_bits=60e6))
    hover_reach = max(r for r in np.arange(0, 400, 0.1) if serves(r, 0.0, phys))
    gap = hover_reach + 1.0  # out of reach from where the UAV hovers
    uav, target = np.array([[0.0, 0.0]]), np.array([[gap, 0.0]])
    (d,) = shortest_serving_flight(uav, target, phys, 1.0)
    assert 0 < d < 90 and serves(gap - d, d, phys) and not serves(gap - d + 1.0, d - 1.0, phys)
    (far,) = shortest_serving_flight(uav, np.array([[1000.0, 0.0]]), phys, 1.0)
    assert far == 90.0  # nothing serves it this slot: fly the most allowed toward it


def test_checkpoint_round_trip_and_refusals(tmp_path):
    scenario = Scenario.preset("paper")
    algo = registry.make("random", scenario=scenario, seed=4)
    obs = {"uav": np.zeros((2, 2))}
    algo.act(obs)
    path = tmp_path / "ckpt" / "random.npz"
    algo.save(path)
    expected = algo.act(obs)
    restored = registry.make("random", scenario=scenario, seed=99)
    restored.load(path)
    np.testing.assert_array_equal(restored.act(obs), expected)
    with pytest.raises(ValueError, match="checkpoint of 'random', not 'hover-oldest'"):
        registry.make("hover-oldest", scenario=scenario).load(path)

    digest = save_arrays(tmp_path / "a.npz", {"w": np.arange(5.0)}, {"note": "x"})
    recorded = json.loads((tmp_path / "a.npz.json").read_text())["sha256"]
    assert digest == recorded
    raw = bytearray((tmp_path / "a.npz").read_bytes())
    raw[-30] ^= 0xFF
    (tmp_path / "a.npz").write_bytes(bytes(raw))
    with pytest.raises(IntegrityError, match=rf"a.npz: corrupted, expected sha256 {digest}, found "):
        load_arrays(tmp_path / "a.npz")
    with pytest.raises(IntegrityError, match="missing"):
        load_arrays(tmp_path / "absent.npz")
    assert not list(tmp_path.glob("**/*.tmp"))
