"""Aggregate statistics of the report, rliable-style but on numpy/scipy (rliable does not run on pandas 3):
the interquartile mean over seeds and stratified percentile-bootstrap confidence intervals, where each
stratum (one algorithm at one density) is resampled over its own seeds. Fixed generator seed: a rebuilt
report has the same numbers to the last digit.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
from scipy.stats import t as student_t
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


def paired_ci(statistic: Callable[[Mapping[tuple[str, float], float]], float],
              strata: Mapping[tuple[str, float], Mapping[int, float]], level: float = CI_LEVEL
              ) -> tuple[float, float, float, int]:
    """(value, low, high, seeds) of `statistic` of the per-stratum means, over the seeds every stratum
    has (seed s of every method meets the same users, so the seeds pair across strata). The interval is
    the jackknife's Student-t interval: leave each seed out in turn, and take value +- t(n - 1) * se,
    where se is the jackknife's standard error (the pseudo-values' sd / sqrt(n)). For a
    difference of means that is exactly the paired t interval; for a ratio of means the jackknife
    linearises it. With 5 seeds a percentile bootstrap is too narrow (it resamples 5 values, whose
    spread understates the population's by sqrt(4 / 5) and whose t tail it lacks); this one keeps its
    level under normal noise. The mean, not the IQM: trimming would compare different seeds. NaN with
    no common seed; a NaN interval with one (one seed says nothing about the spread)."""
    value, se, n = _jackknife(statistic, strata)
    half = _t_quantile(level, n) * se
    return value, value - half, value + half, n


def _jackknife(statistic: Callable[[Mapping[tuple[str, float], float]], float],
               strata: Mapping[tuple[str, float], Mapping[int, float]]) -> tuple[float, float, int]:
    """(value, jackknife standard error, common seeds) of `statistic` of the per-stratum means; the
    error is NaN with fewer than 2 seeds or a non-finite value (the value NaN with no common seed)."""
    common = sorted(set.intersection(*(set(v) for v in strata.values()))) if strata else []
    common = [s for s in common if all(np.isfinite(v[s]) for v in strata.values())]  # a seed with a gap
    nan = float("nan")
    if not common:
        return nan, nan, 0
    table = {k: np.array([strata[k][s] for s in common], float) for k in sorted(strata)}
    n = len(common)
    value = float(statistic({k: float(v.mean()) for k, v in table.items()}))
    if not np.isfinite(value) or n < 2:
        return value, nan, n
    left_out = np.array([statistic({k: float(np.delete(v, i).mean()) for k, v in table.items()})
                         for i in range(n)], float)
    if not np.all(np.isfinite(left_out)):
        return value, nan, n
    pseudo = n * value - (n - 1) * left_out
    return value, float(pseudo.std(ddof=1) / np.sqrt(n)), n


def _t_quantile(level: float, n: int) -> float:
    """The two-sided `level` quantile of Student's t with n - 1 degrees of freedom (NaN below 2 seeds)."""
    return float(student_t.ppf(0.5 + level / 2.0, n - 1)) if n >= 2 else float("nan")


def extreme_ci(parts: list[tuple[Callable, Mapping]], largest: bool) -> tuple[float, float, float, int]:
    """(value, low, high, seeds) of the largest (or smallest) of several paired statistics, each given
    as (statistic, strata). A max or a min is not smooth, so the jackknife does not cover it whole;
    instead each side of the interval keeps its level for the verdicts read from it. Where every part
    must be past a bar (max <= bar, min > bar) the bound is the extreme of each part's own CI_LEVEL
    bound (an intersection-union test); where one part suffices (max > bar, min < bar) it is the
    extreme of the parts' bounds at level 1 - (1 - CI_LEVEL) / k (Bonferroni over the k parts)."""
    if not parts:
        nan = float("nan")
        return nan, nan, nan, 0
    estimates = [_jackknife(f, s) for f, s in parts]  # (value, se, seeds), each part read once
    plain = [_t_quantile(CI_LEVEL, n) * se for _, se, n in estimates]
    strict = [_t_quantile(1.0 - (1.0 - CI_LEVEL) / len(parts), n) * se for _, se, n in estimates]
    values = np.array([v for v, _, _ in estimates])
    pick = np.max if largest else np.min
    low = values - np.array(strict if largest else plain)
    high = values + np.array(plain if largest else strict)
    return float(pick(values)), float(pick(low)), float(pick(high)), min(n for _, _, n in estimates)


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
