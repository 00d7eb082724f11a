"""Tables typeset on report pages: monospace columns at a readable size, long cells wrapped (never cut),
verdicts coloured, a table too long for one page continued on the next."""

from __future__ import annotations

import textwrap

import matplotlib.pyplot as plt

PAGE_IN = (11.0, 8.5)
MARGIN_IN = 0.35
FONT_PT = 8.0
CHAR_IN = 0.602 * FONT_PT / 72   # advance of one DejaVu Sans Mono glyph
LINE_IN = 1.3 * FONT_PT / 72
VERDICT_COLORS = {"holds": "#1a7f37", "does not hold": "#cf222e", "inconclusive": "#9a6700",
                  "preliminary": "#0969da"}


def _wrap(cell: str, width: int) -> list[str]:
    lines = textwrap.wrap(cell, width, break_long_words=True, break_on_hyphens=False)
    return lines or [""]


def table_pages(title: str, header: list[str], rows: list[list[str]], widths: list[int],
                intro: list[str] = (), footer: list[str] = ()) -> list[plt.Figure]:
    """One or more landscape pages; `widths` are the columns' widths in characters."""
    lefts = [MARGIN_IN + CHAR_IN * sum(w + 1 for w in widths[:i]) for i in range(len(widths))]
    if lefts[-1] + CHAR_IN * widths[-1] > PAGE_IN[0] - MARGIN_IN + 1e-9:
        raise ValueError(f"table {title!r}: {sum(widths) + len(widths)} characters do not fit the page")
    intro = [part for line in intro for part in _wrap(line, 150)]
    footer = [part for line in footer for part in (_wrap(line, 160) if line else [""])]
    wrapped = [[_wrap(c, w) for c, w in zip(row, widths, strict=True)] for row in rows]
    pages, chunk, used = [], [], 0.0
    header_lines = max(len(_wrap(h, w)) for h, w in zip(header, widths, strict=True))
    room = PAGE_IN[1] - 0.9 - LINE_IN * (len(intro) * 1.15 + header_lines + 1.5) - MARGIN_IN
    for row in wrapped:
        height = LINE_IN * (max(len(c) for c in row) + 0.4)
        if chunk and used + height > room:
            pages.append(chunk)
            chunk, used = [], 0.0
        chunk.append(row)
        used += height
    pages.append(chunk)
    footer_alone = used + LINE_IN * (len(footer) + 1) > room
    if footer and footer_alone:
        pages.append([])
    figures = []
    header_cells = [_wrap(h, w) for h, w in zip(header, widths, strict=True)]
    for number, chunk in enumerate(pages):
        fig = plt.figure(figsize=PAGE_IN)
        cont = f" (continued, {number + 1}/{len(pages)})" if number else ""
        fig.text(MARGIN_IN / PAGE_IN[0], 1 - MARGIN_IN / PAGE_IN[1], title + cont, fontsize=13,
                 weight="bold", va="top")
        y = 0.8
        for line in (intro if number == 0 else []):
            fig.text(MARGIN_IN / PAGE_IN[0], 1 - y / PAGE_IN[1], line, fontsize=FONT_PT + 1, va="top")
            y += LINE_IN * 1.15
        y += LINE_IN * 0.5
        lines = [(header_cells, "bold")] + [(row, "normal") for row in chunk] if chunk else []
        for cells, weight in lines:
            for left, text, name in zip(lefts, cells, header, strict=True):
                color = VERDICT_COLORS.get(text[0], "black") if name == "verdict" else "black"
                fig.text(left / PAGE_IN[0], 1 - y / PAGE_IN[1], "\n".join(text), fontsize=FONT_PT,
                         family="monospace", va="top", weight=weight, color=color, linespacing=1.3)
            y += LINE_IN * (max(len(c) for c in cells) + 0.4)
        if number == len(pages) - 1:
            for line in footer:
                fig.text(MARGIN_IN / PAGE_IN[0], 1 - (y + LINE_IN) / PAGE_IN[1], line, fontsize=FONT_PT,
                         va="top")
                y += LINE_IN
        figures.append(fig)
    return figures
