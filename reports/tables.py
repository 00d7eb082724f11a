"""Tables typeset on report pages: monospace columns at a readable size, cells and headers wrapped at
word boundaries (never cut, never into the next column: a column is at least as wide as its longest
word), verdicts coloured, a table too long for one page continued on the next without leaving one row
alone there, and an optional legend under the table for short headers."""

from __future__ import annotations

import re
import textwrap

import matplotlib.pyplot as plt

PAGE_IN = (11.0, 8.5)
MARGIN_IN = 0.35
FONT_PT = 8.0
CHAR_IN = 0.602 * FONT_PT / 72   # advance of one DejaVu Sans Mono glyph
LINE_IN = 1.3 * FONT_PT / 72
VERDICT_COLORS = {"holds": "#1a7f37", "does not hold": "#cf222e", "inconclusive": "#9a6700",
                  "preliminary": "#0969da"}


PAGE_CHARS = int((PAGE_IN[0] - 2 * MARGIN_IN) / CHAR_IN)
GAP = 2
"""Characters between two columns."""
KEEP = "\u00a0"
"""A space a cell is never wrapped at (`keep_together`)."""
MIN_LAST_ROWS = 2
"""A continued table's last page holds at least this many rows (when the page before can spare them)."""


def _wrap(cell: str, width: int) -> list[str]:
    lines = textwrap.wrap(cell, width, break_long_words=True, break_on_hyphens=False)
    return lines or [""]


def keep_together(text: str, inside: str = "[]") -> str:
    """`text` with the spaces between `inside`'s brackets kept: "19.0 [18.2, 20.1]" wraps, if it must,
    to "19.0" over "[18.2, 20.1]"."""
    out, depth = [], 0
    for char in text:
        depth += (char == inside[0]) - (char == inside[1])
        out.append(KEEP if char == " " and depth > 0 else char)
    return "".join(out)


def _longest_word(text: str) -> int:
    """The longest run of characters `_wrap` cannot break (KEEP is not a space to it)."""
    return max((len(word) for word in re.split(r"[ \t\n]+", text)), default=0)


def fit_widths(header: list[str], rows: list[list[str]], widths: list[int]) -> list[int]:
    """`widths` widened so that no word of a header or cell is broken, then narrowed where columns have
    room to spare until the table fits the page; a ValueError if its words alone are too wide."""
    least = [max([_longest_word(h)] + [_longest_word(r[i]) for r in rows]) for i, h in enumerate(header)]
    fitted = [max(w, m) for w, m in zip(widths, least, strict=True)]
    while sum(fitted) + GAP * (len(fitted) - 1) > PAGE_CHARS:
        spare = [w - m for w, m in zip(fitted, least, strict=True)]
        if max(spare) <= 0:
            raise ValueError(f"{sum(least) + GAP * len(least)} characters of unbreakable words do not fit "
                             "the page")
        fitted[spare.index(max(spare))] -= 1
    return fitted


def _paginate(heights: list[float], room: float, tail: float = 0.0) -> list[list[int]]:
    """Row indices per page. The last page also holds `tail` (the legend and footer under the table): if
    it does not fit there, the last rows go on to a new page with it; a last page of fewer than
    MIN_LAST_ROWS rows takes rows from the one before."""
    pages, chunk, used = [], [], 0.0
    for index, height in enumerate(heights):
        if chunk and used + height > room:
            pages.append(chunk)
            chunk, used = [], 0.0
        chunk.append(index)
        used += height
    pages.append(chunk)

    def used_by(page: list[int]) -> float:
        return sum(heights[i] for i in page)

    if tail and used_by(pages[-1]) + tail > room:  # the tail goes on with a few rows, never alone
        moved: list[int] = []
        while (pages[-1] and len(moved) < MIN_LAST_ROWS
               and used_by(moved) + heights[pages[-1][-1]] + tail <= room):
            moved.insert(0, pages[-1].pop())
        if not pages[-1]:
            pages.pop()
        pages.append(moved)
    while (len(pages) > 1 and len(pages[-1]) < MIN_LAST_ROWS and len(pages[-2]) > MIN_LAST_ROWS
           and used_by(pages[-1]) + heights[pages[-2][-1]] + tail <= room):
        pages[-1].insert(0, pages[-2].pop())
    return pages


def table_pages(title: str, header: list[str], rows: list[list[str]], widths: list[int],
                intro: list[str] = (), footer: list[str] = (), legend: list[str] = ()) -> list[plt.Figure]:
    """One or more landscape pages; `widths` are the columns' widths in characters (widened to the
    longest word, see `fit_widths`); `legend`: lines under the table that explain short headers."""
    try:
        widths = fit_widths(header, rows, widths)
    except ValueError as error:
        raise ValueError(f"table {title!r}: {error}") from None
    lefts = [MARGIN_IN + CHAR_IN * sum(w + GAP for w in widths[:i]) for i in range(len(widths))]
    intro = [part for line in intro for part in _wrap(line, 150)]
    footer = [part for line in [*legend, *([""] if legend and footer else []), *footer]
              for part in (_wrap(line, 160) if line else [""])]
    wrapped = [[_wrap(c, w) for c, w in zip(row, widths, strict=True)] for row in rows]
    header_cells = [_wrap(h, w) for h, w in zip(header, widths, strict=True)]
    header_lines = max(len(c) for c in header_cells)
    room = PAGE_IN[1] - 0.9 - LINE_IN * (len(intro) * 1.15 + header_lines + 1.5) - MARGIN_IN
    heights = [LINE_IN * (max(len(c) for c in row) + 0.4) for row in wrapped]
    tail = LINE_IN * (len(footer) + 1) if footer else 0.0
    pages = [[wrapped[i] for i in page] for page in _paginate(heights, room, tail)]
    figures = []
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
