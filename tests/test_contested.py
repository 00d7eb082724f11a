"""docs/protocol.md §3.5: `contested` is calibrated so that the trajectory matters (held at a seed not used to
calibrate it), while under `paper` physics hovering already reaches the floor."""

import numpy as np
import pytest

from apdt import registry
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
