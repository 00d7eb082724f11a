import numpy as np
import pytest

from apdt.scenario import Scenario


@pytest.fixture
def static_three() -> Scenario:
    """Three users who never move: AoI arithmetic can be worked out by hand."""
    return Scenario.preset("paper", num_users=3, mobility="static", horizon=4)


def random_actions(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=shape)
