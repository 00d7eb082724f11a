"""The user population: Gauss-Markov mobility, arrivals and departures, the oldest-first reference and a
provable AoI lower bound.

The population never depends on the UAV's actions, so a whole episode of it is generated at reset
from its own random stream. Every policy run with the same seed therefore meets the same users
(common random numbers), and a slot of the simulator only has to look the population up.

Rows are kept in arrival order: row k at slot t is the k-th present user by arrival id, and
`prev_row[e, t, k]` says which row that user held at slot t-1 (-1 for a new arrival).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from apdt.env.physics import GM_AH, GM_AS, GM_MEAN, GM_SH, GM_SS, HALF, SLOT, SPREAD, physics_vector
from apdt.env.rng import GOLDEN_GAMMA, below, mix64, normal, poisson, seed_state, uniform_between
from apdt.scenario import Scenario

#: Stream id of the population process inside an episode seed (see `stream_seeds`).
POPULATION_STREAM = 0x9E3779B9


def stream_seeds(episode_seeds: np.ndarray, stream: int) -> np.ndarray:
    """64-bit seeds for one random stream of each episode (splitmix64 of seed and stream id)."""
    return mix64(np.asarray(episode_seeds, dtype=np.uint64) * GOLDEN_GAMMA + np.uint64(stream))


@dataclass
class PopulationBuffers:
    """Preallocated arrays of one generated episode per env (reused across resets)."""

    pos: np.ndarray         # (E, T+1, K, 2) user positions in m, zero rows after `count`
    count: np.ndarray       # (E, T+1) present users K(t)
    uid: np.ndarray         # (E, T+1, K) arrival id, -1 for empty rows
    prev_row: np.ndarray    # (E, T+1, K) row of the same user at t-1, -1 for arrivals
    arrivals: np.ndarray    # (E, T+1) users that joined at the end of slot t-1
    departures: np.ndarray  # (E, T+1) users that left at the end of slot t-1
    dropped: np.ndarray     # (E, T+1) arrivals refused because K_max users were present
    oldest_first: np.ndarray  # (E, T) mean AoI when the oldest user is served every slot (a reference)
    lower_bound: np.ndarray   # (E, T) a provable lower bound on any policy's mean AoI, per slot

    @classmethod
    def allocate(cls, num_envs: int, horizon: int, max_users: int) -> PopulationBuffers:
        e, t, k = num_envs, horizon + 1, max_users
        return cls(np.zeros((e, t, k, 2)), np.zeros((e, t), np.int64),
                   np.full((e, t, k), -1, np.int32), np.full((e, t, k), -1, np.int32),
                   np.zeros((e, t), np.int64), np.zeros((e, t), np.int64),
                   np.zeros((e, t), np.int64), np.zeros((e, horizon)), np.zeros((e, horizon)))


@njit(cache=True)
def _generate(seeds, phys, horizon, fixed_users, density, arrival_rate, static,
              pos, count, uid, prev_row, arrivals, departures, dropped):
    max_users = pos.shape[2]
    half = phys[HALF]
    slot = phys[SLOT]
    a_s, a_h = phys[GM_AS], phys[GM_AH]
    mean_speed, spread = phys[GM_MEAN], phys[SPREAD]
    noise_s = math.sqrt(1.0 - a_s * a_s) * phys[GM_SS]
    noise_h = math.sqrt(1.0 - a_h * a_h) * phys[GM_SH]
    dynamic = fixed_users < 0
    x = np.empty(max_users)
    y = np.empty(max_users)
    speed = np.empty(max_users)
    heading = np.empty(max_users)
    mean_heading = np.empty(max_users)
    ids = np.empty(max_users, np.int32)
    came_from = np.empty(max_users, np.int32)
    state = np.empty(4, np.uint64)
    for e in range(seeds.shape[0]):
        seed_state(seeds[e], state)
        n = poisson(state, density) if dynamic else fixed_users
        dropped[e, :] = 0
        arrivals[e, :] = 0
        departures[e, :] = 0
        dropped[e, 0] = max(0, n - max_users)
        n = min(n, max_users)
        for k in range(n):
            x[k] = uniform_between(state, -half, half)
            y[k] = uniform_between(state, -half, half)
            mean_heading[k] = uniform_between(state, 0.0, 2.0 * math.pi)
            heading[k] = mean_heading[k]
            speed[k] = mean_speed
            ids[k] = k
            came_from[k] = -1
        next_id = n
        for t in range(horizon + 1):
            if t > 0:
                kept = 0
                for k in range(n):
                    nx, ny = x[k], y[k]
                    if not static:
                        speed[k] = max(0.0, a_s * speed[k] + (1.0 - a_s) * mean_speed
                                       + noise_s * normal(state))
                        heading[k] = (a_h * heading[k] + (1.0 - a_h) * mean_heading[k]
                                      + noise_h * normal(state))
                        nx += slot * speed[k] * math.cos(heading[k])
                        ny += slot * speed[k] * math.sin(heading[k])
                    if dynamic:
                        if abs(nx) > half or abs(ny) > half:
                            departures[e, t] += 1
                            continue
                    else:
                        if abs(nx) > half:
                            nx = math.copysign(2.0 * half, nx) - nx
                            heading[k] = math.pi - heading[k]
                            mean_heading[k] = math.pi - mean_heading[k]
                        if abs(ny) > half:
                            ny = math.copysign(2.0 * half, ny) - ny
                            heading[k] = -heading[k]
                            mean_heading[k] = -mean_heading[k]
                    x[kept], y[kept] = nx, ny
                    speed[kept], heading[kept] = speed[k], heading[k]
                    mean_heading[kept], ids[kept] = mean_heading[k], ids[k]
                    came_from[kept] = k
                    kept += 1
                n = kept
                if dynamic:
                    for _ in range(poisson(state, arrival_rate)):
                        side = below(state, 4)
                        along = uniform_between(state, -half, half)
                        turn = uniform_between(state, -spread, spread)
                        if n >= max_users:
                            dropped[e, t] += 1
                            continue
                        if side == 0:
                            x[n], y[n], inward = -half, along, 0.0
                        elif side == 1:
                            x[n], y[n], inward = half, along, math.pi
                        elif side == 2:
                            x[n], y[n], inward = along, -half, 0.5 * math.pi
                        else:
                            x[n], y[n], inward = along, half, -0.5 * math.pi
                        mean_heading[n] = inward + turn
                        heading[n] = mean_heading[n]
                        speed[n] = mean_speed
                        ids[n] = next_id
                        came_from[n] = -1
                        next_id += 1
                        arrivals[e, t] += 1
                        n += 1
            count[e, t] = n
            for k in range(max_users):
                if k < n:
                    pos[e, t, k, 0], pos[e, t, k, 1] = x[k], y[k]
                    uid[e, t, k], prev_row[e, t, k] = ids[k], came_from[k]
                else:
                    pos[e, t, k, 0], pos[e, t, k, 1] = 0.0, 0.0
                    uid[e, t, k], prev_row[e, t, k] = -1, -1


@njit(cache=True)
def carry_aoi(aoi_now, n_next, prev_row_next, out):
    """AoI of the next slot's rows: survivors keep theirs, arrivals get the survivors' mean (1 if none)."""
    total, kept = 0.0, 0
    for k in range(n_next):
        if prev_row_next[k] >= 0:
            total += aoi_now[prev_row_next[k]]
            kept += 1
    newcomer = total / kept if kept > 0 else 1.0
    for k in range(out.shape[0]):
        if k < n_next:
            out[k] = aoi_now[prev_row_next[k]] if prev_row_next[k] >= 0 else newcomer
        else:
            out[k] = 0.0


@njit(cache=True)
def oldest_first_per_slot(count, prev_row, out):
    """Mean AoI when every slot the oldest present user is served, always, at no energy: the floor for a
    fixed population (round robin), a reference but not a bound when users leave (serving a user who is
    about to leave can be worse than serving another; `lower_bound_per_slot` is one)."""
    horizon = out.shape[1]
    max_users = prev_row.shape[2]
    aoi = np.empty(max_users)
    nxt = np.empty(max_users)
    for e in range(count.shape[0]):
        n = count[e, 0]
        for k in range(max_users):
            aoi[k] = 1.0 if k < n else 0.0
        for t in range(horizon):
            n = count[e, t]
            if n == 0:
                out[e, t] = 0.0
            else:
                oldest = 0
                for k in range(n):
                    if aoi[k] > aoi[oldest]:
                        oldest = k
                total = 0.0
                for k in range(n):
                    aoi[k] = 1.0 if k == oldest else aoi[k] + 1.0
                    total += aoi[k]
                out[e, t] = total / n
            carry_aoi(aoi, count[e, t + 1], prev_row[e, t + 1], nxt)
            aoi[:] = nxt


@njit(cache=True)
def _distinct_service_sum(natural, rows, count, order):
    """min over distinct positive integers v_u of sum_u min(v_u, n_u) for the users in `rows[:count]`
    with natural AoI bounds n_u = natural[row]: the largest n takes v = 1, the next v = 2, and so on
    (pairing small values with large bounds is optimal because min is supermodular)."""
    for k in range(count):
        order[k] = natural[rows[k]]
    order[:count].sort()  # ascending, in place: the largest n is order[count - 1]
    total = 0.0
    for j in range(count):
        total += min(j + 1.0, order[count - 1 - j])
    return total


@njit(cache=True)
def lower_bound_per_slot(count, prev_row, out):
    """A lower bound on the mean AoI of any policy, per slot, for these users (docs/model.md).

    After slot t each present user's AoI is either its natural AoI (never served since it arrived:
    its AoI on arrival plus the slots since) or t - s + 1 for the slot s it was last served in, and
    distinct users were served in distinct slots. So the slot's sum is at least the least sum of
    min(v_u, n_u) over distinct positive integers v_u, with n_u a lower bound on u's natural AoI
    (`_distinct_service_sum`). Initial users start at 1; a newcomer starts at the survivors' mean,
    which is at least that least sum over the survivors divided by their number (1 if none)."""
    horizon = out.shape[1]
    max_users = prev_row.shape[2]
    natural = np.empty(max_users)
    nxt = np.empty(max_users)
    rows = np.arange(max_users)
    survivors = np.empty(max_users, np.int64)
    scratch = np.empty(max_users)
    for e in range(count.shape[0]):
        for k in range(max_users):
            natural[k] = 1.0 if k < count[e, 0] else 0.0
        for t in range(horizon):
            n = count[e, t]
            for k in range(n):
                natural[k] += 1.0
            out[e, t] = _distinct_service_sum(natural, rows, n, scratch) / n if n > 0 else 0.0
            n_next, kept = count[e, t + 1], 0
            for k in range(n_next):
                if prev_row[e, t + 1, k] >= 0:
                    survivors[kept] = prev_row[e, t + 1, k]
                    kept += 1
            newcomer = _distinct_service_sum(natural, survivors, kept, scratch) / kept if kept > 0 else 1.0
            for k in range(max_users):
                if k < n_next:
                    source = prev_row[e, t + 1, k]
                    nxt[k] = natural[source] if source >= 0 else newcomer
                else:
                    nxt[k] = 0.0
            natural[:] = nxt


def generate(scenario: Scenario, episode_seeds: np.ndarray, buffers: PopulationBuffers) -> None:
    """Fill `buffers` with one episode of users per seed, its oldest-first reference and its lower bound."""
    seeds = stream_seeds(episode_seeds, POPULATION_STREAM)
    fixed = -1 if scenario.dynamic else scenario.num_users
    density = scenario.density or 0.0
    rate = arrival_rate(scenario) if scenario.dynamic else 0.0
    _generate(seeds, physics_vector(scenario), scenario.horizon, fixed, density, rate,
              scenario.mobility == "static", buffers.pos, buffers.count, buffers.uid,
              buffers.prev_row, buffers.arrivals, buffers.departures, buffers.dropped)
    oldest_first_per_slot(buffers.count, buffers.prev_row, buffers.oldest_first)
    lower_bound_per_slot(buffers.count, buffers.prev_row, buffers.lower_bound)


def arrival_rate(scenario: Scenario) -> float:
    """lambda = rho / mean stay (Little's law), the stay calibrated by simulation."""
    if scenario.mobility == "static":
        return 0.0
    return float(scenario.density) / mean_stay_slots(scenario)


def mean_stay_slots(scenario: Scenario) -> float:
    """Mean number of slots an arriving user stays in the area (depends on geometry and mobility)."""
    return _mean_stay(scenario.half_width_m, scenario.slot_s, scenario.gm_alpha_speed,
                      scenario.gm_alpha_heading, scenario.mean_speed_mps, scenario.sigma_speed_mps,
                      scenario.sigma_heading_rad, scenario.arrival_spread_rad)


@functools.lru_cache(maxsize=64)
def _mean_stay(half_width_m, slot_s, gm_alpha_speed, gm_alpha_heading, mean_speed_mps,
               sigma_speed_mps, sigma_heading_rad, arrival_spread_rad) -> float:
    """Little's law on one long run from an empty area: stay = steady-state occupancy / rate."""
    slots, burn_in, probe_rate, width = 30_000, 2_000, 0.5, 96
    probe = Scenario(half_width_m=half_width_m, slot_s=slot_s, gm_alpha_speed=gm_alpha_speed,
                     gm_alpha_heading=gm_alpha_heading, mean_speed_mps=mean_speed_mps,
                     sigma_speed_mps=sigma_speed_mps, sigma_heading_rad=sigma_heading_rad,
                     arrival_spread_rad=arrival_spread_rad, horizon=slots, max_users=width,
                     density=1.0, d_max_m=1.0)
    buffers = PopulationBuffers.allocate(1, slots, width)
    _generate(stream_seeds(np.array([20_261_213]), POPULATION_STREAM), physics_vector(probe), slots,
              -1, 0.0, probe_rate, False, buffers.pos, buffers.count, buffers.uid,
              buffers.prev_row, buffers.arrivals, buffers.departures, buffers.dropped)
    if buffers.dropped.sum():
        raise RuntimeError("arrival calibration overflowed its probe width")
    return float(buffers.count[0, burn_in:].mean()) / probe_rate
