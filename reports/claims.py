"""The paper's claims C1-C6 (docs/protocol.md §5.2), each as a statistic of per-run summaries with a
value, a 95 % stratified bootstrap CI over seeds and a verdict.

Verdict rule [decided], the same for every claim: each claim is a one-sided threshold on its statistic.
It holds when the whole CI is on the claimed side, does not hold when the whole CI is on the other side,
and is inconclusive otherwise, or when there are fewer than 2 seeds or a needed algorithm is missing.
Convergence ratios (C1, C4) compare episodes to settle counting the first, convergence_episode + 1, so a
run settled from its first episode gives a finite ratio.
"About x" (C3) is read as "at least x / 2"; "meets the budget" (C5) as a final violation rate of at most
10 % for APDT and each DRL method (the paper's methods; the heuristics are context, and `random` is not
meant to meet anything). A convergence ratio (C1, C4) is inconclusive when either method's median run
settles only in the last 10 % of its episodes: "not within the run" gives no ratio.
"Best DRL" is the one of sac-lag, td3-lag, ipo with the lowest final AoI (IQM) at the Fig. 3 density.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from apdt.metrics import VIOLATION_RATE_OK
from reports.data import Results
from reports.stats import bootstrap_ci, point, slope

DRL = ("sac-lag", "td3-lag", "ipo")
SETTLE_TAIL = 0.10


@dataclass(frozen=True)
class Claim:
    id: str
    text: str
    measured_as: str
    value: float
    low: float
    high: float
    threshold: str
    verdict: str
    note: str = ""


def _verdict(low: float, high: float, holds: Callable[[float], bool], fails: Callable[[float], bool]) -> str:
    if not (np.isfinite(low) and np.isfinite(high)):
        return "inconclusive"
    if holds(low) and holds(high):
        return "holds"
    if fails(low) and fails(high):
        return "does not hold"
    return "inconclusive"


def _never_settles(results: Results, algorithm: str, density: float) -> bool:
    """Its median run's convergence episode falls in the run's last SETTLE_TAIL (it never settled)."""
    runs = results.select(algorithm, density)
    if not runs:
        return False
    episodes = min(len(r.curves["aoi"]) for r in runs)
    return float(np.median(results.summary("convergence_episode", algorithm, density))) > (
        1.0 - SETTLE_TAIL) * episodes


def best_drl(results: Results, density: float) -> str | None:
    scores = {a: point(lambda s, a=a: s[(a, density)],
                       {(a, density): results.summary("final_aoi", a, density)})
              for a in DRL if results.select(a, density)}
    return min(scores, key=scores.get) if scores else None


def _strata(results: Results, key: str, algorithms: list[str], densities: list[float]):
    return {(a, d): results.summary(key, a, d) for a in algorithms for d in densities}


def _claim(cid, text, measured, statistic, strata, threshold, holds, fails, note="") -> Claim:
    seeds = min(len(v) for v in strata.values())  # the seeds of the strata this claim reads
    if seeds == 0:  # some cell it needs has no finished run
        nan = float("nan")
        return Claim(cid, text, measured, nan, nan, nan, threshold, "inconclusive",
                     (note + "; " if note else "") + "a needed cell has no finished run")
    value = point(statistic, strata)
    low, high = bootstrap_ci(statistic, strata)
    verdict = _verdict(low, high, holds, fails)
    if seeds < 2:
        verdict, note = "inconclusive", (note + "; " if note else "") + "fewer than 2 seeds"
    return Claim(cid, text, measured, value, low, high, threshold, verdict, note)


def _missing(cid: str, text: str, measured: str, threshold: str, what: str) -> Claim:
    nan = float("nan")
    return Claim(cid, text, measured, nan, nan, nan, threshold, "inconclusive", f"no runs of {what}")


def claims(results: Results, fig3_density: float) -> list[Claim]:
    d = fig3_density
    have = set(results.algorithms())
    drl = best_drl(results, d)
    out: list[Claim] = []
    texts = {
        "C1": ("APDT converges 4.5x faster than conventional DRL", "convergence_episode best DRL / APDT",
               ">= 4.5"),
        "C2": ("APDT's average AoI is > 15 % lower than conventional DRL", "1 - final_aoi APDT / best DRL",
               "> 0.15"),
        "C3": ("APDT's average AoI is ~ 8 % lower than DT", "1 - final_aoi APDT / DT", ">= 0.04"),
        "C4": ("APDT converges 2x faster than DT", "convergence_episode DT / APDT", ">= 2"),
        "C5": ("after convergence every method but DT meets the energy budget",
               "max final_violation_rate of APDT and the DRL methods", "<= 0.10"),
        "C6": ("APDT's advantage over DRL and DT grows with density",
               "min slope over (best DRL, DT) of (final_aoi other - APDT) vs rho", "> 0"),
    }

    def ratio(key, num, den):
        # episodes to settle, counting the first: a run settled from its first episode takes 1, not 0
        strata = {k: v + 1.0 for k, v in _strata(results, key, [num, den], [d]).items()}
        return strata, lambda s: s[(num, d)] / s[(den, d)]

    def reduction(other):
        strata = _strata(results, "final_aoi", ["apdt", other], [d])
        return strata, lambda s: 1.0 - s[("apdt", d)] / s[(other, d)]

    for cid, other, kind, bar in (("C1", drl, "ratio", 4.5), ("C2", drl, "reduction", 0.15),
                                  ("C3", "dt", "reduction", 0.04), ("C4", "dt", "ratio", 2.0)):
        text, measured, threshold = texts[cid]
        if other is None or not results.select("apdt", d) or not results.select(other, d):
            out.append(_missing(cid, text, measured, threshold, "apdt and " + (other or "a DRL method")))
            continue
        strata, statistic = (ratio("convergence_episode", other, "apdt") if kind == "ratio"
                             else reduction(other))
        strict = cid == "C2"
        claim = _claim(cid, text, measured + (f" ({other})" if cid in ("C1", "C2") else ""), statistic,
                       strata, threshold, (lambda v, b=bar, s=strict: v > b if s else v >= b),
                       (lambda v, b=bar, s=strict: v <= b if s else v < b))
        unsettled = [a for a in (other, "apdt") if kind == "ratio" and _never_settles(results, a, d)]
        if unsettled:  # a ratio of "not within the run" says nothing about speed
            claim = dataclasses.replace(claim, verdict="inconclusive", note=(
                f"{' and '.join(unsettled)} did not settle before the last {SETTLE_TAIL:.0%} of the run"))
        out.append(claim)

    text, measured, threshold = texts["C5"]
    methods = [a for a in ("apdt", *DRL) if a in have]
    if not methods:
        out.append(_missing("C5", text, measured, threshold, "apdt or a DRL method"))
    else:
        strata = _strata(results, "final_violation_rate", methods, results.densities())
        out.append(_claim("C5", text, measured, lambda s: max(s.values()), strata, threshold,
                          lambda v: v <= VIOLATION_RATE_OK, lambda v: v > VIOLATION_RATE_OK,
                          note=f"{', '.join(methods)} over {len(results.densities())} densities"))

    text, measured, threshold = texts["C6"]
    densities = results.densities()
    if "apdt" not in have or drl is None or "dt" not in have or len(densities) < 2:
        out.append(_missing("C6", text, measured, threshold, "apdt, DT and a DRL method at 2+ densities"))
    else:
        strata = _strata(results, "final_aoi", ["apdt", drl, "dt"], densities)

        def growth(s):
            return min(slope(densities, [s[(o, x)] - s[("apdt", x)] for x in densities]) for o in (drl, "dt"))

        out.append(_claim("C6", text, measured + f" ({drl}, dt)", growth, strata, threshold,
                          lambda v: v > 0, lambda v: v <= 0, note="AoI per user per unit of rho"))
    return out
