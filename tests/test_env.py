"""The simulator against hand-worked slots, its seeding contract, and gymnasium's conventions."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from apdt.env import ENV_ID, INFO_KEYS, BatchedUavAoi, UavAoiEnv
from apdt.env.actions import encode_action
from apdt.scenario import Scenario
from tests.conftest import random_actions


def hover_and_pick(row: int, k: int) -> np.ndarray:
    """d = 0 (hover the whole slot), angle 0, user `row` of `k` at its bin centre."""
    return encode_action(np.zeros(1), np.zeros(1), np.array([row]), np.array([k]), 90.0)


def test_round_robin_by_hand(static_three):
    env = BatchedUavAoi(static_three, num_envs=1, seed=3)
    obs = env.reset()
    np.testing.assert_array_equal(obs["users"][0, :3, 2], [1, 1, 1])  # initial AoI is 1
    expected_aoi = [[1, 2, 2], [2, 1, 3], [3, 2, 1], [1, 3, 2]]
    for t, row in enumerate([0, 1, 2, 0]):
        obs, reward, cost, truncated, info = env.step(hover_and_pick(row, 3))
        assert info["served"][0] and info["target"][0] == row  # static users keep ids 0, 1, 2
        np.testing.assert_array_equal(obs["users"][0, :3, 2], expected_aoi[t])
        assert reward[0] == pytest.approx(-np.mean(expected_aoi[t]))  # r = -mean AoI after the update
        assert cost[0] == info["energy_j"][0] == pytest.approx(400.0)  # 80 W x 5 s
        assert info["hover_s"][0] == 5.0 and info["flight_s"][0] == 0.0
        assert info["required_bps"][0] == pytest.approx(30e6 / 5.0)
        assert truncated[0] == (t == 3)
    # oldest-first relaxation on the same users: 5/3, then 2, 2, 2
    np.testing.assert_allclose(env.population.oldest_first[0], [5 / 3, 2, 2, 2])
    assert info["energy_used_j"][0] == pytest.approx(1600.0)
    assert info["energy_left_j"][0] == pytest.approx(static_three.energy_budget_j - 1600.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(hover_and_pick(0, 3))


def test_full_flight_never_serves_and_clipping_refunds_nothing(static_three):
    env = BatchedUavAoi(static_three, num_envs=1, seed=0)
    env.reset()
    full_east = np.array([[1.0, -1.0, 0.0]])  # d = 90 m at angle 0
    _, reward, _, _, info = env.step(full_east)
    np.testing.assert_allclose(env.uav[0], [190.0, 100.0])
    # hover 0.5 s needs 60 Mb/s over 1 MHz: nobody can be served
    assert not info["served"][0] and info["required_bps"][0] == pytest.approx(60e6)
    assert reward[0] == pytest.approx(-2.0)
    _, _, cost, _, info = env.step(full_east * np.array([[5.0, 1.0, 1.0]]))  # out of range: clipped
    np.testing.assert_allclose(env.uav[0], [250.0, 100.0])  # stopped by the border after 60 m ...
    assert info["flight_s"][0] == pytest.approx(4.5)        # ... but the commanded 90 m are paid
    assert cost[0] == pytest.approx(110 * 4.5 + 80 * 0.5)


def test_new_users_start_at_the_survivors_mean_aoi():
    scenario = Scenario.preset("paper", density=25)
    env = BatchedUavAoi(scenario, num_envs=8, seed=11)
    obs = env.reset()
    rng = np.random.default_rng(0)
    seen_arrival = seen_survivor = 0
    for t in range(scenario.horizon):
        before = obs["users"][:, :, 2].copy()
        after_update = before + 1.0
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, (8, 3)))
        for e in range(8):
            served = info["served"][e]
            n_now = env.population.count[e, t]
            row_served = np.nonzero(env.population.uid[e, t, :n_now] == info["target"][e])[0]
            if served:
                after_update[e, row_served] = 1.0
            prev = env.population.prev_row[e, t + 1, :env.population.count[e, t + 1]]
            new_aoi = obs["users"][e, :len(prev), 2]
            survivors = prev >= 0
            np.testing.assert_array_equal(new_aoi[survivors], after_update[e, prev[survivors]])
            if (~survivors).any():
                expected = new_aoi[survivors].mean() if survivors.any() else 1.0
                np.testing.assert_allclose(new_aoi[~survivors], expected)
                seen_arrival += 1
            seen_survivor += survivors.sum()
            assert not obs["users"][e, len(prev):].any() and not obs["mask"][e, len(prev):].any()
    assert seen_arrival > 50 and seen_survivor > 1000  # the checks above did run


def _episode(env, actions):
    obs = env.reset()
    out = [obs]
    for a in actions:
        out.append(env.step(a))
    return out


def _assert_same(a, b):
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, tuple | list):
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    else:
        np.testing.assert_array_equal(a, b)


def test_same_seed_same_episode_bit_for_bit():
    scenario = Scenario.preset("contested")
    actions = random_actions(1, (scenario.horizon, 4, 3))
    first = _episode(BatchedUavAoi(scenario, 4, seed=42), actions)
    second = _episode(BatchedUavAoi(scenario, 4, seed=42), actions)
    _assert_same(first, second)
    other = BatchedUavAoi(scenario, 4, seed=43)
    other.reset()
    assert not np.array_equal(other.population.pos, BatchedUavAoi(scenario, 4, seed=42).population.pos)


def test_common_random_numbers_users_ignore_the_actions():
    scenario = Scenario.preset("paper", density=20)
    a, b = BatchedUavAoi(scenario, 3, seed=7), BatchedUavAoi(scenario, 3, seed=7)
    _episode(a, random_actions(1, (scenario.horizon, 3, 3)))
    _episode(b, random_actions(2, (scenario.horizon, 3, 3)))
    for field in ("pos", "count", "uid", "prev_row", "arrivals", "departures", "oldest_first", "lower_bound"):
        np.testing.assert_array_equal(getattr(a.population, field), getattr(b.population, field))
    assert not np.array_equal(a.aoi, b.aoi)  # ... while what the UAV did differs


@pytest.mark.parametrize("preset", ["paper", "contested"])
def test_batched_equals_single_env_exactly_over_two_resets(preset):
    scenario = Scenario.preset(preset, density=22)
    num_envs, seed = 5, 100
    batched = BatchedUavAoi(scenario, num_envs, seed=seed)
    singles = [UavAoiEnv(scenario, seed=seed + i) for i in range(num_envs)]
    second_round = [UavAoiEnv(scenario, seed=seed + num_envs + i) for i in range(num_envs)]
    for envs in (singles, second_round):
        actions = random_actions(len(envs), (scenario.horizon, num_envs, 3)) * 1.3  # some clipped
        obs = batched.reset()
        for i, env in enumerate(envs):
            single_obs, info = env.reset()
            assert info["seed"] == batched.episode_seeds[i]
            _assert_same({k: v[i] for k, v in obs.items()}, single_obs)
        for a in actions:
            obs, reward, cost, truncated, info = batched.step(a)
            for i, env in enumerate(envs):
                s_obs, s_reward, terminated, s_truncated, s_info = env.step(a[i])
                _assert_same({k: v[i] for k, v in obs.items()}, s_obs)
                assert s_reward == reward[i] and s_info["cost"] == cost[i]
                assert s_truncated == truncated[i] and terminated is False
                for key in INFO_KEYS:
                    assert s_info[key] == info[key][i], key


def test_single_env_resets_continue_the_seed_sequence():
    scenario = Scenario.preset("paper")
    env = UavAoiEnv(scenario, seed=9)
    seeds = [env.reset()[1]["seed"] for _ in range(3)]
    assert seeds == [9, 10, 11]
    assert env.reset(seed=4)[1]["seed"] == 4 and env.reset()[1]["seed"] == 5


@pytest.mark.parametrize("density", [15, 20, 25])
def test_mean_occupancy_is_rho(density):
    scenario = Scenario.preset("paper", density=density)
    env = BatchedUavAoi(scenario, num_envs=1000, seed=2026)
    env.reset()
    occupancy = env.population.count[:, : scenario.horizon].mean()
    assert occupancy == pytest.approx(density, rel=0.05)
    # K_max = 40 is rarely reached even at rho = 25 (a Poisson(25) start above 40 has p ~ 0.2 %)
    joined = env.population.arrivals.sum() + env.population.count[:, 0].sum()
    assert env.population.dropped.sum() < 0.005 * joined


def test_fixed_population_stays_fixed():
    scenario = Scenario.preset("paper", num_users=13)
    env = BatchedUavAoi(scenario, num_envs=4, seed=0)
    env.reset()
    assert (env.population.count == 13).all()
    assert (np.abs(env.population.pos) <= scenario.half_width_m).all()  # reflected at the border
    assert env.population.arrivals.sum() == env.population.departures.sum() == 0


def test_gymnasium_checker_and_registration():
    env = gymnasium.make(ENV_ID, preset="binding", density=18)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    _, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert set(INFO_KEYS) <= set(info) and terminated is False and truncated is False
    assert env.unwrapped.scenario.energy_budget_j == 46_750 and env.unwrapped.scenario.density == 18


def test_step_rejects_bad_actions(static_three):
    env = BatchedUavAoi(static_three, num_envs=2, seed=0)
    env.reset()
    with pytest.raises(ValueError, match="actions: expected shape"):
        env.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="actions: must be finite"):
        env.step(np.array([[0.0, np.nan, 0.0], [0.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        BatchedUavAoi(static_three, num_envs=0)
