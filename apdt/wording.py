"""Counts in the words people read: "1 seed", "2 seeds", "1 density", "3 densities"."""

from __future__ import annotations

IRREGULAR = {"density": "densities", "is": "are", "was": "were"}


def plural(noun: str, n: int) -> str:
    """`noun` as it reads after the number `n` (the last word inflected: "online run" -> "online runs")."""
    if n == 1:
        return noun
    head, _, last = noun.rpartition(" ")
    last = IRREGULAR.get(last, last[:-1] + "ies" if last.endswith("y") and last[-2:-1] not in "aeiou"
                         else last + "s")
    return f"{head} {last}" if head else last


def count(n: int, noun: str) -> str:
    """`n` and its noun: count(1, "seed") == "1 seed", count(0, "trial") == "0 trials"."""
    return f"{n} {plural(noun, n)}"
