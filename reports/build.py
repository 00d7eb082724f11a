"""`apdt report`: the PDF, PNGs and tables of one experiment, from the results DB alone (docs/protocol.md §7).

Rebuilt from the same DB the files are byte-identical: fixed bootstrap seeds, sorted runs, no dates in
the PDF metadata, the Agg backend.
"""

from __future__ import annotations

import csv
import io
import tempfile
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_pdf import PdfPages  # noqa: E402

from apdt.results import ResultsDB  # noqa: E402
from reports.claims import Claim, claims  # noqa: E402
from reports.data import ReportError, Results, attention, load  # noqa: E402
from reports.stats import bootstrap_ci, iqm, mean_band  # noqa: E402

__all__ = ["ReportError", "build_report"]

HEURISTICS = ("hover-oldest", "fly-oldest", "random")
PDF_METADATA = {"CreationDate": None, "ModDate": None, "Producer": "apdt-bench", "Creator": "apdt report"}
PNG_METADATA = {"Software": None}


COLORS = {"apdt": "tab:blue", "dt": "tab:orange", "sac-lag": "tab:green", "td3-lag": "tab:red",
          "ipo": "tab:purple", "hover-oldest": "tab:brown", "fly-oldest": "tab:pink", "random": "tab:gray"}


def _style(algorithm: str) -> dict:
    """The same colour for a method on every figure; heuristics dashed."""
    style = {"linestyle": "--", "linewidth": 1.0} if algorithm in HEURISTICS else {"linewidth": 1.6}
    return {**style, "color": COLORS.get(algorithm, "tab:olive")}


def _fig3_density(results: Results) -> float:
    wanted = float(results.runs[0].config.get("fig3_density", 20.0))
    densities = results.densities()
    return wanted if wanted in densities else min(densities, key=lambda d: abs(d - wanted))


def figure_curves(results: Results, density: float, key: str, ylabel: str, title: str,
                  budget: float | None = None):
    fig, ax = plt.subplots(figsize=(8, 5))
    for algorithm in results.algorithms():
        runs = results.select(algorithm, density)
        if not runs:
            continue
        length = min(len(r.curves[key]) for r in runs)
        mean, low, high = mean_band(np.stack([r.curves[key][:length] for r in runs]))
        x = np.arange(1, length + 1)
        (line,) = ax.plot(x, mean, label=f"{algorithm} (n={len(runs)})", **_style(algorithm))
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
    if key == "aoi":
        runs = [r for r in results.runs if r.density == density]
        length = min(len(r.curves["lower_bound_aoi"]) for r in runs)
        bound = np.mean([r.curves["lower_bound_aoi"][:length] for r in runs], axis=0)
        ax.plot(np.arange(1, length + 1), bound, color="black", linestyle=":", label="lower bound")
    if budget is not None:
        ax.axhline(budget, color="red", linestyle=":", label=f"budget {budget:g} kJ")
    ax.set(xlabel="online episode", ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


def figure_density(results: Results):
    fig, ax = plt.subplots(figsize=(8, 5))
    densities = results.densities()
    for algorithm in results.algorithms():
        xs, ys, lows, highs = [], [], [], []
        for d in densities:
            values = results.summary("final_aoi", algorithm, d)
            if len(values):
                low, high = bootstrap_ci(lambda s, k=(algorithm, d): s[k], {(algorithm, d): values})
                xs.append(d), ys.append(float(iqm(values))), lows.append(low), highs.append(high)
        if xs:
            err = np.array([np.array(ys) - lows, np.array(highs) - ys])
            ax.errorbar(xs, ys, yerr=np.maximum(err, 0), marker="o", capsize=3, label=algorithm,
                        **_style(algorithm))
    bound = [np.mean([r.curves["lower_bound_aoi"].mean() for r in results.runs if r.density == d])
             for d in densities]
    ax.plot(densities, bound, color="black", linestyle=":", marker="x", label="lower bound")
    ax.set(xlabel="user density rho", ylabel="final AoI (IQM over seeds, 95 % CI)",
           title="Fig. 4: final AoI against user density")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    return fig


def figure_attention(weights: np.ndarray, meta: dict):
    fig, ax = plt.subplots(figsize=(8, 5))
    present = np.nonzero(weights.sum(axis=0) > 0)[0]
    shown = weights[:, : (present.max() + 1 if len(present) else 1)]
    image = ax.imshow(shown.T, aspect="auto", origin="lower", cmap="viridis", interpolation="nearest")
    fig.colorbar(image, ax=ax, label="pooling weight")
    ax.set(xlabel="slot", ylabel="user row (arrival order)",
           title=f"APDT attention pooling, one episode ({meta['algorithm']}, seed {meta['seed']}, "
                 f"run {meta['run_id'][:8]})")
    fig.tight_layout()
    return fig


def text_page(title: str, lines: list[str]):
    fig = plt.figure(figsize=(11, 8.5))
    fig.text(0.04, 0.96, title, fontsize=14, weight="bold", va="top")
    # a monospace glyph takes up to ~0.75 em here: shrink wide tables to fit the ~10.4 in of the page
    size = min(7.0, 10.4 * 72 / (0.75 * max((len(line) for line in lines), default=1)))
    fig.text(0.04, 0.91, "\n".join(lines), fontsize=size, family="monospace", va="top")
    return fig


def _fmt(value: float, digits: int = 3) -> str:
    return "nan" if not np.isfinite(value) else f"{value:.{digits}f}"


def claims_rows(table: list[Claim]) -> list[list[str]]:
    return [[c.id, c.text, c.measured_as, _fmt(c.value), f"[{_fmt(c.low)}, {_fmt(c.high)}]", c.threshold,
             c.verdict, c.note] for c in table]


def density_rows(results: Results) -> list[list[str]]:
    rows = []
    for d in results.densities():
        for algorithm in results.algorithms():
            runs = results.select(algorithm, d)
            if not runs:
                continue
            cells = [f"{d:g}", algorithm, str(len(runs))]
            for key in ("final_aoi", "final_violation_rate", "convergence_episode"):
                values = results.summary(key, algorithm, d)
                low, high = bootstrap_ci(lambda s, k=(algorithm, d): s[k], {(algorithm, d): values})
                cells.append(f"{_fmt(float(iqm(values)))} [{_fmt(low)}, {_fmt(high)}]")
            cells += [_fmt(results.final_mean("lower_bound_aoi", algorithm, d)),
                      _fmt(results.final_mean("energy_kj", algorithm, d), 2),
                      _fmt(results.final_mean("oldest_choice_fraction", algorithm, d), 2),
                      _fmt(results.final_mean("repeat_choice_fraction", algorithm, d), 2),
                      _fmt(np.mean([r.summary.get("wall_s", np.nan) for r in runs]), 1)]
            rows.append(cells)
    return rows


CLAIM_HEADER = ["id", "claim", "measured as", "value", "95% CI", "threshold", "verdict", "note"]
DENSITY_HEADER = ["rho", "algorithm", "seeds", "final_aoi IQM [CI]", "final_violation_rate [CI]",
                  "convergence_episode [CI]", "final lower bound", "final energy kJ", "oldest chosen",
                  "just-served chosen", "wall s"]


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


def _aligned(header: list[str], rows: list[list[str]], limit: int = 60) -> list[str]:
    rows = [[cell[:limit] for cell in row] for row in [header, *rows]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    return ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) for row in rows]


def provenance(results: Results, uri: str) -> list[str]:
    tags = results.runs[0].tags
    lines = [f"experiment: {results.experiment}", f"results DB: {uri}",
             f"runs: {len(results.runs)} FINISHED (failed, killed and running runs are left out)",
             f"git sha(s): {', '.join(sorted({r.git_sha for r in results.runs}))}",
             "versions: " + ", ".join(f"{k[8:]} {v}" for k, v in sorted(tags.items())
                                      if k.startswith("version.")),
             "datasets: " + ", ".join(f"{k[15:]} {v[:16]}" for k, v in sorted(tags.items())
                                      if k.startswith("dataset_sha256.")),
             f"profile: {tags.get('profile')}, preset: {tags.get('preset')}, "
             f"sweep file: {tags.get('sweep_file')}"]
    if results.duplicates:
        lines.append(f"superseded by a newer run of the same cell, left out: {', '.join(results.duplicates)}")
    header = f"{'run id':<32}  {'algorithm':<12} {'rho':>5} {'seed':>6}  {'config_hash':<16}  pretrain_key"
    lines += ["", header]
    lines += [f"{r.run_id}  {r.algorithm:<12} {r.density:>5g} {r.seed:>6}  {r.config_hash}  "
              f"{r.tags.get('pretrain_key', '')}" for r in results.runs]
    return lines


def build_report(root: Path, experiment: str, log: Callable[[str], None] = print) -> Path:
    """Write <root>/reports/<experiment>/{report.pdf, *.png, claims.csv, claims.md, per_density.*}."""
    db = ResultsDB.at(root)
    results = load(db, experiment)
    out = Path(root).resolve() / "reports" / experiment
    out.mkdir(parents=True, exist_ok=True)
    d3 = _fig3_density(results)
    table = claims(results, d3)
    rows = claims_rows(table)
    per_density = density_rows(results)
    _csv(out / "claims.csv", CLAIM_HEADER, rows)
    (out / "claims.md").write_text(f"# Claims of the paper, experiment `{experiment}`\n\n"
                                   + _markdown(CLAIM_HEADER, rows))
    _csv(out / "per_density.csv", DENSITY_HEADER, per_density)
    (out / "per_density.md").write_text(_markdown(DENSITY_HEADER, per_density))

    pages = [("provenance", text_page(f"apdt-bench report: {experiment}", provenance(results, db.uri))),
             ("fig3", figure_curves(results, d3, "aoi", "episode mean AoI (mean over seeds, 95 % band)",
                                    f"Fig. 3: AoI per online episode at rho = {d3:g}")),
             ("energy", figure_curves(results, d3, "energy_kj", "episode energy (kJ)",
                                      f"Energy per online episode at rho = {d3:g}",
                                      budget=results.budget_kj())),
             ("fig4", figure_density(results)),
             ("claims", text_page("Claims of the paper (C1-C6), 95 % stratified bootstrap CIs over seeds",
                                  _aligned(CLAIM_HEADER, rows, limit=58) + ["", *_claims_footer()])),
             ("per_density", text_page("Per-density results (IQM over seeds, 95 % CI)",
                                       _aligned(DENSITY_HEADER, per_density)))]
    with tempfile.TemporaryDirectory() as scratch:
        found = attention(db, results, d3, Path(scratch))
    if found is not None:
        pages.append(("attention", figure_attention(*found)))
    pdf = out / "report.pdf"
    with PdfPages(pdf, metadata=PDF_METADATA) as document:
        for name, fig in pages:
            document.savefig(fig)
            if name not in ("provenance", "claims", "per_density"):
                fig.savefig(out / f"{name}.png", dpi=110, metadata=PNG_METADATA)
            plt.close(fig)
    for claim in table:
        log(f"{claim.id} {claim.verdict:<13} value {_fmt(claim.value)} CI [{_fmt(claim.low)}, "
            f"{_fmt(claim.high)}] ({claim.measured_as})")
    return pdf


def _claims_footer() -> list[str]:
    from reports import claims as module

    return (module.__doc__ or "").strip().splitlines()

