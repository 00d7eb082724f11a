"""The oldest-first reference and the provable lower bound, on populations worked out by hand and
against every service schedule of small random populations with arrivals and departures."""

import itertools

import numpy as np
import pytest

from apdt.env.population import carry_aoi, lower_bound_per_slot, oldest_first_per_slot


def population(counts: list[int], sources: list[list[int]], max_users: int = 3):
    """count (1, T+1) and prev_row (1, T+1, K): sources[t] lists, for slot t + 1's rows, the row each
    user held in slot t (-1 for a newcomer)."""
    count = np.array([counts], np.int64)
    prev_row = np.full((1, len(counts), max_users), -1, np.int32)
    for t, rows in enumerate(sources):
        prev_row[0, t + 1, :len(rows)] = rows
    return count, prev_row


def references(count, prev_row) -> tuple[np.ndarray, np.ndarray]:
    horizon = count.shape[1] - 1
    greedy, bound = np.zeros((1, horizon)), np.zeros((1, horizon))
    oldest_first_per_slot(count, prev_row, greedy)
    lower_bound_per_slot(count, prev_row, bound)
    return greedy[0], bound[0]


def schedule_aoi(count, prev_row, choices) -> np.ndarray:
    """Per-slot mean AoI when slot t serves row choices[t] (always successfully), as the env does it."""
    max_users = prev_row.shape[2]
    aoi, nxt = np.zeros(max_users), np.zeros(max_users)
    aoi[:count[0, 0]] = 1.0
    out = []
    for t, row in enumerate(choices):
        n = count[0, t]
        aoi[:n] += 1.0
        if n:
            aoi[row] = 1.0
        out.append(aoi[:n].mean() if n else 0.0)
        carry_aoi(aoi, count[0, t + 1], prev_row[0, t + 1], nxt)
        aoi[:] = nxt
    return np.array(out)


def test_fixed_population_bound_is_the_round_robin_floor():
    count, prev_row = population([3, 3, 3, 3, 3], [[0, 1, 2]] * 4)
    greedy, bound = references(count, prev_row)
    np.testing.assert_allclose(greedy, [5 / 3, 2, 2, 2])
    np.testing.assert_allclose(bound, [5 / 3, 2, 2, 2])  # tight: round robin reaches it


def test_serving_the_user_about_to_leave_is_worse():
    """A and B start at AoI 1; A leaves after slot 0 and a newcomer joins with the survivors' mean.
    Oldest-first serves A (ties go to the earlier arrival): 1.5, then B = 2 and the newcomer 2 -> 2,
    then 1.5: 5.0 in all. Serving B first leaves B = 1, so the newcomer joins at 1: 1.5 every slot, 4.5.
    The bound by hand: slot 0, natural AoI (2, 2): min(1, 2) + min(2, 2) = 3 over 2 users = 1.5; the
    survivor B has natural 2, so a newcomer starts at >= min(1, 2) = 1; slot 1, (3, 2): 1 + 2 = 3 -> 1.5;
    slot 2, (4, 3): 1.5."""
    count, prev_row = population([2, 2, 2, 2], [[1, -1], [0, 1], [0, 1]])
    greedy, bound = references(count, prev_row)
    np.testing.assert_allclose(greedy, [1.5, 2.0, 1.5])
    np.testing.assert_allclose(schedule_aoi(count, prev_row, [0, 0, 1]), greedy)  # greedy's own schedule
    better = schedule_aoi(count, prev_row, [1, 0, 1])
    np.testing.assert_allclose(better, [1.5, 1.5, 1.5])
    assert better.sum() < greedy.sum()  # so oldest-first is not a bound ...
    np.testing.assert_allclose(bound, [1.5, 1.5, 1.5])  # ... and the bound is, here tightly


@pytest.mark.parametrize("seed", range(25))
def test_bound_holds_for_every_schedule_of_small_populations(seed):
    rng = np.random.default_rng(seed)
    horizon, max_users = 5, 3
    counts, sources = [int(rng.integers(1, max_users + 1))], []
    for _ in range(horizon):
        stay = [k for k in range(counts[-1]) if rng.random() < 0.7]
        arrive = int(rng.integers(0, max_users - len(stay) + 1))
        sources.append(stay + [-1] * arrive)
        counts.append(len(stay) + arrive)
    count, prev_row = population(counts, sources, max_users)
    _, bound = references(count, prev_row)
    best = np.full(horizon, np.inf)
    for choices in itertools.product(*[range(max(n, 1)) for n in counts[:horizon]]):
        per_slot = schedule_aoi(count, prev_row, choices)
        assert np.all(bound <= per_slot + 1e-12), (counts, sources, choices)
        best = np.minimum(best, per_slot)
    assert np.all(bound <= best + 1e-12)
