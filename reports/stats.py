"""Aggregate statistics of the report, rliable-style but on numpy/scipy (rliable does not run on pandas 3):
the interquartile mean over seeds and stratified percentile-bootstrap confidence intervals, where each
stratum (one algorithm at one density) is resampled over its own seeds. Fixed generator seed: a rebuilt
report has the same numbers to the last digit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.stats import trim_mean

BOOTSTRAP_REPS = 2000
CI_LEVEL = 0.95

Strata = Mapping[tuple[str, float], np.ndarray]


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Mean of the middle 50 % (scipy trims 25 % at each end; with < 4 values it is the plain mean)."""
    values = np.asarray(values, float)
    if values.shape[axis] < 4:
        return values.mean(axis=axis)
    return trim_mean(values, 0.25, axis=axis)


def point(statistic: Callable[[Mapping[tuple[str, float], float]], float], strata: Strata) -> float:
    return float(statistic({k: float(iqm(v)) for k, v in strata.items()}))


def bootstrap_ci(statistic: Callable[[Mapping[tuple[str, float], float]], float], strata: Strata,
                 reps: int = BOOTSTRAP_REPS, seed: int = 0) -> tuple[float, float]:
    """Percentile CI of `statistic` of the per-stratum IQMs, resampling seeds within each stratum."""
    rng = np.random.default_rng(seed)
    keys = sorted(strata)
    draws = {}
    for key in keys:
        values = np.asarray(strata[key], float)
        picks = rng.integers(0, len(values), size=(reps, len(values)))
        draws[key] = iqm(values[picks], axis=1)
    return _percentile_ci(statistic, draws, keys, reps)


def _percentile_ci(statistic: Callable[[Mapping[tuple[str, float], float]], float],
                   draws: Mapping[tuple[str, float], np.ndarray], keys: list, reps: int
                   ) -> tuple[float, float]:
    """The CI_LEVEL percentile interval of `statistic` over the bootstrap draws (non-finite ones left out)."""
    samples = np.array([statistic({k: float(draws[k][i]) for k in keys}) for i in range(reps)])
    samples = samples[np.isfinite(samples)]
    if len(samples) == 0:
        return float("nan"), float("nan")
    tail = (1.0 - CI_LEVEL) / 2.0
    low, high = np.quantile(samples, [tail, 1.0 - tail])
    return float(low), float(high)


def paired_bootstrap(statistic: Callable[[Mapping[tuple[str, float], float]], float],
                     strata: Mapping[tuple[str, float], Mapping[int, float]], reps: int = BOOTSTRAP_REPS,
                     seed: int = 0) -> tuple[float, float, float, int]:
    """(value, low, high, seeds) of `statistic` of the per-stratum means, over the seeds every stratum
    has, resampling seed indices once per draw for all strata together: seed s of every method meets the
    same users, so the pairing is kept. The mean, not the IQM: trimming each stratum's resample on its own
    would compare different seeds. NaN with no common seed."""
    common = sorted(set.intersection(*(set(v) for v in strata.values()))) if strata else []
    common = [s for s in common if all(np.isfinite(v[s]) for v in strata.values())]  # a seed with a gap
    nan = float("nan")
    if not common:
        return nan, nan, nan, 0
    keys = sorted(strata)
    table = {k: np.array([strata[k][s] for s in common], float) for k in keys}
    value = float(statistic({k: float(v.mean()) for k, v in table.items()}))
    if not np.isfinite(value):
        return value, nan, nan, len(common)
    picks = np.random.default_rng(seed).integers(0, len(common), size=(reps, len(common)))
    draws = {k: v[picks].mean(axis=1) for k, v in table.items()}
    return (value, *_percentile_ci(statistic, draws, keys, reps), len(common))


def mean_band(curves: np.ndarray, reps: int = BOOTSTRAP_REPS, seed: int = 0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-episode mean over seeds (rows) and its 95 % bootstrap band."""
    curves = np.asarray(curves, float)
    mean = curves.mean(axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(curves), size=(reps, len(curves)))
    boot = curves[picks].mean(axis=1)
    tail = (1.0 - CI_LEVEL) / 2.0
    return mean, np.quantile(boot, tail, axis=0), np.quantile(boot, 1.0 - tail, axis=0)


def slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y against x."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) < 2 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])
