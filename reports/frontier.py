"""The reward-cost frontier (C9, beyond the paper): one pre-trained APDT deployed at several initial
cost-to-go targets C(1) (`target_cost`, fractions of the budget; rows `<row>-c<target>`), each target's
final energy against its final AoI, beside the heuristics and the budget; and DT deployed at several
return targets R(1) (`target_return`, multiples of its rule's; rows `<row>-r<target>`), which shows what
a return target alone does to the energy."""

from __future__ import annotations

import numpy as np
from scipy.stats import spearmanr

from apdt.metrics import final_window
from apdt.registry import FRONTIER_KNOBS, frontier_row
from reports.data import Results


def final_energy(run) -> float:
    energy = run.curves["energy_kj"]
    return float(energy[-final_window(len(energy)):].mean())


def targets_of(results: Results, row: str, density: float, knob: str = "target_cost") -> dict[float, str]:
    """target -> frontier row name, for the targets of `knob` at which `row` ran at `density`."""
    found = {}
    for algorithm in results.algorithms():
        runs = results.select(algorithm, density)
        target = runs[0].config.get("config", {}).get(knob, 0.0) if runs else 0.0
        if target and algorithm == frontier_row(row, target, knob):
            found[float(target)] = algorithm
    return dict(sorted(found.items()))


STEER_SHARE = 0.5
"""A seed's final energy must spread over at least this share of the targets' energy range for its rank
correlation to count; below it the target steers nothing (0): a monotone drift of a few joules is not a
cost token meeting budgets."""


def rank_correlations(results: Results, row: str, density: float) -> dict[int, float]:
    """seed -> Spearman correlation between target and final energy over the row's targets, 0 where the
    final energy spreads over less than STEER_SHARE of the targets' range (the target steers nothing)."""
    targets = targets_of(results, row, density)
    per_seed: dict[int, dict[float, float]] = {}
    for target, name in targets.items():
        for run in results.select(name, density):
            per_seed.setdefault(run.seed, {})[target] = final_energy(run)
    out = {}
    budget = results.budget_kj()
    wanted = STEER_SHARE * (max(targets, default=0.0) - min(targets, default=0.0)) * budget
    for seed, energy in per_seed.items():
        if len(energy) == len(targets) >= 2:
            values = [energy[t] for t in targets]
            out[seed] = (0.0 if np.ptp(values) < max(wanted, 1e-12)
                         else float(spearmanr(list(targets), values)[0]))
    return out


def points(results: Results, row: str, density: float, knob: str = "target_cost"
           ) -> list[tuple[float, float, float]]:
    """(target, final energy kJ, final AoI), means over seeds, per target."""
    out = []
    for target, name in targets_of(results, row, density, knob).items():
        runs = results.select(name, density)
        out.append((target, float(np.mean([final_energy(r) for r in runs])),
                    float(np.mean([r.summary["final_aoi"] for r in runs]))))
    return out


def frontier_rows(results: Results, density: float, knob: str = "target_cost") -> list[str]:
    """The rows deployed at 2 or more targets of `knob`."""
    return [a for a in results.algorithms() if len(targets_of(results, a, density, knob)) >= 2]


HUDDLE = 0.02
"""A row whose points all lie within this share of the panel's width and height is drawn as one place:
its targets get one label ("0.8-1.2") instead of one at each end."""

_HUDDLE_OFFSETS = ((6, 6), (6, -12), (-34, 6), (-34, -12))
"""Where the label of the 1st, 2nd, ... huddled row of a panel sits (points from its mean; a 5th takes
the 1st's again): rows that steer nothing often sit on top of each other (`apdt` and `apdt-no-cost`), so
their labels go to different corners."""


def _label_targets(ax, drawn: list[tuple[list[tuple[float, float, float]], str]]) -> None:
    """Label each row's two end targets, or, for a row whose points huddle in one place, its target
    range once, at the next of the _HUDDLE_OFFSETS corners. Called once every panel is drawn: the panels
    share the AoI axis, so its range is final only then."""
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    huddled = 0
    for pts, color in drawn:
        energy, aoi = [p[1] for p in pts], [p[2] for p in pts]
        if np.ptp(energy) <= HUDDLE * (x1 - x0) and np.ptp(aoi) <= HUDDLE * (y1 - y0):
            offset = _HUDDLE_OFFSETS[huddled % len(_HUDDLE_OFFSETS)]
            huddled += 1
            ax.annotate(f"{pts[0][0]:g}-{pts[-1][0]:g}", (np.mean(energy), np.mean(aoi)),
                        textcoords="offset points", xytext=offset, fontsize=7, color=color)
            continue
        # the line runs through the targets in order, so its two ends say which way it goes
        for (target, e, a), offset in zip((pts[0], pts[-1]), ((-14, -10), (4, 4)), strict=True):
            ax.annotate(f"{target:g}", (e, a), textcoords="offset points", xytext=offset,
                        fontsize=7, color=color)


def figure_frontier(results: Results, density: float, budget_kj: float, color_of=lambda a: None,
                    heuristics: tuple[str, ...] = ("hover-oldest", "fly-oldest", "paced-oldest", "random")):
    """Final energy against final AoI, one point per target per row (its two end targets labelled, or
    its target range once where its points huddle in one place), the heuristics as single points, the
    budget as a vertical line. A row whose cost token steers spreads along the energy axis; its control
    without the token should stay in one place."""
    import matplotlib.pyplot as plt

    panels = [(knob, frontier_rows(results, density, knob)) for knob in FRONTIER_KNOBS]
    panels = [(knob, rows) for knob, rows in panels if rows]
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(11, 6), sharey=True, squeeze=False)
    labelled = []
    for ax, (knob, rows) in zip(axes[0], panels, strict=True):
        spec = FRONTIER_KNOBS[knob]
        drawn = []
        for row in rows:
            pts = points(results, row, density, knob)
            (line,) = ax.plot([p[1] for p in pts], [p[2] for p in pts], marker="o", color=color_of(row),
                              label=f"{row} at {spec.target} = {', '.join(f'{p[0]:g}' for p in pts)} "
                                    f"{spec.unit}")
            drawn.append((pts, line.get_color()))
        for name in heuristics:
            runs = results.select(name, density)
            if runs:
                ax.plot(np.mean([final_energy(r) for r in runs]),
                        np.mean([r.summary["final_aoi"] for r in runs]),
                        marker="s", linestyle="none", color=color_of(name) or "gray", label=name)
        ax.axvline(budget_kj, color="red", linestyle="--", linewidth=1.0, label=f"budget {budget_kj:g} kJ")
        labelled.append((ax, drawn))
        ax.set(xlabel="final energy per episode (kJ, last 10 %, mean over seeds)", title=spec.panel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, frameon=False, loc="best")
    for ax, drawn in labelled:
        _label_targets(ax, drawn)
    axes[0][0].set_ylabel("final AoI")
    fig.suptitle(f"Reward-cost frontier at rho = {density:g}: one pre-trained model per row, several targets")
    from reports.style import captioned

    captioned(fig, results, [
        "Read: a row whose cost token steers moves right as its target C(1) (x budget) grows, and stays left "
        "of the budget (red) when asked to;",
        "apdt-no-cost (no token) should not move; DT (right panel) aims only at a return. Each row's end "
        "targets are labelled, or its range where it stays in one place.",
        "C9: the rank correlation of target and final energy."], 0.1)
    return fig
