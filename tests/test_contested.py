"""docs/protocol.md §3.5: `contested` is calibrated so that the trajectory matters (held at a seed not used to
calibrate it), while under `paper` physics hovering already reaches the floor."""

import numpy as np
import pytest

from apdt import registry
from apdt.env import BatchedUavAoi
from apdt.rollout import run_episodes
from apdt.scenario import Scenario


def _mean(scenario: Scenario, policy: str, seed: int) -> dict[str, float]:
    rows = run_episodes(scenario, registry.make(policy, scenario=scenario, seed=seed), 30, seed=seed,
                        num_envs=30)
    return {k: float(np.mean([r[k] for r in rows])) for k in ("aoi", "energy_kj", "oldest_first_aoi")}


@pytest.mark.parametrize("seed", [7, 2027])
def test_contested_satisfies_i_ii_iii(seed):
    scenario = Scenario.preset("contested")
    hover, fly = _mean(scenario, "hover-oldest", seed), _mean(scenario, "fly-oldest", seed)
    assert hover["aoi"] >= 1.15 * hover["oldest_first_aoi"]            # (i)
    assert fly["aoi"] < hover["aoi"]                                   # (ii)
    assert fly["energy_kj"] * 1e3 > Scenario.preset("binding").energy_budget_j  # (iii)


def test_paper_budget_is_never_binding():
    # docs/protocol.md §3.4: even the most energy-hungry behaviour (d_max every slot) costs 53.5 kJ < 90 kJ
    scenario = Scenario.preset("paper")

    class FullThrottle(registry.Algorithm):
        name = "full-throttle"

        def act(self, obs):
            return np.tile([1.0, 0.3, 0.0], (obs["uav"].shape[0], 1))

    rows = run_episodes(scenario, FullThrottle(registry.NoConfig(), scenario, 0), 4, seed=0, num_envs=4)
    assert all(r["energy_kj"] == pytest.approx(53.5) and r["violation"] == 0.0 for r in rows)


@pytest.mark.parametrize("preset", ["paper", "binding", "contested"])
def test_paced_oldest_meets_the_budget_at_every_density(preset):
    for density in (15.0, 20.0, 25.0):
        scenario = Scenario.preset(preset, density=density)
        rows = run_episodes(scenario, registry.make("paced-oldest", scenario=scenario), 16, seed=7,
                            num_envs=16)
        assert np.mean([r["violation"] for r in rows]) <= 0.1, (preset, density)
        assert max(r["energy_kj"] for r in rows) * 1e3 <= scenario.energy_budget_j, (preset, density)


def test_paced_oldest_flies_within_its_allowance_and_beats_hovering_under_contested():
    """`binding`'s budget over 100 slots of hovering leaves (46 750 - 40 000) / 100 = 67.5 J a slot,
    which pays for 67.5 x 20 / (110 - 80) = 45 m of flight: the first slot flies at most 45 m, as far as
    fly-oldest would if that is less. Under `contested` that is worth >= 25 % lower AoI than hovering."""
    scenario = Scenario.preset("contested")
    paced, fly = (registry.make(name, scenario=scenario) for name in ("paced-oldest", "fly-oldest"))
    obs = BatchedUavAoi(scenario, 8, seed=3).reset()
    paced.begin_episode(obs)
    distance = lambda a: scenario.d_max_m * (a[:, 0] + 1) / 2  # noqa: E731
    np.testing.assert_allclose(distance(paced.act(obs)), np.minimum(distance(fly.act(obs)), 45.0),
                               rtol=1e-6)
    hover = _mean(scenario, "hover-oldest", 7)["aoi"]
    assert _mean(scenario, "paced-oldest", 7)["aoi"] <= 0.75 * hover
