"""The population's random stream: right distributions, reproducible, independent per seed."""

import math

import numpy as np
import pytest
from numba import njit
from scipy import stats

from apdt.env import rng


@njit
def _draw(kind, seed, n, mean):
    state = np.empty(4, np.uint64)
    rng.seed_state(seed, state)
    out = np.empty(n)
    for i in range(n):
        if kind == 0:
            out[i] = rng.uniform(state)
        elif kind == 1:
            out[i] = rng.normal(state)
        else:
            out[i] = rng.poisson(state, mean)
    return out


def test_uniform_is_uniform_on_unit_interval():
    u = _draw(0, 1, 200_000, 0.0)
    assert u.min() >= 0.0 and u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > 1e-3


def test_ziggurat_normals_match_the_normal_law_tails_included():
    z = _draw(1, 2, 400_000, 0.0)
    assert abs(z.mean()) < 0.01 and z.var() == pytest.approx(1.0, abs=0.01)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    # beyond the base layer edge r = 3.4426 the tail sampler runs: P(|Z| > r) = 5.76e-4
    tail = np.mean(np.abs(z) > 3.442619855899)
    assert tail == pytest.approx(2 * stats.norm.sf(3.442619855899), rel=0.2)


@pytest.mark.parametrize("mean", [0.5, 25.0, 150.0])
def test_poisson_mean_and_variance(mean):
    k = _draw(2, 3, 100_000, mean)
    assert np.all(k == np.round(k)) and k.min() >= 0
    se = math.sqrt(mean / len(k))
    assert abs(k.mean() - mean) < 5 * se
    assert k.var() == pytest.approx(mean, rel=0.03)


def test_same_seed_same_stream_other_seed_other_stream():
    np.testing.assert_array_equal(_draw(1, 7, 1000, 0.0), _draw(1, 7, 1000, 0.0))
    a, b = _draw(0, 7, 10_000, 0.0), _draw(0, 8, 10_000, 0.0)
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05 and not np.array_equal(a, b)
