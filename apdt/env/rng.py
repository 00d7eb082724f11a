"""A small, fast, per-episode random stream for the population process, usable inside numba kernels.

numpy's legacy generator costs ~50 ns per normal inside numba and must be re-seeded per episode;
the population draws two normals per user and slot, so it dominated the simulator. Here each
episode owns a xoshiro256** state (4 x uint64, seeded by splitmix64), normals come from Doornik's
ZIGNOR ziggurat (exact, ~5 ns), Poisson counts from Knuth's product method (exact; split into
pieces of mean <= 64 so exp(-lambda) never underflows).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, uint64

_ZIG_LAYERS = 128
_ZIG_R = 3.442619855899
_ZIG_V = 9.91256303526217e-3


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray]:
    x = np.zeros(_ZIG_LAYERS + 1)
    f = math.exp(-0.5 * _ZIG_R * _ZIG_R)
    x[0], x[1] = _ZIG_V / f, _ZIG_R
    for i in range(2, _ZIG_LAYERS):
        x[i] = math.sqrt(-2.0 * math.log(_ZIG_V / x[i - 1] + f))
        f = math.exp(-0.5 * x[i] * x[i])
    return x, x[1:] / x[:-1]


ZIG_X, ZIG_RATIO = _ziggurat_tables()


GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)
"""splitmix64's increment, 2^64 / golden ratio."""


@njit(cache=True)
def mix64(z):
    """splitmix64's output function (a bijection of uint64; scalars or arrays)."""
    z = (z ^ (z >> uint64(30))) * uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> uint64(27))) * uint64(0x94D049BB133111EB)
    return z ^ (z >> uint64(31))


@njit(cache=True, inline='always')
def _splitmix64(z):
    z = z + GOLDEN_GAMMA
    return z, mix64(z)


@njit(cache=True)
def seed_state(seed, state):
    """Fill `state` (4 x uint64) from an integer seed."""
    z = uint64(seed)
    for i in range(4):
        z, state[i] = _splitmix64(z)


@njit(cache=True, inline='always')
def _rotl(x, k):
    return (x << uint64(k)) | (x >> uint64(64 - k))


@njit(cache=True, inline='always')
def next_u64(s):
    result = _rotl(s[1] * uint64(5), 7) * uint64(9)
    t = s[1] << uint64(17)
    s[2] ^= s[0]
    s[3] ^= s[1]
    s[1] ^= s[2]
    s[0] ^= s[3]
    s[2] ^= t
    s[3] = _rotl(s[3], 45)
    return result


@njit(cache=True, inline='always')
def uniform(s):
    """Uniform on [0, 1) with 53 random bits."""
    return float(next_u64(s) >> uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, inline='always')
def uniform_between(s, low, high):
    return low + (high - low) * uniform(s)


@njit(cache=True)
def _normal_tail(s, negative):
    while True:
        x = math.log(1.0 - uniform(s)) / _ZIG_R
        y = math.log(1.0 - uniform(s))
        if -2.0 * y >= x * x:
            return x - _ZIG_R if negative else _ZIG_R - x


@njit(cache=True, inline='always')
def normal(s):
    """Standard normal (ZIGNOR: layer from the low 7 bits, position from the top 53)."""
    while True:
        bits = next_u64(s)
        layer = int(bits & uint64(_ZIG_LAYERS - 1))
        u = 2.0 * float(bits >> uint64(11)) * (1.0 / 9007199254740992.0) - 1.0
        if abs(u) < ZIG_RATIO[layer]:
            return u * ZIG_X[layer]
        if layer == 0:
            return _normal_tail(s, u < 0.0)
        x = u * ZIG_X[layer]
        f0 = math.exp(-0.5 * (ZIG_X[layer] ** 2 - x * x))
        f1 = math.exp(-0.5 * (ZIG_X[layer + 1] ** 2 - x * x))
        if f1 + uniform(s) * (f0 - f1) < 1.0:
            return x


@njit(cache=True)
def poisson(s, mean):
    count = 0
    while mean > 0.0:
        piece = min(mean, 64.0)
        mean -= piece
        limit = math.exp(-piece)
        product = uniform(s)
        while product > limit:
            count += 1
            product *= uniform(s)
    return count


@njit(cache=True)
def below(s, n):
    """Uniform integer in [0, n) (n small: the modulo bias is below 2^-58)."""
    return int(next_u64(s) % uint64(n))
