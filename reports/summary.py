"""The report's first lines: what ran and how the claims came out, in at most ten lines, from the
claims table itself (nothing here decides a verdict)."""

from __future__ import annotations

import re
from collections.abc import Sequence

from apdt.wording import count
from reports.data import Results

ORDER = ("holds", "does not hold", "not testable", "inconclusive")
WOULD = re.compile(r"would read '([^']+)'")
MAX_LINES = 10


def reading(claim) -> str:
    """The verdict a claim's rule gave: for a `preliminary` one (too few seeds), what it would read."""
    if claim.verdict == "preliminary":
        found = WOULD.search(claim.note)
        return found.group(1) if found else "inconclusive"
    return claim.verdict


def rule_of(claim) -> str:
    """The rule that decided it, from the note's leading `rule: ...` (before any `, then preliminary`)."""
    head = claim.note.split(";")[0]
    return head.removeprefix("rule: ").split(", then")[0] if head.startswith("rule: ") else ""


def verdict_summary(results: Results, table: Sequence) -> list[str]:
    """At most MAX_LINES lines: the experiment, then one line per verdict with the claims that read it
    (for `not testable` and `inconclusive` with the rule that said so), and a line on `preliminary`."""
    runs = results.runs
    densities = sorted({r.density for r in runs})
    seeds = sorted({r.seed for r in runs})
    tags = runs[0].tags if runs else {}
    lines = [f"What ran: {count(len(runs), 'run')} of {count(len(results.algorithms()), 'row')} under "
             f"`{tags.get('preset', '?')}` (profile {tags.get('profile', '?')}), rho "
             f"{', '.join(f'{d:g}' for d in densities)}, {count(len(seeds), 'seed')}."]
    by_verdict: dict[str, list] = {}
    for claim in table:
        by_verdict.setdefault(reading(claim), []).append(claim)
    for verdict in ORDER:
        claims = by_verdict.get(verdict, [])
        if not claims:
            continue
        if verdict in ("not testable", "inconclusive"):
            why: dict[str, list[str]] = {}
            for claim in claims:
                why.setdefault(rule_of(claim) or "threshold", []).append(claim.id)
            parts = [f"{', '.join(ids)} ({WHY.get(rule, 'rule: ' + rule)})" for rule, ids in why.items()]
        else:
            parts = [", ".join(c.id for c in claims)]
        lines.append(f"{verdict.capitalize()}: {'; '.join(parts)}.")
    if any(c.verdict == "preliminary" for c in table):
        lines.append(f"All of these are `preliminary` ({count(len(seeds), 'seed')}, fewer than 5): what the "
                     "rules would read at this number of seeds, a first look, not the paper-scale verdict.")
    lines.append("Each claim's value, CI and note: the claims page; the rules: docs/protocol.md §5.2.")
    return lines[:MAX_LINES]


WHY = {"not learning": "a compared method does not learn online: no speed of learning to compare",
       "met by hovering": "the budget is met by hovering, so meeting it shows no constraint mechanism",
       "no runs": "the rows it compares did not run here",
       "threshold": "the CI straddles the bar",
       "band": "the CI straddles a bound of the band",
       "budget": "the CI straddles the 10 % bar",
       "no advantage": "no advantage to grow",
       "no CI": "no finite CI: one seed, or too few runs"}
"""Why a claim reads `not testable` or `inconclusive`, by the rule that decided it, in words."""
