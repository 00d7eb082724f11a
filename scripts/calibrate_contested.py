"""Calibrate the `contested` preset (docs/protocol.md §3.5) and print the table that docs/model.md ships.

Grid: Al-Hourani environment x packet size, on `binding` at rho = 20. A candidate qualifies when
 (i)   hover-oldest's AoI is at least 15 % above the oldest-first reference,
 (ii)  fly-oldest's AoI is below hover-oldest's (the budget ignored),
 (iii) fly-oldest's mean episode energy exceeds the `binding` budget,
each with a margin (i: 25 %, ii: 10 %, iii: 3 %) so that the choice is not on a knife edge.
Among qualifying candidates the one closest to the paper wins: the paper's channel first, then the
smallest packet. Usage: python scripts/calibrate_contested.py [--episodes 40]
"""

from __future__ import annotations

import argparse

import numpy as np

from apdt import registry
from apdt.rollout import run_episodes
from apdt.scenario import ALHOURANI_ENVIRONMENTS, Scenario

PACKETS_MB = (30, 40, 50, 60, 70, 80, 90)
PREFERENCE = ("alhourani_urban", "alhourani_suburban", "alhourani_dense_urban", "alhourani_highrise")


def mean_metrics(scenario: Scenario, policy: str, episodes: int, seed: int) -> dict[str, float]:
    algo = registry.make(policy, scenario=scenario, seed=seed)
    rows = run_episodes(scenario, algo, episodes, seed=seed, num_envs=episodes)
    return {k: float(np.mean([r[k] for r in rows])) for k in ("aoi", "energy_kj", "oldest_first_aoi")}


def evaluate(channel: str, packet_mb: float, episodes: int, seed: int) -> dict[str, float]:
    scenario = Scenario.preset("binding", channel=channel, packet_bits=packet_mb * 1e6)
    hover = mean_metrics(scenario, "hover-oldest", episodes, seed)
    fly = mean_metrics(scenario, "fly-oldest", episodes, seed)
    budget_kj = scenario.energy_budget_j / 1e3
    row = {"channel": channel, "packet_mb": packet_mb, "reference": hover["oldest_first_aoi"],
           "hover_aoi": hover["aoi"], "fly_aoi": fly["aoi"], "fly_energy_kj": fly["energy_kj"],
           "budget_kj": budget_kj}
    row["hover_over_bound"] = row["hover_aoi"] / row["reference"] - 1.0
    row["fly_gain"] = 1.0 - row["fly_aoi"] / row["hover_aoi"]
    row["fly_over_budget"] = row["fly_energy_kj"] / budget_kj - 1.0
    row["qualifies"] = (row["hover_over_bound"] >= 0.25 and row["fly_gain"] >= 0.10
                        and row["fly_over_budget"] >= 0.03)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = [evaluate(channel, packet, args.episodes, args.seed)
            for channel in ALHOURANI_ENVIRONMENTS for packet in PACKETS_MB]
    print("| channel | packet Mb | oldest-first | hover-oldest | fly-oldest | fly energy kJ "
          "| (i) hover/LB-1 | (ii) fly gain | (iii) fly/budget-1 | ok |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['channel']} | {r['packet_mb']:g} | {r['reference']:.2f} | {r['hover_aoi']:.2f} "
              f"| {r['fly_aoi']:.2f} | {r['fly_energy_kj']:.2f} | {r['hover_over_bound']:+.1%} "
              f"| {r['fly_gain']:+.1%} | {r['fly_over_budget']:+.1%} | {'yes' if r['qualifies'] else ''} |")
    ok = [r for r in rows if r["qualifies"]]
    if not ok:
        raise SystemExit("no candidate qualifies")
    best = min(ok, key=lambda r: (PREFERENCE.index(r["channel"]), r["packet_mb"]))
    print(f"\nchosen: channel={best['channel']} packet_bits={best['packet_mb'] * 1e6:g}")


if __name__ == "__main__":
    main()
