"""The report's data page: what the demonstrations spend. Per training scenario, a histogram of episode
energy, stacked by the behaviour that played it, against the budget, from the `datasets.json` the runs
keep (so the report still reads the DB alone). Under a behaviour mixture it shows whether the cost
token saw both sides of the budget; under the expert's in-budget filter, that it saw one."""

from __future__ import annotations

import numpy as np

from reports.data import Results

BIN_KJ = 0.5
"""Histogram bin width (kJ)."""


def figure_datasets(data: dict, results: Results):
    """One panel per training scenario (`u11`, ...): episodes per energy bin, one colour per behaviour
    (a method's own colour where it has one), the budget as a red line; each title gives the share of
    episodes within the budget."""
    import matplotlib.pyplot as plt

    from reports.style import COLORS, captioned

    names = sorted(data, key=lambda k: int(k[1:]) if k[1:].isdigit() else k)
    energy = np.concatenate([np.asarray(data[k]["episode_energy_kj"], float) for k in names])
    if not len(energy):
        return None
    edges = np.arange(np.floor(energy.min()), np.ceil(energy.max()) + BIN_KJ, BIN_KJ)
    if len(edges) < 2:
        edges = np.array([energy.min() - BIN_KJ, energy.min() + BIN_KJ])
    fig, axes = plt.subplots(1, len(names), figsize=(11, 6), sharey=True, squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        part = data[name]
        spent = np.asarray(part["episode_energy_kj"], float)
        behaviours = part.get("episode_policy") or [part.get("policy", "?")] * len(spent)
        kinds = list(dict.fromkeys(behaviours))
        stacks = [spent[np.array(behaviours) == kind] for kind in kinds]
        ax.hist(stacks, bins=edges, stacked=True, label=kinds,
                color=[COLORS.get(kind, f"C{i}") for i, kind in enumerate(kinds)])
        budget = float(part["budget_kj"])
        ax.axvline(budget, color="red", linestyle="--", linewidth=1.0, label=f"budget {budget:g} kJ")
        within = float(np.mean(spent <= budget)) if len(spent) else float("nan")
        ax.set_title(f"{name}: {len(spent)} episodes, {within:.0%} in budget", fontsize=10)
        ax.set_xlabel("episode energy (kJ)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, frameon=False, loc="best")
    axes[0][0].set_ylabel("episodes")
    fig.suptitle("The offline datasets: episode energy per training scenario, by behaviour")
    captioned(fig, results, [
        "Read: the cost token can learn what a budget means only from episodes on both sides of the red "
        "line; data all to its left",
        "(the expert's in-budget episodes) teach it one side only. From the datasets' manifests, as the "
        "runs that read them recorded them."], 0.08)
    return fig
