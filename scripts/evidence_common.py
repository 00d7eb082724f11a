"""What the evidence scripts share: the online protocol, its summary, the heuristics and the table."""

from __future__ import annotations

import numpy as np

from apdt import registry
from apdt.rollout import run_episodes
from apdt.scenario import Scenario

ONLINE_EPISODES, LAST = 60, 20
HEURISTICS = ("random", "hover-oldest", "fly-oldest")


def summary(rows: list[dict[str, float]]) -> dict[str, float]:
    """Means over the last LAST online episodes."""
    last = rows[-LAST:]
    keys = ("aoi", "violation", "energy_kj", "oldest_first_aoi", "oldest_choice_fraction",
            "repeat_choice_fraction")
    return {k: float(np.mean([r[k] for r in last])) for k in keys}


def heuristics(target: Scenario, seed: int) -> dict[str, dict[str, float]]:
    """The reference rows, on the same users as the learned methods (episode seeds from seed + 1)."""
    return {name: summary(run_episodes(target, registry.make(name, scenario=target, seed=seed),
                                       ONLINE_EPISODES, seed=seed + 1)) for name in HEURISTICS}


def print_table(title: str, results: dict[str, dict[str, float]], last_column: str,
                last_value) -> None:
    """Markdown table; `last_value(row)` fills the last column."""
    print(f"\n{title}; bar = 0.7 x random = {0.7 * results['random']['aoi']:.2f}")
    print(f"| method | final AoI | vs random | AoI / oldest-first | in budget | energy kJ | oldest chosen "
          f"| just-served chosen | {last_column} |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['aoi']:.2f} | {r['aoi'] / results['random']['aoi'] - 1:+.0%} "
              f"| {r['aoi'] / r['oldest_first_aoi']:.2f} | {1 - r['violation']:.0%} | {r['energy_kj']:.2f} "
              f"| {r['oldest_choice_fraction']:.0%} | {r['repeat_choice_fraction']:.0%} | {last_value(r)} |")
