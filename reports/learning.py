"""Whether runs learn online (docs/protocol.md §5.3): the share of each row's runs that improve, the
false-positive floor the rule must meet on rows that cannot learn, and each method's online effect
against its frozen control, per density."""

from __future__ import annotations

import numpy as np

from apdt.registry import FROZEN_SUFFIX, base_algorithm
from reports.data import Results
from reports.stats import paired_bootstrap

STATIONARY = ("hover-oldest", "fly-oldest", "paced-oldest", "random")
"""Rows whose policy does not change with what it meets online (besides every `-frozen` row)."""
FLOOR = 0.95
"""The share of a stationary row's runs per density that must read `improved = 0`."""


def stationary(algorithm: str) -> bool:
    return algorithm.endswith(FROZEN_SUFFIX) or base_algorithm(algorithm) in STATIONARY


def improving_share(results: Results, algorithm: str, density: float) -> float:
    flags = results.summary("improved", algorithm, density)
    return float(np.mean(flags)) if len(flags) and np.all(np.isfinite(flags)) else float("nan")


def false_positives(results: Results) -> list[str]:
    """'<row> at rho = <d>: k of n runs improve' for every stationary row and density above the floor's
    share (a run without `improved`, logged before protocol 4, counts as a failure of the check)."""
    out = []
    for algorithm in results.algorithms():
        if not stationary(algorithm):
            continue
        for d in results.densities():
            flags = results.summary("improved", algorithm, d)
            if len(flags) and not (np.all(np.isfinite(flags)) and np.mean(flags == 0) >= FLOOR):
                out.append(f"{algorithm} at rho = {d:g}: {int(np.nansum(flags))} of {len(flags)} runs improve"
                           + ("" if np.all(np.isfinite(flags)) else " (some runs have no `improved`)"))
    return out


def online_effect_rows(results: Results) -> list[list[str]]:
    """Per density and learned method with a frozen control: final AoI of both (means over the seeds
    they share), the paired online effect 1 - method / frozen with its 95 % CI, and the share of the
    method's runs that improve (the frozen control's in brackets)."""
    rows = []
    for d in results.densities():
        for algorithm in results.algorithms():
            frozen = algorithm + FROZEN_SUFFIX
            if not (results.select(algorithm, d) and results.select(frozen, d)):
                continue
            strata = {(a, d): results.by_seed("final_aoi", a, d) for a in (algorithm, frozen)}
            value, low, high, seeds = paired_bootstrap(
                lambda s, a=algorithm, f=frozen, x=d: 1.0 - s[(a, x)] / s[(f, x)], strata)
            share, control = improving_share(results, algorithm, d), improving_share(results, frozen, d)
            rows.append([f"{d:g}", algorithm, str(seeds),
                         f"{np.mean(results.summary('final_aoi', algorithm, d)):.3f}",
                         f"{np.mean(results.summary('final_aoi', frozen, d)):.3f}",
                         f"{value:.3f} [{low:.3f}, {high:.3f}]", f"{share:.0%} ({control:.0%})"])
    return rows


ONLINE_EFFECT_HEADER = ["rho", "method", "seeds", "final AoI", "frozen", "online effect [95 % CI]",
                        "runs improving (frozen)"]
