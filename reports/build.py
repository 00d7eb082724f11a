"""`apdt report`: the PDF, PNGs and tables of one experiment, from the results DB alone (docs/protocol.md §7).

Rebuilt from the same DB the files are byte-identical: fixed bootstrap seeds, sorted runs, no dates in
the PDF metadata, the Agg backend.
"""

from __future__ import annotations

import csv
import io
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
# a report holds all its pages until every one is built (an error writes no half a PDF), then saves and
# closes each: so more than matplotlib's 20 open figures is by design, not a leak to warn a user about
matplotlib.rcParams["figure.max_open_warning"] = 0
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from apdt.results import ResultsDB  # noqa: E402
from apdt.wording import count  # noqa: E402
from reports.claims import COLUMNS, Claim, claims  # noqa: E402
from reports.controls import (  # noqa: E402
    CONTROL_TOLERANCE,
    MODEL_HEADER,
    controls,
    model_controls,
    sequence_stacks,
)
from reports.controls import HEADER as CONTROL_HEADER  # noqa: E402
from reports.data import ReportError, Results, attention, dataset_episodes, load  # noqa: E402
from reports.data_page import figure_datasets  # noqa: E402
from reports.frontier import figure_frontier  # noqa: E402
from reports.learning import (  # noqa: E402
    ONLINE_EFFECT_HEADER,
    false_positives,
    figure_online_effect,
    online_effect_rows,
)
from reports.pretraining import PLATEAU_HEADER, figure_pretraining, plateau_rows  # noqa: E402
from reports.stats import bootstrap_ci, iqm, mean_band, paired_ci  # noqa: E402
from reports.style import (  # noqa: E402
    SMOKE_NOTE,
    caption,
    coinciding,
    is_smoke,
    joined,
    label,
    split_rows,
    style,
)
from reports.summary import verdict_summary  # noqa: E402
from reports.tables import keep_together, table_pages  # noqa: E402

__all__ = ["ReportError", "build_report"]

PDF_METADATA = {"CreationDate": None, "ModDate": None, "Producer": "apdt-bench", "Creator": "apdt report"}
PNG_METADATA = {"Software": None}
REFERENCES = (("oldest_first_aoi", ":", "oldest-first reference"), ("lower_bound_aoi", "-.",
                                                                    "lower bound (provable)"))
MAX_VARIANTS_PER_PANEL = 6


def _fig3_density(results: Results) -> float:
    wanted = float(results.runs[0].config.get("fig3_density", 20.0))
    densities = results.densities()
    return wanted if wanted in densities else min(densities, key=lambda d: abs(d - wanted))


def _integer_episodes(ax) -> None:
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))


Band = tuple[np.ndarray, np.ndarray, np.ndarray, int]
"""(mean, low, high, seeds) per episode."""


def _bands(results: Results, density: float, rows: Sequence[str], values) -> dict[str, Band]:
    """Mean over seeds and its 95 % band per episode of each row; `values(run)` per episode."""
    out = {}
    for algorithm in rows:
        runs = results.select(algorithm, density)
        if runs:
            series = [values(r) for r in runs]
            length = min(len(v) for v in series)
            out[algorithm] = (*mean_band(np.stack([v[:length] for v in series])), len(runs))
    return out


def _reference_bands(results: Results, density: float, ratio: bool) -> dict[str, Band]:
    """The oldest-first reference and the provable lower bound per episode (the same users for all)."""
    runs = [r for r in results.runs if r.density == density]
    out = {}
    for key, _, name in REFERENCES:
        series = [r.curves[key] / (np.maximum(r.curves["oldest_first_aoi"], 1e-9) if ratio else 1.0)
                  for r in runs if len(r.curves.get(key, ()))]
        if series:
            length = min(len(v) for v in series)
            mean = np.mean([v[:length] for v in series], axis=0)
            out[name] = (mean, mean, mean, 0)
    return out


def _draw_bands(ax, results: Results, bands: dict[str, Band], groups: list[list[str]]) -> None:
    """One line per group of coinciding curves (labelled with every member), its band shaded; the
    references black."""
    references = {name: style for _, style, name in REFERENCES}
    for group in groups:
        present = [name for name in group if name in bands]
        if not present:
            continue
        mean, low, high, _ = bands[present[0]]
        methods = [n for n in present if n not in references]
        names = [label(n, results) if n in methods else n for n in present]
        x = np.arange(1, len(mean) + 1)
        if methods:
            look = style(methods[0], results)
            if len(present) > 1:
                look = {**look, "linewidth": look["linewidth"] + 1.2, "alpha": 0.85}
            (line,) = ax.plot(x, mean, label=joined(names), **look)
            ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
        else:
            ax.plot(x, mean, color="black", linestyle=references[present[0]], linewidth=1.0,
                    label=joined(names))
    ax.grid(alpha=0.3)
    _integer_episodes(ax)


def _panel_rows(results: Results, density: float | None = None) -> list[tuple[str, list[str]]]:
    """(title, rows) of each panel row of a figure: the base algorithms, then the variants (rows that are
    not one of the base algorithms) on panels of their own, grouped by what they vary, a few to a panel;
    `density`: only the rows that ran there."""
    base, variants = split_rows(results)
    if density is not None:
        base = [a for a in base if results.select(a, density)]
        variants = [a for a in variants if results.select(a, density)]
    panels = [("the methods", base)] if base else []
    for start in range(0, len(variants), MAX_VARIANTS_PER_PANEL):
        panels.append(("variants", variants[start:start + MAX_VARIANTS_PER_PANEL]))
    return panels


def _seeds(bands: dict[str, Band]) -> str:
    """How many seeds the curves average: "5 seeds", or "1-5 seeds" where rows differ."""
    counts = sorted({band[3] for band in bands.values() if band[3]})
    if not counts:
        return "no seeds"
    return count(counts[0], "seed") if len(counts) == 1 else f"{counts[0]}-{counts[-1]} seeds"


def _grouped(bands: dict[str, Band]) -> list[list[str]]:
    return coinciding({name: band[0] for name, band in bands.items()})


def _legend(ax) -> None:
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)


def figure_fig3(results: Results, density: float):
    """Fig. 3 as the paper draws it (AoI per episode) and as AoI over the oldest-first reference per
    episode: every method meets the same users at a seed, so the ratio removes the population's noise
    and shows learning. The variants are on a row of panels of their own; curves that coincide (the
    oldest-first heuristics under `binding`, which are the reference there) are one line."""
    panels = _panel_rows(results, density)
    fig, axes = plt.subplots(len(panels), 2, figsize=(15, 0.6 + 4.6 * len(panels)), squeeze=False)
    for (title, rows), (left, right) in zip(panels, axes, strict=True):
        aoi = {**_bands(results, density, rows, lambda r: r.curves["aoi"]),
               **_reference_bands(results, density, ratio=False)}
        ratio = {**_bands(results, density, rows,
                          lambda r: r.curves["aoi"] / np.maximum(r.curves["oldest_first_aoi"], 1e-9)),
                 **_reference_bands(results, density, ratio=True)}
        groups = _grouped(aoi)  # the same grouping on both panels
        _draw_bands(left, results, aoi, groups)
        _draw_bands(right, results, ratio, groups)
        left.set(xlabel="online episode", ylabel="episode mean AoI (mean over seeds, 95 % band)",
                 title=f"Fig. 3, rho = {density:g}, {title}: AoI per episode ({_seeds(aoi)})")
        right.set(xlabel="online episode", ylabel="AoI / oldest-first reference",
                  title="the same over each episode's oldest-first reference")
        _legend(right)
    caption(fig, ["Read: how each method's AoI moves over the online episodes (left) and how far it stays "
                  "above the oldest-first reference, which serves the oldest user every slot (right; 1 = "
                  "the reference,",
                  "lower is better). A line named with several methods is their common curve: they coincide "
                  "episode for episode. Bands: 95 % bootstrap over seeds."], is_smoke(results))
    fig.tight_layout(rect=(0, 0.08 if len(panels) == 1 else 0.05, 1, 1))
    return fig


def figure_energy(results: Results, density: float, budget: float):
    """Energy per episode against the budget, a panel per group of rows, and a panel of the Lagrange
    multipliers per episode of the rows that have one (the DRL methods: what their constraint does)."""
    panels = _panel_rows(results, density)
    multipliers = [a for a in results.algorithms()
                   if any(len(r.curves.get("lambda", ())) for r in results.select(a, density))]
    total = len(panels) + bool(multipliers)
    columns, lines = min(2, total), -(-total // 2)
    fig, axes = plt.subplots(lines, columns, figsize=(7.5 * columns, 0.8 + 5.0 * lines), squeeze=False)
    for ax in axes.flat[total:]:
        ax.set_visible(False)
    if multipliers:
        ax = axes.flat[len(panels)]
        bands = _bands(results, density, multipliers, lambda r: r.curves["lambda"])
        _draw_bands(ax, results, bands, _grouped(bands))
        ax.set(xlabel="online episode", ylabel="Lagrange multiplier (mean over seeds, 95 % band)",
               title=f"The DRL rows' multipliers, rho = {density:g} ({_seeds(bands)})")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=8, frameon=False)
    for (title, rows), ax in zip(panels, axes.flat, strict=False):
        bands = _bands(results, density, rows, lambda r: r.curves["energy_kj"])
        _draw_bands(ax, results, bands, _grouped(bands))
        ax.axhline(budget, color="red", linestyle=":", label=f"budget {budget:g} kJ")
        ax.set(xlabel="online episode", ylabel="episode energy (kJ, mean over seeds, 95 % band)",
               title=f"Energy per episode, rho = {density:g}, {title} ({_seeds(bands)})")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, fontsize=8, frameon=False)
    caption(fig, ["Read: each method's energy per episode against the budget (red): a line above it breaks "
                  "the budget in that episode; a multiplier above 0 is the constraint pushing back.",
                  "Under `binding` hovering meets the budget at the AoI floor, so meeting it costs no AoI; "
                  "bands: 95 % bootstrap over seeds."], is_smoke(results))
    fig.tight_layout(rect=(0, 0.08 / lines, 1, 1))
    return fig


def _density_axis(ax, densities: list[float]) -> None:
    """Ticks at the densities that ran, the axis a little wider than their span."""
    pad = max(1.0, 0.06 * (max(densities) - min(densities)))
    ax.set_xlim(min(densities) - pad, max(densities) + pad)
    ax.set_xticks(densities, [f"{d:g}" for d in densities])


def figure_density(results: Results):
    """Fig. 4 in both readings: the online phase's final AoI and the evaluation episodes' AoI; the
    variants on a row of panels of their own; points that coincide at every density drawn once."""
    densities = results.densities()
    panels = _panel_rows(results)
    fig, axes = plt.subplots(len(panels), 2, figsize=(15, 0.8 + 4.6 * len(panels)), sharey="row",
                             squeeze=False)
    for (title, rows), row_axes in zip(panels, axes, strict=True):
        for ax, key, reading in ((row_axes[0], "final_aoi", "final AoI of the online phase (the paper's)"),
                                 (row_axes[1], "eval_aoi", "evaluation: learning off, deterministic")):
            points = {}
            for algorithm in rows:
                ys, lows, highs = [], [], []
                for d in densities:
                    values = results.summary(key, algorithm, d)
                    values = values[np.isfinite(values)]
                    low, high = (bootstrap_ci(lambda s, k=(algorithm, d): s[k], {(algorithm, d): values})
                                 if len(values) else (np.nan, np.nan))
                    ys.append(float(iqm(values)) if len(values) else np.nan)
                    lows.append(low), highs.append(high)
                if np.isfinite(ys).any():
                    points[algorithm] = (np.array(ys), np.array(lows), np.array(highs))
            for group in coinciding({a: np.nan_to_num(p[0], nan=-1.0) for a, p in points.items()}):
                ys, lows, highs = points[group[0]]
                look = style(group[0], results)
                if len(group) > 1:
                    look = {**look, "linewidth": look["linewidth"] + 1.2, "alpha": 0.85}
                err = np.maximum(np.array([ys - lows, highs - ys]), 0)
                ax.errorbar(densities, ys, yerr=np.nan_to_num(err), marker="o", capsize=3,
                            label=joined([label(a, results) for a in group]), **look)
            for ref, line_style, name in REFERENCES:
                level = [np.mean([r.curves[ref].mean() for r in results.runs if r.density == d
                                  and len(r.curves.get(ref, ()))] or [np.nan]) for d in densities]
                ax.plot(densities, level, color="black", linestyle=line_style, marker="x", linewidth=1.0,
                        label=name)
            ax.set(xlabel="user density rho", title=f"Fig. 4, {title}: {reading}")
            ax.grid(alpha=0.3)
            _density_axis(ax, densities)
        row_axes[0].set_ylabel("AoI (IQM over seeds, 95 % CI)")
        _legend(row_axes[1])
    caption(fig, ["Read: how each method's AoI grows with the user density rho, against the oldest-first "
                  "reference and the provable lower bound (black); lower is better.",
                  "Left: the last online episodes, as the paper reads it; right: the evaluation episodes "
                  "with learning off. Error bars: 95 % bootstrap CI over seeds."], is_smoke(results))
    fig.tight_layout(rect=(0, 0.08 if len(panels) == 1 else 0.05, 1, 1))
    return fig


def figure_attention(weights: np.ndarray, meta: dict):
    fig, ax = plt.subplots(figsize=(11, 6.5))
    present = np.nonzero(weights.sum(axis=0) > 0)[0]
    shown = weights[:, : (present.max() + 1 if len(present) else 1)]
    image = ax.imshow(shown.T, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest")
    fig.colorbar(image, ax=ax, label="pooling weight")
    ax.set(xlabel="slot of the episode", ylabel="user row (arrival order)",
           title=f"APDT attention pooling, one episode ({meta['algorithm']}, seed {meta['seed']}, "
                 f"run {meta['run_id'][:8]})")
    caption(fig, ["What it shows: the pooling weight APDT gives each present user (row k: the k-th present "
                  "user in order of arrival) at each slot of its last online episode.",
                  "Read: a column sums to 1; an even column attends to all present users alike, one bright "
                  "cell to a single user; rows above the users present are 0."], meta.get("smoke", False))
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    return fig


def _fmt(value: float, digits: int = 3) -> str:
    return "nan" if not np.isfinite(value) else f"{value:.{digits}f}"


def claims_rows(table: list[Claim]) -> list[list[str]]:
    return [[c.id, c.claim, c.measured_as, c.claimed, _fmt(c.value), _fmt(c.low), _fmt(c.high),
             c.direction, c.verdict, str(c.seeds), c.note] for c in table]


def _with_ci(values: np.ndarray, key: tuple[str, float]) -> str:
    values = values[np.isfinite(values)]
    if not len(values):
        return "n/a"
    low, high = bootstrap_ci(lambda s: s[key], {key: values})
    return f"{_fmt(float(iqm(values)))} [{_fmt(low)}, {_fmt(high)}]"


def density_rows(results: Results) -> list[list[str]]:
    rows = []
    for d in results.densities():
        for algorithm in results.algorithms():
            runs = results.select(algorithm, d)
            if not runs:
                continue
            cells = [f"{d:g}", algorithm, str(len(runs))]
            for key in ("final_aoi", "eval_aoi", "final_violation_rate", "convergence_episode"):
                cells.append(_with_ci(results.summary(key, algorithm, d), (algorithm, d)))
            cells += [_fmt(results.final_mean("oldest_first_aoi", algorithm, d)),
                      _fmt(results.final_mean("lower_bound_aoi", algorithm, d)),
                      _fmt(results.final_mean("energy_kj", algorithm, d), 2),
                      _fmt(results.final_mean("oldest_choice_fraction", algorithm, d), 2),
                      _fmt(results.final_mean("repeat_choice_fraction", algorithm, d), 2),
                      _fmt(np.mean([r.summary.get("run_wall_s", np.nan) for r in runs]), 1)]
            rows.append(cells)
    return rows


def _reference_row(name: str, names: list[str]) -> str | None:
    """The row a variant modifies: the longest other row name it extends by '-suffix'."""
    parents = [other for other in names if other != name and name.startswith(other + "-")]
    return max(parents, key=len) if parents else None


def ablation_rows(results: Results, density: float) -> list[list[str]]:
    """Each variant against the row it modifies, paired by seed: 1 - AoI(reference) / AoI(variant) > 0
    when the reference (with the mechanism the variant changes) has the lower AoI."""
    rows = []
    names = [a for a in results.algorithms() if results.select(a, density)]
    for name in names:
        reference = _reference_row(name, names)
        if reference is None:
            continue
        for key in ("final_aoi", "eval_aoi"):
            strata = {(a, density): results.by_seed(key, a, density) for a in (reference, name)}
            value, low, high, seeds = paired_ci(
                lambda s, r=reference, n=name: 1.0 - s[(r, density)] / s[(n, density)], strata)
            rows.append([name, reference, key, _fmt(value), f"[{_fmt(low)}, {_fmt(high)}]", str(seeds)])
    return rows


CLAIM_HEADER = list(COLUMNS)
CLAIM_WIDTHS = [10, 18, 18, 10, 6, 6, 6, 10, 12, 5, 32]
SUMMARY_HEADER = ["id", "claim", "value", "low", "high", "direction", "verdict", "seeds"]
SUMMARY_WIDTHS = [4, 60, 7, 7, 7, 14, 14, 5]
DENSITY_HEADER = ["rho", "algorithm", "seeds", "final_aoi IQM [CI]", "eval_aoi IQM [CI]",
                  "final_violation_rate [CI]", "convergence_episode [CI]", "oldest-first ref",
                  "lower bound",
                  "final energy kJ", "oldest chosen", "just-served chosen", "wall s"]
DENSITY_COLUMNS = [
    ("rho", "rho", 4), ("row", "the algorithm or variant", 14), ("n", "seeds", 2),
    ("final AoI [CI]", "final_aoi, the mean AoI of the online phase's last 10 % of episodes, IQM over seeds "
                       "[95 % CI]", 17),
    ("eval AoI [CI]", "eval_aoi, the same over the evaluation episodes (learning off)", 17),
    ("violation [CI]", "final_violation_rate, the share of those last episodes over the budget", 15),
    ("converged [CI]", "convergence_episode, the episode at which an improving run settles (0 for a run "
                       "that does not improve)", 17),
    ("ref", "the oldest-first reference's AoI (mean over the last 10 % of episodes)", 6),
    ("bound", "the provable lower bound's AoI (the same)", 6), ("kJ", "energy per episode (the same)", 6),
    ("oldest", "share of slots serving the oldest user", 6),
    ("repeat", "share of slots serving the user served the slot before", 6),
    ("wall s", "wall seconds of the run", 6)]
"""The per-density table on the page: (short header, what it is, width); the CSV and Markdown files keep
DENSITY_HEADER's full names."""
ABLATION_HEADER = ["row", "reference", "metric", "1 - reference / row", "95% CI", "seeds"]
ABLATION_WIDTHS = [28, 24, 10, 20, 20, 6]


def _csv(path: Path, header: list[str], rows: list[list[str]]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    path.write_text(buffer.getvalue())


def _markdown(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell.replace("|", "/") for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def left_out_line(results: Results) -> list[str]:
    """The rows in the DB that the sweep file no longer lists, in a line (none: no line)."""
    if not results.left_out:
        return []
    return ["left out, rows the sweep file no longer lists (their runs stay in the DB): "
            + ", ".join(f"{row} ({count} runs)" for row, count in results.left_out.items())]


def dirty_line(results) -> str:
    """Whether any run came from a tree with uncommitted changes (its `git_dirty` tag)."""
    flags = [r.tags.get("git_dirty") for r in results.runs]
    dirty = sum(flag == "1" for flag in flags)
    if dirty:
        return f"{dirty} of {len(flags)} runs were made from a tree with uncommitted changes"
    if any(flag is None or flag == "unknown" for flag in flags):
        return "not recorded for every run (runs made before the tag existed)"
    return "none"


def provenance(results: Results, uri: str) -> list[str]:
    """A few lines: what ran, from which code, on which data."""
    tags = results.runs[0].tags
    data = results.runs[0].config.get("data", {})
    lines = [f"experiment {results.experiment}: {len(results.runs)} FINISHED runs "
             f"(failed, killed and running runs are left out); profile {tags.get('profile')}, preset "
             f"{tags.get('preset')}, sweep file {tags.get('sweep_file')}",
             f"git sha(s): {', '.join(sorted({r.git_sha for r in results.runs}))}; uncommitted changes: "
             f"{dirty_line(results)}; results DB: {uri}",
             *left_out_line(results),
             (f"expert data: {data.get('expert', '?')}, {data.get('expert_steps', '?')} slots per training "
              f"scenario, users {data.get('users', '?')}; datasets " + ", ".join(
                  f"{k[15:]} {v[:12]}" for k, v in sorted(tags.items()) if k.startswith("dataset_sha256."))
              if any(r.tags.get("expert_sha256", "none") != "none" for r in results.runs)
              else "expert data: none (no row learns from datasets)"),
             f"tuned values: {tags.get('tuned', 'not recorded')}",
             "versions: " + ", ".join(f"{k[8:]} {v}" for k, v in sorted(tags.items())
                                      if k.startswith("version."))]
    if results.duplicates:
        lines.append(f"{len(results.duplicates)} runs superseded by a newer run of the same cell are left "
                     "out (appendix)")
    return lines


def run_rows(results: Results) -> list[list[str]]:
    return [[r.run_id, r.algorithm, f"{r.density:g}", str(r.seed), r.config_hash,
             r.tags.get("pretrain_key", "")] for r in results.runs]


def sensitivity_rows(results: Results, density: float) -> list[list[str]]:
    """On oracle data: each sequence model's AoI against the oracle that made its data and the bound."""
    expert = results.runs[0].config.get("data", {}).get("expert")
    oracle = results.final_mean("aoi", expert, density) if results.select(expert, density) else float("nan")
    rows = []
    for name in results.algorithms():
        runs = results.select(name, density)
        if not runs or runs[0].tags.get("base_algorithm") not in ("apdt", "dt"):
            continue
        final = float(iqm(results.summary("final_aoi", name, density)))
        reference = results.final_mean("oldest_first_aoi", name, density)
        rows.append([name, _fmt(final), _with_ci(results.summary("eval_aoi", name, density), (name, density)),
                     _fmt(oracle), _fmt(final / oracle if oracle else float("nan"), 2),
                     _fmt(final / reference, 2), str(len(runs))])
    return rows


SENSITIVITY_HEADER = ["row", "final_aoi", "eval_aoi [CI]", "oracle's AoI", "/ oracle", "/ oldest-first",
                      "seeds"]
SENSITIVITY_WIDTHS = [28, 10, 24, 12, 9, 13, 6]
HEURISTIC_EXPERTS = ("hover-oldest", "fly-oldest", "paced-oldest", "random")


FIGURES = ("fig3", "learning", "pretraining", "energy", "data", "frontier", "fig4", "attention")
"""The figure pages also written as PNG (and published)."""
ONLINE_EFFECT_WIDTHS = [5, 14, 6, 10, 10, 26, 18]


def build_report(root: Path, experiment: str, log: Callable[[str], None] = print,
                 rows: Sequence[str] | None = None, results: Results | None = None) -> Path:
    """Write <root>/reports/<experiment>/{report.pdf, *.png, claims.csv, claims.md, per_density.*}, of
    the rows `rows` (the sweep file's algorithms; None: every row in the DB); `results`: those already
    read from the DB (the caller's `load`), so they are not read twice."""
    db = ResultsDB.at(root)
    results = load(db, experiment, rows) if results is None else results
    out = Path(root).resolve() / "reports" / experiment
    out.mkdir(parents=True, exist_ok=True)
    d3 = _fig3_density(results)
    # an embedded DB is named relative to the results folder: a moved or copied folder gives the same PDF
    default = f"sqlite:///{Path(root).resolve() / 'mlflow.db'}"
    shown_uri = "mlflow.db in the results folder" if db.uri == default else db.uri
    table = claims(results, d3)
    rows = claims_rows(table)
    per_density = density_rows(results)
    ablations = ablation_rows(results, d3)
    _csv(out / "claims.csv", CLAIM_HEADER, rows)
    (out / "claims.md").write_text(f"# Claims of the paper, experiment `{experiment}`\n\n"
                                   + _markdown(CLAIM_HEADER, rows))
    _csv(out / "per_density.csv", DENSITY_HEADER, per_density)
    (out / "per_density.md").write_text(_markdown(DENSITY_HEADER, per_density))
    summary = [[c.id, c.claim, _fmt(c.value), _fmt(c.low), _fmt(c.high), c.direction, c.verdict,
                str(c.seeds)] for c in table]
    smoke = is_smoke(results)
    title = f"apdt-bench report: {experiment}" + (" (a pipeline check: its numbers mean nothing)" if smoke
                                                   else "")
    pages = [("summary", table_pages(title, SUMMARY_HEADER, summary, SUMMARY_WIDTHS,
                                     intro=([SMOKE_NOTE] if smoke else [])
                                     + verdict_summary(results, table, controls(results, d3)),
                                     footer=provenance(results, shown_uri)))]
    learning = figure_online_effect(results, d3, lambda a: style(a, results)["color"])
    frontier = figure_frontier(results, d3, results.budget_kj(), lambda a: style(a, results)["color"])
    pages += [("fig3", [figure_fig3(results, d3)])]
    pages += [("learning", [learning])] if learning is not None else []
    found = controls(results, d3)
    if found:
        cells = [c.cells(sequence_stacks(results)) for c in found]
        _csv(out / "controls.csv", CONTROL_HEADER, cells)
        (out / "controls.md").write_text(_markdown(CONTROL_HEADER, cells))
        pages += [("controls", table_pages(
            f"Positive controls: each control against its teacher, rho = {d3:g}", CONTROL_HEADER, cells,
            [15, 8, 12, 4, 7, 7, 6, 7, 7, 6, 5, 7, 7],
            legend=["Evaluation episodes, mean over the seeds both ran. A control passes when its AoI and "
                    f"energy are both within {CONTROL_TOLERANCE:.0%} of its teacher's; a claim that reads DT "
                    "or APDT names each failing control in its note, apart where no DT or APDT row here uses "
                    "the control's stack. A pass shows learning only where hover-oldest on the same "
                    "seeds would fail the same test (last column: where it would pass, the notes say the "
                    "control cannot tell). The cost-conditioned cloner (bc-cost), "
                    "C9's control, is read in C9's note and on the frontier page."]))]
    else:
        for stale in ("controls.csv", "controls.md"):
            (out / stale).unlink(missing_ok=True)
    themselves = [c.model_cells(d) for d, c in model_controls(results)]
    if themselves:
        _csv(out / "model_controls.csv", MODEL_HEADER, themselves)
        (out / "model_controls.md").write_text(_markdown(MODEL_HEADER, themselves))
        pages += [("model_controls", table_pages(
            "Each DT and APDT model against the expert it learnt from, deployed frozen, per density",
            MODEL_HEADER, themselves, [15, 4, 8, 12, 4, 7, 7, 6, 7, 7, 6, 5, 7],
            legend=["Evaluation episodes, mean over the seeds both ran, by the positive controls' rule: "
                    f"within {CONTROL_TOLERANCE:.0%} of the teacher's AoI and energy, where hover-oldest "
                    "would not be. Read only where the data are one expert's episodes. A model that fails "
                    "here has not learnt what its data show, whatever its held-out loss; one whose held-out "
                    "loss still falls but which passes at every density has little left to gain as an "
                    "imitator of these data. The README's check reads it both ways."]))]
    else:
        for stale in ("model_controls.csv", "model_controls.md"):
            (out / stale).unlink(missing_ok=True)
    pretraining = figure_pretraining(results, d3)
    if pretraining is not None:
        plateaus = plateau_rows(results, d3)
        _csv(out / "pretraining.csv", PLATEAU_HEADER, plateaus)
        (out / "pretraining.md").write_text(_markdown(PLATEAU_HEADER, plateaus))
        pages += [("pretraining", [pretraining]), ("pretraining_table", table_pages(
            "Pre-training: where each model's held-out loss reaches its plateau", PLATEAU_HEADER, plateaus,
            [14, 5, 7, 10, 12, 12, 14]))]
    else:
        for stale in ("pretraining.csv", "pretraining.md"):
            (out / stale).unlink(missing_ok=True)
    pages += [("energy", [figure_energy(results, d3, results.budget_kj())])]
    with tempfile.TemporaryDirectory() as scratch:
        data = dataset_episodes(db, results, d3, Path(scratch))
    data_figure = figure_datasets(data, results) if data is not None else None
    pages += [("data", [data_figure])] if data_figure is not None else []
    pages += [("frontier", [frontier])] if frontier is not None else []
    pages += [
              ("fig4", [figure_density(results)]),
              ("claims", table_pages("Claims of the paper, 95 % paired jackknife-t CIs over seeds",
                                     CLAIM_HEADER, rows, CLAIM_WIDTHS, footer=_claims_footer())),
              ("per_density", table_pages(
                  "Per-density results (IQM over seeds, 95 % CI)", [c[0] for c in DENSITY_COLUMNS],
                  [[keep_together(cell) for cell in row] for row in per_density],
                  [c[2] for c in DENSITY_COLUMNS],
                  legend=["Columns: " + "; ".join(f"{short}: {what}" for short, what, _ in DENSITY_COLUMNS
                                                  if short != what)]))]
    effects = online_effect_rows(results)
    if effects:
        _csv(out / "online_effect.csv", ONLINE_EFFECT_HEADER, effects)
        (out / "online_effect.md").write_text(_markdown(ONLINE_EFFECT_HEADER, effects))
        floor = false_positives(results)
        pages.append(("online_effect", table_pages(
            "Learning online: each method against its frozen control, per density (paired over seeds)",
            ONLINE_EFFECT_HEADER, effects, ONLINE_EFFECT_WIDTHS, intro=[
                "online effect = 1 - final AoI learning / final AoI frozen (> 0: learning online lowered "
                "AoI). A run improves when its first 10 % of episodes are worse than its last 10 % beyond "
                "its own noise (docs/protocol.md §5.3).",
                "Stationary rows (heuristics, random, frozen controls) that read as improving: "
                + ("; ".join(floor) if floor else "none, at every density")])))
    if ablations:
        pages.append(("ablation", table_pages(
            f"Ablations and variants at rho = {d3:g}: each row against the row it modifies", ABLATION_HEADER,
            ablations, ABLATION_WIDTHS, intro=[
                "Paired by seed. A positive value: the reference (with the part the row changes) has the "
                "lower AoI. apdt-flat: the zero-padded flat state instead of the attention pooling (C7);",
                "apdt-no-prompt: no prompt (C8); apdt-no-cost: no cost-to-go token; -pointer rows: this "
                "suite's pointer user head instead of the paper's scalar a3 (an extension)."])))
    expert = results.runs[0].config.get("data", {}).get("expert")
    if expert in HEURISTIC_EXPERTS:
        pages.append(("sensitivity", table_pages(
            f"Data sensitivity: the sequence models on oracle data ({expert}) at rho = {d3:g}",
            SENSITIVITY_HEADER, sensitivity_rows(results, d3), SENSITIVITY_WIDTHS, intro=[
                f"Both models read the same datasets: {expert}'s demonstrations with the same action "
                "noise, no expert training. A model far above the oracle here fails for itself, not for its "
                "data."])))
    with tempfile.TemporaryDirectory() as scratch:
        found = attention(db, results, d3, Path(scratch))
    if found is not None:
        weights, meta = found
        pages.append(("attention", [figure_attention(weights, {**meta, "smoke": smoke})]))
    else:
        why = (f"no run at rho = {d3:g} kept pooling weights (an APDT row with the attention pooling); "
               "or its artifacts are not under this results folder")
        log(f"report: no attention figure: {why}")
        pages.append(("no-attention", table_pages("APDT attention pooling: not available", [""], [], [10],
                                                  intro=[why])))
    run_header = ["run id", "algorithm", "rho", "seed", "config_hash", "pretrain_key"]
    superseded = [f"superseded, left out: {', '.join(results.duplicates)}"] if results.duplicates else []
    pages.append(("runs", table_pages("Appendix: the runs", run_header, run_rows(results),
                                      [32, 26, 5, 5, 16, 16], footer=superseded)))
    pdf = out / "report.pdf"
    for name in FIGURES:  # a figure this rebuild lacks must not linger
        (out / f"{name}.png").unlink(missing_ok=True)
    if not effects:
        for stale in ("online_effect.csv", "online_effect.md"):
            (out / stale).unlink(missing_ok=True)
    with PdfPages(pdf, metadata=PDF_METADATA) as document:
        for name, figures in pages:
            for fig in figures:
                document.savefig(fig)
                if name in FIGURES:
                    fig.savefig(out / f"{name}.png", dpi=110, metadata=PNG_METADATA)
                plt.close(fig)
    for claim in table:
        log(f"{claim.id:<4} {claim.verdict:<13} value {_fmt(claim.value)} CI [{_fmt(claim.low)}, "
            f"{_fmt(claim.high)}] {claim.direction} ({claim.measured_as})")
    return pdf


def _claims_footer() -> list[str]:
    from reports import claims as module

    return (module.__doc__ or "").strip().splitlines()
