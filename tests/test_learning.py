"""Evidence at small scale (issue 3): on fixed 13 users under `binding`, after a short pre-training
there, each learner's final AoI (last 20 online episodes, learning on) is at least 30 % below `random`
on the same users, and at least 90 % of those episodes stay within the budget."""

import numpy as np
import pytest

from apdt import registry
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario

SCENARIO = Scenario.preset("binding", num_users=13)
SHORT = {"td3-lag": {"pretrain_episodes": 160}, "sac-lag": {"pretrain_episodes": 160},
         "ipo": {"pretrain_episodes": 640}}


@pytest.mark.parametrize("name", sorted(SHORT))
def test_learner_beats_random_by_30_percent_within_budget(name):
    algo = registry.make(name, SHORT[name], scenario=SCENARIO, seed=0)
    algo.pretrain(PretrainSetup((SCENARIO,), seed=0, log=lambda _: None))
    online = run_episodes(SCENARIO, algo, 20, seed=1)
    baseline = run_episodes(SCENARIO, registry.make("random", scenario=SCENARIO, seed=1), 20, seed=1)
    aoi = np.mean([r["aoi"] for r in online])
    random_aoi = np.mean([r["aoi"] for r in baseline])
    assert aoi <= 0.7 * random_aoi, (aoi, random_aoi)
    assert np.mean([r["violation"] for r in online]) <= 0.1
    assert all(np.isfinite(r["lambda"]) for r in online)
