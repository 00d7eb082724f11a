"""How the report draws a method, the same on every figure: colour-blind-safe colours fixed per method
(Okabe and Ito's eight for the paper's methods and the references, Paul Tol's muted set for the heuristics
and for variants in name order), heuristics dashed, variants dotted; which rows are variants (a row that
is not one of the base algorithms: its run's `base_algorithm` tag names another); curves that coincide
drawn once; the two-line caption of a figure page. The references (oldest-first, lower bound) are black."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np

from reports.data import Results

HEURISTICS = ("hover-oldest", "fly-oldest", "paced-oldest", "random")
COLORS = {"apdt": "#0072B2", "dt": "#E69F00", "sac-lag": "#009E73", "td3-lag": "#D55E00", "ipo": "#CC79A7",
          "hover-oldest": "#44AA99", "fly-oldest": "#999933", "paced-oldest": "#117733", "random": "#888888"}
"""Okabe-Ito blue, orange, bluish green, vermillion, reddish purple; Tol's muted teal, olive, green; grey."""
VARIANT_COLORS = ("#332288", "#CC6677", "#56B4E9", "#882255", "#DDCC77", "#AA4499", "#6699CC", "#661100")
"""Variants in name order: Tol's indigo, rose; Okabe-Ito sky blue; Tol's wine, sand, purple, medium blue,
dark brown."""
VARIANT_DASHES = (":", (0, (5, 1, 1, 1)), (0, (3, 1, 1, 1, 1, 1)))


def is_variant(algorithm: str, results: Results) -> bool:
    """A row that is not one of the base algorithms (`apdt-pointer`, `apdt-flat`, `<method>-frozen`...)."""
    return base_of(algorithm, results) != algorithm


def base_of(algorithm: str, results: Results) -> str:
    runs = [r for r in results.runs if r.algorithm == algorithm]
    return runs[0].tags.get("base_algorithm", algorithm) if runs else algorithm


def split_rows(results: Results) -> tuple[list[str], list[str]]:
    """(base rows, variant rows): the base rows in the report's order, the variants grouped by the
    algorithm they vary (in that order), so that a panel holds related rows."""
    rows = results.algorithms()
    variants = [a for a in rows if is_variant(a, results)]
    base = [a for a in rows if a not in variants]
    order = {name: i for i, name in enumerate(base)}
    variants.sort(key=lambda a: (order.get(base_of(a, results), len(order)), rows.index(a)))
    return base, variants


def style(algorithm: str, results: Results | None = None) -> dict:
    """Line style of a method: its fixed colour; heuristics dashed; variants (drawn on panels of their
    own) solid, in name order."""
    if algorithm in COLORS:
        dashed = algorithm in HEURISTICS
        return {"color": COLORS[algorithm], "linestyle": "--" if dashed else "-",
                "linewidth": 1.2 if dashed else 1.8}
    variants = sorted(a for a in (results.algorithms() if results else []) if a not in COLORS)
    index = variants.index(algorithm) if algorithm in variants else 0
    turn, place = divmod(index, len(VARIANT_COLORS))  # past eight variants: the colours again, dashed
    return {"color": VARIANT_COLORS[place], "linewidth": 1.8,
            "linestyle": "-" if turn == 0 else VARIANT_DASHES[(turn - 1) % len(VARIANT_DASHES)]}


def label(algorithm: str, results: Results) -> str:
    """Legend name; the pointer head is this suite's extension, not the paper's, and says so."""
    runs = [r for r in results.runs if r.algorithm == algorithm]
    pointer = bool(runs) and runs[0].config.get("config", {}).get("user_head") == "pointer"
    return f"{algorithm} (extension)" if pointer else algorithm


def coinciding(curves: dict[str, np.ndarray]) -> list[list[str]]:
    """Names grouped by equal curves (to 1e-9), in the given order: each group is drawn once."""
    groups: list[list[str]] = []
    for name, curve in curves.items():
        for group in groups:
            other = curves[group[0]]
            if len(other) == len(curve) and np.allclose(other, curve, rtol=1e-9, atol=1e-9):
                group.append(name)
                break
        else:
            groups.append([name])
    return groups


SMOKE_NOTE = ("SMOKE PROFILE: a pipeline check with toy budgets; its numbers mean nothing about the paper's "
              "claims.")
"""How many seeds and episodes ran is said by the report's first line (`reports.summary`), from the runs."""


def joined(names: Sequence[str], per_line: int = 2) -> str:
    """Names of coinciding curves as one legend entry, a few to a line: "a = b =\\nc"."""
    parts = [" = ".join(names[i:i + per_line]) for i in range(0, len(names), per_line)]
    return " =\n".join(parts)


def caption(fig: plt.Figure, lines: Sequence[str], smoke: bool = False) -> None:
    """What to read from the figure, in two lines at its foot (and, for the smoke profile, that its
    numbers mean nothing)."""
    text = list(lines) + ([SMOKE_NOTE] if smoke else [])
    width = int(fig.get_figwidth() * 72 / (9 * 0.55))  # characters of 9 pt text across the figure
    text = [part for line in text for part in textwrap.wrap(line, width)]
    fig.text(0.01, 0.01, "\n".join(text), fontsize=9, va="bottom", ha="left",
             color="black", linespacing=1.4)


def captioned(fig: plt.Figure, results: Results, lines: Sequence[str], bottom: float) -> None:
    """`caption` (smoke-marked as the results are) and the layout above the caption's `bottom` share."""
    caption(fig, lines, is_smoke(results))
    fig.tight_layout(rect=(0, bottom, 1, 1))


def is_smoke(results: Results) -> bool:
    return bool(results.runs) and results.runs[0].tags.get("profile") == "smoke"
