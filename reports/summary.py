"""The report's first lines: what ran and how the claims came out, in at most ten lines, from the
claims table itself (nothing here decides a verdict)."""

from __future__ import annotations

from collections.abc import Sequence

from apdt.wording import count
from reports.claims import RULE_WORDS
from reports.data import Results

ORDER = ("holds", "does not hold", "not testable", "inconclusive")
MAX_LINES = 10


def rule_of(claim) -> str:
    """The rule that decided it (before any `, then preliminary`)."""
    return claim.rule.split(", then")[0]


def _grouped(claims: Sequence, verdict_of) -> list[str]:
    """'<Verdict>: ids (why)' parts in ORDER, for the claims whose verdict_of(claim) is that verdict."""
    parts = []
    for verdict in ORDER:
        chosen = [c for c in claims if verdict_of(c) == verdict]
        if not chosen:
            continue
        if verdict in ("not testable", "inconclusive"):
            why: dict[str, list[str]] = {}
            for claim in chosen:
                why.setdefault(rule_of(claim), []).append(claim.id)
            ids = "; ".join(f"{', '.join(v)} ({RULE_WORDS.get(rule, 'rule: ' + rule)})"
                            for rule, v in why.items())
        else:
            ids = ", ".join(c.id for c in chosen)
        parts.append(f"{verdict}: {ids}")
    return parts


def _budget(runs: Sequence) -> str:
    """", N online episodes per run" (a range where the rows differ), or nothing where not recorded."""
    episodes = sorted({int(r.config["online_episodes"]) for r in runs if "online_episodes" in r.config})
    if not episodes:
        return ""
    span = f"{episodes[0]}" if len(episodes) == 1 else f"{episodes[0]}-{episodes[-1]}"
    return f", {span} online episodes per run"


def verdict_summary(results: Results, table: Sequence, found: Sequence = ()) -> list[str]:
    """At most MAX_LINES lines: the experiment, one line per verdict with the claims that read it (for
    `not testable` and `inconclusive` with the rule that said so), one line for the `preliminary`
    claims (fewer than 5 seeds) with what their rules would read, and one for the positive controls
    (`found`, reports.controls) where they ran."""
    runs = results.runs
    densities = sorted({r.density for r in runs})
    seeds = sorted({r.seed for r in runs})
    tags = runs[0].tags if runs else {}
    lines = [f"What ran: {count(len(runs), 'run')} of {count(len(results.algorithms()), 'row')} under "
             f"`{tags.get('preset', '?')}` (profile {tags.get('profile', '?')}), rho "
             f"{', '.join(f'{d:g}' for d in densities)}, {count(len(seeds), 'seed')}{_budget(runs)}."]
    final = [c for c in table if c.verdict != "preliminary"]
    lines += [f"{part[0].upper()}{part[1:]}." for part in _grouped(final, lambda c: c.verdict)]
    early = [c for c in table if c.verdict == "preliminary"]
    if early:
        fewest = min(c.seeds for c in early)
        lines.append(f"Preliminary ({count(len(early), 'claim')} on fewer than 5 seeds, down to {fewest}), "
                     "what the rules would read: " + "; ".join(_grouped(early, lambda c: c.would_read))
                     + ". A first look, not the paper-scale verdict.")
    if found:  # the positive controls (reports.controls), one line: which pass, which fail
        said = [f"{c.row} {'passes' if c.passes else 'fails'}"
                f"{' only as hovering would' if c.passes and not c.shows_learning else ''} ({c.aoi:.2f} "
                f"against {c.teacher} {c.teacher_aoi:.2f})" for c in found]
        failing = any(not c.shows_learning for c in found)
        lines.append("Positive controls: " + "; ".join(said)
                     + ("; the claims that read DT or APDT name those of their stacks in their notes."
                        if failing else "."))
    lines.append("Each claim's value, CI and note: the claims page; the rules: docs/protocol.md §5.2.")
    return lines[:MAX_LINES]
