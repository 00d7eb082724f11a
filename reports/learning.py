"""Whether runs learn online (docs/protocol.md §5.3): the share of each row's runs that improve, the
false-positive floor the rule must meet on rows that cannot learn, and each method's online effect
against its frozen control, per density."""

from __future__ import annotations

import numpy as np

from apdt.registry import FROZEN_SUFFIX
from reports.data import Results
from reports.stats import paired_ci

STATIONARY = ("hover-oldest", "fly-oldest", "paced-oldest", "random")
"""Rows whose policy does not change with what it meets online (besides every `-frozen` row)."""
FLOOR = 0.95
"""The share of a stationary row's runs per density that must read `improved = 0`."""


def stationary(results: Results, algorithm: str) -> bool:
    """A frozen control, or a row whose class (its runs' `base_algorithm` tag) is a stationary policy."""
    bases = {r.tags.get("base_algorithm", r.algorithm) for r in results.runs if r.algorithm == algorithm}
    return algorithm.endswith(FROZEN_SUFFIX) or bool(bases & set(STATIONARY))


def improving_share(results: Results, algorithm: str, density: float) -> float:
    """The share of a row's runs at `density` whose own episodes improve (`improved`); NaN without it."""
    flags = results.summary("improved", algorithm, density)
    return float(np.mean(flags)) if len(flags) and np.all(np.isfinite(flags)) else float("nan")


def false_positives(results: Results) -> list[str]:
    """'<row> at rho = <d>: k of n runs improve' for every stationary row and density above the floor's
    share (a run without `improved`, logged before protocol 4, counts as a failure of the check)."""
    out = []
    for algorithm in results.algorithms():
        if not stationary(results, algorithm):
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
            value, low, high, seeds = paired_ci(
                lambda s, a=algorithm, f=frozen, x=d: 1.0 - s[(a, x)] / s[(f, x)], strata)
            share, control = improving_share(results, algorithm, d), improving_share(results, frozen, d)
            rows.append([f"{d:g}", algorithm, str(seeds),
                         f"{np.mean(results.summary('final_aoi', algorithm, d)):.3f}",
                         f"{np.mean(results.summary('final_aoi', frozen, d)):.3f}",
                         f"{value:.3f} [{low:.3f}, {high:.3f}]", f"{share:.0%} ({control:.0%})"])
    return rows


ONLINE_EFFECT_HEADER = ["rho", "method", "seeds", "final AoI", "frozen", "online effect [95 % CI]",
                        "runs improving (frozen)"]


def figure_online_effect(results: Results, density: float, color_of=lambda algorithm: None):
    """Fig. 3's learning panel: for each learned method with a frozen control, AoI over the oldest-first
    reference per online episode (mean over seeds, 95 % band), learning solid and frozen dashed, on the
    same users. Where the two lines part, learning online did something; where they run together, the
    method's online phase changed nothing. `color_of(method)`: the report's colour of a method."""
    import matplotlib.pyplot as plt

    from reports.stats import mean_band

    methods = [a for a in results.algorithms()
               if results.select(a, density) and results.select(a + FROZEN_SUFFIX, density)]
    if not methods:
        return None
    cols = min(3, len(methods))
    rows = (len(methods) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.3 * cols, 3.2 * rows + 0.8), squeeze=False,
                             sharex=True)
    for ax, method in zip(axes.flat, methods, strict=False):
        for name, style in ((method, "-"), (method + FROZEN_SUFFIX, "--")):
            runs = results.select(name, density)
            series = [r.curves["aoi"] / np.maximum(r.curves["oldest_first_aoi"], 1e-9) for r in runs]
            length = min(len(v) for v in series)
            mean, low, high = mean_band(np.stack([v[:length] for v in series]))
            x = np.arange(1, length + 1)
            (line,) = ax.plot(x, mean, linestyle=style, color=color_of(method), linewidth=1.4,
                              label=f"{'frozen control' if name != method else 'learning online'} "
                                    f"(n={len(runs)})")
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
        ax.set_title(method, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, frameon=False)
    for ax in axes.flat[len(methods):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("online episode")
    for ax in axes[:, 0]:
        ax.set_ylabel("AoI / oldest-first reference")
    fig.suptitle(f"Fig. 3, learning panel: each method learning online against its frozen control at rho = "
                 f"{density:g} (same pre-trained model, same users)", fontsize=11)
    from reports.style import captioned

    captioned(fig, results, [
        "Read: where a method's solid line (learning online) falls below its dashed one (the same "
        "model with learning off), learning online paid; where they run together, the online",
        "phase changed nothing; above, learning made it worse. C0 reads the final 10 % of "
        "episodes, paired over seeds. Bands: 95 % bootstrap over seeds."], 0.1)
    return fig
