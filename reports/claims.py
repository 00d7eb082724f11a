"""The paper's claims (docs/protocol.md §5.2), each read as the paper states it, with a value, a 95 %
paired jackknife-t CI over seeds (reports.stats.paired_ci), a direction and a verdict.

"APDT" is the paper's `apdt` (scalar user head); where `apdt-pointer` ran, its reading of the same
claim is in the note. "Best DRL" is the one of sac-lag, td3-lag, ipo with the lowest mean final AoI at
the Fig. 3 density (their `-scratch` rows, untrained, in an experiment where only those ran). A claim's
statistic reads each method's mean over the seeds every method it needs has; the CI resamples seed
indices, the same for every method of a statistic (seed s of every method meets the same users).
Direction: the CI against the no-effect value (1 for a ratio, 0 for a reduction or a slope): "APDT
better", "APDT worse" or "no difference".

Verdicts [decided], each a named rule that a claim's note names first (docs/protocol.md §5.2 states
them all):
- `threshold` (C0, C1, C2, C4, C6, C7, C8): holds when the whole CI is on the claimed side of its bar,
  does not hold when it is wholly on the other side, inconclusive otherwise.
- `band` (C3 "about 8 %"): holds when the CI lies within [0.04, 0.16], does not hold when it lies wholly
  outside (the note says larger or smaller than claimed), inconclusive when it straddles a bound.
- `budget` (C5a, C5b): C5a holds when the largest final violation rate of APDT and every DRL method over
  all densities is at most 10 %, C5b when DT's is above 10 %. The note says when the budget cannot
  discriminate (hover-oldest meets it at the AoI floor).
- `not learning` (C1, C4): a speed claim compares methods that learn online: C0 holds for each and at
  least half of each one's runs improve; otherwise (or without a frozen control) the verdict is "not
  testable" and the note says which methods learn and by how much. The ratio reads the seeds where both
  runs improve.
- `met by hovering` (C5a): "not testable" where it would hold but no compared method ends clearly below
  hovering's final AoI: the budget is met by hovering, which tests no constraint mechanism.
- `never settles` (C1, C4): inconclusive when either method's median run settles only in the last 10 %.
- `no advantage` (C6): does not hold when APDT is clearly worse than best DRL or DT at every density;
  `not ahead` (C6): inconclusive when the gap grows but APDT is not clearly ahead of both at the top one.
- `threshold` also decides C9 (bar 0.8 on the mean rank correlation of target and final energy; a seed
  whose final energy spreads over less than half of the targets' energy range counts 0).
- `preliminary`: fewer than 5 common seeds; the note says what the verdict would read.
- `no runs` / `no CI`: a claim whose rows did not run, or whose CI is not finite, is inconclusive.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from apdt import registry
from apdt.metrics import VIOLATION_RATE_OK
from apdt.wording import count
from reports.controls import controls, sequence_stacks, with_control_notes
from reports.data import Results
from reports.frontier import final_energy, frontier_rows, points, rank_correlations
from reports.learning import improving_share
from reports.stats import extreme_ci, paired_ci, slope

DRL = registry.DRL
SCRATCH = registry.SCRATCH_SUFFIX
"""An experiment whose DRL rows start untrained (`<method>-scratch`, docs/protocol.md §5.3) reads them as
the DRL methods where the pre-trained rows did not run."""
SETTLE_TAIL = 0.10
MIN_SEEDS = 5
"""Seeds below which every verdict reads `preliminary`."""
C3_BAND = (0.04, 0.16)
FLOOR_TOLERANCE = 0.05
"""hover-oldest within this fraction of the oldest-first reference counts as "at the floor" (C5a's note)."""
POINTER = "apdt-pointer"
EXTENSION_ROWS = {"apdt": "apdt-ext", "dt": "dt-ext", **{d: f"{d}-ext" for d in DRL}}
"""The representation extension's row of each method (the method unchanged): C2, C3, C5 and C9 give their
reading on these in the note, beside the paper's (C2 against the DRL method whose extension row ends
lowest; C5a over `apdt-ext` and every DRL extension row); a DRL method's paper row stands in where its
extension row did not run (the sequence models' extension rows must have)."""
ABLATIONS = {"C7": "flat", "C8": "no-prompt"}
"""Suffix of the ablation row each claim compares with: `apdt-flat`, `apdt-no-prompt` (and the same
for apdt-pointer); sweep files declare them in [variants]."""
COLUMNS = ("id", "claim", "measured_as", "claimed", "value", "low", "high", "direction", "verdict",
           "seeds", "note")
LEARNED = (*registry.LEARNED, POINTER, "dt-pointer", *(d + SCRATCH for d in DRL))
"""The rows C0 reads, each against `<row>-frozen` where both ran."""
FROZEN = registry.FROZEN_SUFFIX
NOT_TESTABLE = "not testable"

RULE_WORDS = {"not learning": "a compared method does not learn online: no speed of learning to compare",
              "met by hovering": "the budget is met by hovering, so meeting it shows no constraint mechanism",
              "no runs": "the rows it compares did not run here",
              "threshold": "the CI straddles the bar",
              "band": "the CI straddles a bound of the band",
              "budget": "the CI straddles the 10 % bar",
              "no advantage": "no advantage to grow",
              "no CI": "no finite CI: one seed, or too few runs"}
"""Why a claim reads `not testable` or `inconclusive`, by the rule (above) that decided it, in words: the
report's first lines (`reports.summary`) say it so."""


@dataclass(frozen=True)
class Claim:
    id: str
    claim: str
    measured_as: str
    claimed: str
    value: float
    low: float
    high: float
    direction: str
    verdict: str
    seeds: int
    rule: str = "threshold"
    note: str = ""
    would_read: str = ""
    """For a `preliminary` claim (too few seeds): the verdict its rule gave."""


@dataclass(frozen=True)
class Reading:
    """One statistic read from strata of per-seed summaries."""

    value: float
    low: float
    high: float
    seeds: int

    @classmethod
    def of(cls, statistic: Callable, strata: dict) -> Reading:
        return cls(*paired_ci(statistic, strata))

    @classmethod
    def extreme(cls, parts: list[tuple[Callable, dict]], largest: bool) -> Reading:
        """The largest (or smallest) of several statistics, with the interval of `stats.extreme_ci`."""
        return cls(*extreme_ci(parts, largest))


def one_sided(bar: float, strict: bool = False) -> Callable[[Reading], str]:
    def verdict(r: Reading) -> str:
        above = (lambda v: v > bar) if strict else (lambda v: v >= bar)
        if above(r.low):
            return "holds"
        return "does not hold" if not above(r.high) else "inconclusive"
    return verdict


def at_most(bar: float) -> Callable[[Reading], str]:
    return lambda r: "holds" if r.high <= bar else "does not hold" if r.low > bar else "inconclusive"


def within(low: float, high: float) -> Callable[[Reading], str]:
    def verdict(r: Reading) -> str:
        if low <= r.low and r.high <= high:
            return "holds"
        return "does not hold" if r.high < low or r.low > high else "inconclusive"
    return verdict


def direction(r: Reading, no_effect: float | None, subject: str = "APDT") -> str:
    if no_effect is None:
        return "n/a"
    if not (np.isfinite(r.low) and np.isfinite(r.high)):
        return "n/a"
    return (f"{subject} better" if r.low > no_effect else f"{subject} worse" if r.high < no_effect
            else "no difference")


def _fmt(r: Reading) -> str:
    return f"{r.value:.3f} [{r.low:.3f}, {r.high:.3f}], {count(r.seeds, 'seed')}"


class _Reader:
    """The claims of one experiment: strata from its runs, one reading per statistic."""

    def __init__(self, results: Results, density: float) -> None:
        self.results, self.d = results, density
        self.have = set(results.algorithms())
        self.drl = tuple(a if a in self.have else a + SCRATCH for a in DRL
                         if a in self.have or a + SCRATCH in self.have)
        self._reductions: dict[tuple[str, str, float], Reading] = {}

    def strata(self, key: str, algorithms: list[str], densities: list[float] | None = None) -> dict:
        return {(a, x): self.results.by_seed(key, a, x) for a in algorithms
                for x in (densities or [self.d])}

    def best_drl(self, row: Callable[[str], str] = lambda a: a) -> str | None:
        """The DRL method whose row (`row(method)`: its own, or another representation's) has the lowest
        mean final AoI over seeds at the Fig. 3 density."""
        scores = {a: float(np.mean(self.results.summary("final_aoi", row(a), self.d)))
                  for a in self.drl if self.results.select(row(a), self.d)}
        return min(scores, key=scores.get) if scores else None

    def reduction(self, apdt: str, other: str, density: float | None = None) -> Reading:
        """1 - final_aoi(apdt) / final_aoi(other) at a density (read once, several claims use it)."""
        d = self.d if density is None else density
        if (apdt, other, d) not in self._reductions:
            self._reductions[(apdt, other, d)] = Reading.of(lambda s: 1.0 - s[(apdt, d)] / s[(other, d)],
                                                            self.strata("final_aoi", [apdt, other], [d]))
        return self._reductions[(apdt, other, d)]

    def speedup(self, apdt: str, other: str) -> Reading:
        """(convergence_episode + 1) of `other` over `apdt`'s, on the seeds where both runs improve: a run
        that does not improve has no settling time (its 0 is "nothing to converge from", not "at once")."""
        d = self.d
        improved = {a: self.results.by_seed("improved", a, d) for a in (apdt, other)}
        strata = {k: {s: (v + 1.0 if improved[k[0]].get(s, 0.0) == 1.0 else float("nan"))
                      for s, v in per_seed.items()}
                  for k, per_seed in self.strata("convergence_episode", [apdt, other]).items()}
        return Reading.of(lambda s: s[(other, d)] / s[(apdt, d)], strata)

    def online_effect(self, method: str) -> Reading | None:
        """C0's statistic: 1 - final_aoi(method) / final_aoi(its frozen control), paired over seeds; None
        where either did not run at the Fig. 3 density."""
        frozen = method + FROZEN
        if not (self.results.select(method, self.d) and self.results.select(frozen, self.d)):
            return None
        return self.reduction(method, frozen)

    def learns(self, method: str) -> bool:
        """It learns online: C0 holds for it (before the `preliminary` rule: its online phase lowers final
        AoI against its frozen control) and at least half of its runs improve (a speed of learning is read
        on runs that learn)."""
        effect = self.online_effect(method)
        share = self.improving_share(method)
        return (effect is not None and one_sided(0.0, True)(effect) == "holds"
                and np.isfinite(share) and share >= 0.5)

    def improving_share(self, method: str) -> float:
        """The share of its runs at the Fig. 3 density whose own episodes improve (`improved`)."""
        return improving_share(self.results, method, self.d)

    def learning_note(self, methods: list[str]) -> str:
        """For each method: its online effect against the frozen control and the share of improving runs."""
        parts = []
        for m in methods:
            effect, share = self.online_effect(m), self.improving_share(m)
            runs = "" if not np.isfinite(share) else f", {share:.0%} of its runs improve"
            parts.append(f"{m}: no frozen control ran{runs}" if effect is None else
                         f"{m} {'learns' if self.learns(m) else 'does not learn'} online (C0 "
                         f"{_fmt(effect)}{runs})")
        return "; ".join(parts)

    def densities_of(self, methods: list[str]) -> list[float]:
        """The densities at which every one of `methods` has runs."""
        return [x for x in self.results.densities() if all(self.results.select(m, x) for m in methods)]

    def growth(self, apdt: str, others: list[str]) -> Reading:
        densities = self.densities_of([apdt, *others])
        if len(densities) < 2:
            nan = float("nan")
            return Reading(nan, nan, nan, 0)

        def gap_slope(other: str) -> Callable:
            return lambda s: slope(densities, [1.0 - s[(apdt, x)] / s[(other, x)] for x in densities])
        parts = [(gap_slope(o), self.strata("final_aoi", [apdt, o], densities)) for o in others]
        return Reading.extreme(parts, largest=False)

    def worst_violation(self, methods: list[str]) -> Reading:
        """The largest final violation rate over `methods` and the densities at which each of them ran."""
        keys = [(a, x) for a in methods for x in self.results.densities() if self.results.select(a, x)]
        return Reading.extreme([(lambda s, k=k: s[k], {k: self.results.by_seed("final_violation_rate", *k)})
                                for k in keys], largest=True)

    def never_settles(self, algorithm: str) -> bool:
        """Its median run's convergence episode falls in the run's last SETTLE_TAIL (it never settled)."""
        runs = self.results.select(algorithm, self.d)
        episodes = min(len(r.curves["aoi"]) for r in runs)
        median = float(np.median(self.results.summary("convergence_episode", algorithm, self.d)))
        return median > (1.0 - SETTLE_TAIL) * episodes

    def at_floor(self) -> bool:
        """hover-oldest meets the budget at every density and its AoI is within FLOOR_TOLERANCE of the
        oldest-first reference at the Fig. 3 density: then a method can meet the budget without trying."""
        if "hover-oldest" not in self.have:
            return False
        worst = max(float(np.max(self.results.summary("final_violation_rate", "hover-oldest", x)))
                    for x in self.results.densities() if self.results.select("hover-oldest", x))
        aoi = self.results.final_mean("aoi", "hover-oldest", self.d)
        bound = self.results.final_mean("oldest_first_aoi", "hover-oldest", self.d)
        return worst <= VIOLATION_RATE_OK and aoi <= (1.0 + FLOOR_TOLERANCE) * bound

    def hovering_methods(self, methods: list[str]) -> str | None:
        """A sentence when none of `methods` ends clearly below hovering's final AoI at the Fig. 3 density
        (by FLOOR_TOLERANCE): they meet the budget by hovering, which says nothing about a constraint
        mechanism; None otherwise or without a hover-oldest row."""
        if "hover-oldest" not in self.have:
            return None
        hover = float(np.mean(self.results.summary("final_aoi", "hover-oldest", self.d)))
        finals = {m: float(np.mean(self.results.summary("final_aoi", m, self.d))) for m in methods
                  if self.results.select(m, self.d)}
        if not finals or any(v < (1.0 - FLOOR_TOLERANCE) * hover for v in finals.values()):
            return None
        return (f"no compared method ends clearly below hovering's final AoI ({hover:.2f}; they end at "
                f"{min(finals.values()):.2f}-{max(finals.values()):.2f}): the budget is met by hovering, not "
                "by trading AoI for energy")

    def budget_note(self) -> str:
        """Whether the budget discriminates at the Fig. 3 density: it cannot when hovering meets it at the
        AoI floor; it does when a feasible flyer (`paced-oldest`, within the budget) beats hovering."""
        if self.at_floor():
            return ("the budget cannot discriminate here: hover-oldest meets it at the AoI floor, so meeting "
                    "it needs no trade-off")
        if not {"paced-oldest", "hover-oldest"} <= self.have:
            return ""
        paced, hover = (float(np.mean(self.results.summary("final_aoi", a, self.d)))
                        for a in ("paced-oldest", "hover-oldest"))
        paced_ok = float(np.max(self.results.summary("final_violation_rate", "paced-oldest", self.d)))
        if paced_ok <= VIOLATION_RATE_OK and paced < (1.0 - FLOOR_TOLERANCE) * hover:
            return (f"the budget discriminates here: paced-oldest flies within it to a final AoI of "
                    f"{paced:.2f} against hovering's {hover:.2f}, so lower AoI costs energy")
        return ""


def _claim(cid: str, text: str, measured: str, claimed: str, reading: Reading, verdict: str, no_effect,
           note: str = "", rule: str = "threshold", subject: str = "APDT") -> Claim:
    notes = [note] if note else []
    finite = bool(np.isfinite(reading.low) and np.isfinite(reading.high))
    if not finite and verdict != NOT_TESTABLE:  # a claim that cannot be tested stays so, CI or none
        verdict, rule = "inconclusive", "no CI"
    would = ""
    if finite and reading.seeds < MIN_SEEDS:
        notes.insert(0, f"{count(reading.seeds, 'seed')} (< {MIN_SEEDS}): would read '{verdict}'")
        would, verdict, rule = verdict, "preliminary", f"{rule}, then preliminary"
    return Claim(cid, text, measured, claimed, reading.value, reading.low, reading.high,
                 direction(reading, no_effect, subject), verdict, reading.seeds, rule,
                 "; ".join([f"rule: {rule}", *notes]), would)


def _missing(cid: str, text: str, measured: str, claimed: str, what: str) -> Claim:
    nan = float("nan")
    return Claim(cid, text, measured, claimed, nan, nan, nan, "n/a", "inconclusive", 0, "no runs",
                 f"rule: no runs; no runs of {what}")


TEXTS = {
    "C0": ("online learning lowers AoI", "1 - final_aoi method / its frozen control", "> 0"),
    "C1": ("APDT converges 4.5x faster than conventional DRL",
           "(convergence_episode + 1) best DRL / APDT", ">= 4.5"),
    "C2": ("APDT's average AoI is > 15 % lower than conventional DRL", "1 - final_aoi APDT / best DRL",
           "> 0.15"),
    "C3": ("APDT's average AoI is about 8 % lower than DT", "1 - final_aoi APDT / DT",
           "about 0.08: CI within [0.04, 0.16]"),
    "C4": ("APDT converges 2x faster than DT", "(convergence_episode + 1) DT / APDT", ">= 2"),
    "C5a": ("after convergence APDT and every DRL method meet the energy budget",
            "max final_violation_rate of APDT and the DRL methods, all densities", "<= 0.10"),
    "C5b": ("DT, having no constraint mechanism, does not meet the budget",
            "max final_violation_rate of DT, all densities", "> 0.10"),
    "C6": ("APDT's advantage over DRL and DT grows with density",
           "min over (best DRL, DT) of the slope of 1 - final_aoi APDT / other against rho", "> 0"),
    "C7": ("the attention pooling lowers AoI (against the zero-padded flat state, all else equal)",
           "1 - final_aoi APDT / APDT with the flat state (apdt-flat)", "> 0"),
    "C8": ("the prompt lowers AoI (against no prompt, all else equal)",
           "1 - final_aoi APDT / APDT without the prompt (apdt-no-prompt)", "> 0"),
    "C9": ("the cost token lets one pre-trained APDT meet different budgets (beyond the paper)",
           "mean over seeds of the rank correlation between the target C(1) and the final energy", "> 0.8"),
}
FRONTIER_BAR = 0.8
"""C9 holds when the CI of the mean rank correlation lies above this."""
STEERING_ROWS = ((POINTER, ""), ("apdt-ext", " (the representation extension)"),
                 ("apdt-no-cost", " (control: no cost token)"),
                 ("bc-cost", " (positive control: a cost-conditioned cloner, relabelled in hindsight)"))
"""Rows whose C9 reading the note gives beside APDT's, with what each is."""
MET_TOLERANCE = 0.05
"""C9's note: a target is kept when the final energy is at most this fraction above it (hovering keeps every
one), and hit when it is within this fraction of it either way (what steering onto the target means)."""


def claims(results: Results, fig3_density: float) -> list[Claim]:
    r = _Reader(results, fig3_density)
    drl = r.best_drl()
    pointer = POINTER in r.have and bool(results.select(POINTER, r.d))
    out = []

    def pointer_note(read: Callable[[str], Reading]) -> str:
        return f"{POINTER}: {_fmt(read(POINTER))}" if pointer else ""

    def extension_row(row: str) -> str:
        """`row`'s extension row; a DRL method's paper row where its extension row did not run."""
        ext = EXTENSION_ROWS.get(row, row)
        return row if row in DRL and not results.select(ext, r.d) else ext

    def extension_note(rows: tuple[str, ...], read: Callable[..., Reading], joined: str = " against ") -> str:
        """The same reading on the representation extension's rows (`apdt-ext`, `dt-ext`, and a DRL
        method's where it ran), where the sequence models' ran."""
        ext = tuple(extension_row(a) for a in rows)
        if not all(results.select(a, r.d) for a in ext):
            return ""
        return f"on the extension ({joined.join(ext)}): {_fmt(read(*ext))}"

    def best_extension_drl(fallback: str) -> str:
        """The DRL method whose extension row ends lowest (C2's comparison on the extension), or
        `fallback` where none ran."""
        return r.best_drl(lambda d: EXTENSION_ROWS.get(d, "")) or fallback  # a scratch row has none

    for method in LEARNED:  # C0: the online phase against the same model with learning off
        effect = r.online_effect(method)
        if effect is None:
            continue
        text, measured, claimed = TEXTS["C0"]
        share = r.improving_share(method)
        frozen_share = r.improving_share(method + FROZEN)
        note = (f"final AoI {np.mean(results.summary('final_aoi', method, r.d)):.3f} against "
                f"{np.mean(results.summary('final_aoi', method + FROZEN, r.d)):.3f} frozen"
                + (f"; runs that improve: {share:.0%} ({frozen_share:.0%} of the frozen control's)"
                   if np.isfinite(share) and np.isfinite(frozen_share) else ""))
        out.append(_claim(f"C0-{method}", f"{text}: {method}", f"{measured} ({method}{FROZEN})", claimed,
                          effect, one_sided(0.0, True)(effect), 0.0, note, subject="learning"))

    for cid, other in (("C1", drl), ("C2", drl), ("C3", "dt"), ("C4", "dt")):
        text, measured, claimed = TEXTS[cid]
        if other is None or not results.select("apdt", r.d) or not results.select(other, r.d):
            out.append(_missing(cid, text, measured, claimed, "apdt and " + (other or "a DRL method")))
            continue
        measured = f"{measured} ({other})" if other != "dt" else measured
        if cid in ("C1", "C4"):
            reading = r.speedup("apdt", other)
            verdict, rule = one_sided(4.5 if cid == "C1" else 2.0)(reading), "threshold"
            notes = [f"final AoI 1 - APDT / {other}: {_fmt(r.reduction('apdt', other))}",
                     pointer_note(lambda a, o=other: r.speedup(a, o))]
            idle = [a for a in ("apdt", other) if not r.learns(a)]
            unsettled = [a for a in (other, "apdt") if r.never_settles(a)]
            if idle:  # a speed of learning needs learning: settling at once is no speed
                verdict, rule = NOT_TESTABLE, "not learning"
                notes.insert(0, r.learning_note(["apdt", other]))
            elif unsettled:  # a ratio of "not within the run" says nothing about speed
                verdict, rule = "inconclusive", "never settles"
                notes.insert(0, f"{' and '.join(unsettled)} did not settle before the last "
                                f"{SETTLE_TAIL:.0%} of the run")
            out.append(_claim(cid, text, measured, claimed, reading, verdict, 1.0,
                              "; ".join(n for n in notes if n), rule))
            continue
        reading = r.reduction("apdt", other)
        if cid == "C2":
            notes = (pointer_note(lambda a, o=other: r.reduction(a, o)),
                     extension_note(("apdt", best_extension_drl(other)), r.reduction))
            out.append(_claim(cid, text, measured, claimed, reading, one_sided(0.15, strict=True)(reading),
                              0.0, "; ".join(n for n in notes if n)))
            continue
        verdict = within(*C3_BAND)(reading)
        size = ("larger than claimed" if reading.low > C3_BAND[1] else
                "smaller than claimed" if reading.high < C3_BAND[0] else "")
        out.append(_claim(cid, text, measured, claimed, reading, verdict, 0.0,
                          "; ".join(x for x in (size, pointer_note(lambda a: r.reduction(a, "dt")),
                                                extension_note(("apdt", "dt"), r.reduction)) if x),
                          "band"))

    text, measured, claimed = TEXTS["C5a"]
    methods = [a for a in ("apdt", *r.drl) if a in r.have]
    if "apdt" not in r.have:
        out.append(_missing("C5a", text, measured, claimed, "apdt"))
    else:
        over = f"{', '.join(methods)} over {count(len(results.densities()), 'density')}"
        note = "; ".join(x for x in (over, r.budget_note()) if x)
        reading = r.worst_violation(methods)
        verdict, rule = at_most(VIOLATION_RATE_OK)(reading), "budget"
        hovering = r.hovering_methods(methods)
        if verdict == "holds" and hovering is not None:  # nothing traded energy for AoI
            verdict, rule = NOT_TESTABLE, "met by hovering"
            note = f"{hovering}; {note}"
        ext = extension_note(tuple(methods), lambda *rows: r.worst_violation(list(rows)), ", ")
        out.append(_claim("C5a", text, measured, claimed, reading, verdict, None,
                          "; ".join(x for x in (note, ext) if x), rule))
    text, measured, claimed = TEXTS["C5b"]
    if "dt" not in r.have:
        out.append(_missing("C5b", text, measured, claimed, "dt"))
    else:
        reading = r.worst_violation(["dt"])
        note = "; ".join(x for x in (r.budget_note(),
                                     extension_note(("dt",), lambda a: r.worst_violation([a]))) if x)
        out.append(_claim("C5b", text, measured, claimed, reading,
                          one_sided(VIOLATION_RATE_OK, strict=True)(reading), None, note, "budget"))

    text, measured, claimed = TEXTS["C6"]
    if drl is None or len(r.densities_of(["apdt", drl, "dt"])) < 2:
        out.append(_missing("C6", text, measured, claimed, "apdt, DT and a DRL method at 2+ densities"))
    else:
        reading = r.growth("apdt", [drl, "dt"])
        verdict, rule = one_sided(0.0, True)(reading), "threshold"
        notes = ["relative gap per unit of rho"]
        shared = r.densities_of(["apdt", drl, "dt"])
        top = max(shared)
        never = [o for o in (drl, "dt") if all(r.reduction("apdt", o, x).high < 0 for x in shared)]
        ahead = all(r.reduction("apdt", o, top).low > 0 for o in (drl, "dt"))
        if never:  # a growing relative gap that stays negative is a shrinking disadvantage
            verdict, rule = "does not hold", "no advantage"
            notes.insert(0, f"APDT is worse than {' and '.join(never)} at every density: no advantage "
                            "to grow")
        elif verdict == "holds" and not ahead:
            verdict, rule = "inconclusive", "not ahead"
            notes.insert(0, f"the gap grows, but APDT is not clearly ahead of both at rho = {top:g}")
        if len(shared) < len(results.densities()):
            notes.append(f"densities where apdt, {drl} and dt all ran: {', '.join(f'{x:g}' for x in shared)}")
        if POINTER in r.have and len(r.densities_of([POINTER, drl, "dt"])) >= 2:
            notes.append(f"{POINTER}: {_fmt(r.growth(POINTER, [drl, 'dt']))}")
        out.append(_claim("C6", text, f"{measured} ({drl}, dt)", claimed, reading, verdict, 0.0,
                          "; ".join(notes), rule))

    for cid, suffix in ABLATIONS.items():
        text, measured, claimed = TEXTS[cid]
        ablated = f"apdt-{suffix}"
        if not results.select("apdt", r.d) or not results.select(ablated, r.d):
            out.append(_missing(cid, text, measured, claimed, f"apdt and {ablated} at rho = {r.d:g}"))
            continue
        reading = r.reduction("apdt", ablated)
        pointer_ablated = f"{POINTER}-{suffix}"
        note = (f"{POINTER} against {pointer_ablated}: {_fmt(r.reduction(POINTER, pointer_ablated))}"
                if pointer and results.select(pointer_ablated, r.d) else "")
        out.append(_claim(cid, text, measured, claimed, reading, one_sided(0.0, True)(reading), 0.0, note))
    out.append(_frontier_claim(results, r.d))
    # a failing positive control says so, in the claims that read its stack
    return with_control_notes(out, controls(results, r.d), sequence_stacks(results))


def _span(head: str, pts: list[tuple[float, float, float]], tail: str) -> str:
    """'<head> t1, t2, ... <tail>: final energy lo-hi kJ, AoI lo-hi' over a row's (target, energy, AoI)."""
    energy, aoi = [p[1] for p in pts], [p[2] for p in pts]
    return (f"{head} {', '.join(f'{p[0]:g}' for p in pts)} {tail}: final energy "
            f"{min(energy):.2f}-{max(energy):.2f} kJ, AoI {min(aoi):.2f}-{max(aoi):.2f}")


def _frontier_claim(results: Results, d: float) -> Claim:
    """C9 on the `apdt-c<target>` rows: per seed the rank correlation of target and final energy, its
    mean over seeds with its paired CI; the note gives how many targets at or above hovering's energy
    were kept and how many hit (MET_TOLERANCE), the energy and AoI APDT spans over its targets, and the
    same readings for the other steering rows (STEERING_ROWS)."""
    text, measured, claimed = TEXTS["C9"]
    correlations = rank_correlations(results, "apdt", d)
    if not correlations:
        return _missing("C9", text, measured, claimed, f"apdt at 2+ cost targets at rho = {d:g}")
    reading = Reading.of(lambda s: s[("apdt", d)], {("apdt", d): correlations})
    budget = results.budget_kj()
    hover = [final_energy(r) for r in results.select("hover-oldest", d)]
    floor = float(np.mean(hover)) if hover else 0.0
    apdt_points = points(results, "apdt", d)

    def kept_and_hit(row_points: list[tuple[float, float, float]]) -> str:
        feasible = [(t * budget, e) for t, e, _ in row_points if t * budget >= floor]
        kept = sum(e <= (1.0 + MET_TOLERANCE) * kj for kj, e in feasible)
        hit = sum(abs(e - kj) <= MET_TOLERANCE * kj for kj, e in feasible)
        return f"kept {kept} of {len(feasible)}, hit {hit} of {len(feasible)}"

    notes = [f"targets at or above hovering's energy ({floor:.1f} kJ) {kept_and_hit(apdt_points)} (kept: "
             f"final energy at most {MET_TOLERANCE:.0%} over; hit: within {MET_TOLERANCE:.0%})",
             _span("apdt at C(1) x", apdt_points, "of the budget")]
    for other, label in STEERING_ROWS:
        others = rank_correlations(results, other, d)
        if others:
            mean = Reading.of(lambda s, o=other: s[(o, d)], {(other, d): others})
            notes.append(f"{other}{label}: {_fmt(mean)}, targets {kept_and_hit(points(results, other, d))}")
    for row in frontier_rows(results, d, "target_return"):  # DT: what a return target alone does
        notes.append(_span(f"{row} at R(1) x", points(results, row, d, "target_return"),
                           "of its rule (no cost token)"))
    return _claim("C9", text, measured, claimed, reading, one_sided(FRONTIER_BAR, True)(reading), None,
                  "; ".join(notes))
