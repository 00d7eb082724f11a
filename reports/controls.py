"""Positive controls beside the verdicts: each cloner (a row whose config names a `teacher`) against its
teacher on the same evaluation episodes (seed s of every row meets the same users). A control passes when
its evaluation AoI and energy are both within CONTROL_TOLERANCE of its teacher's. Every claim that reads a
sequence model carries, in its note, the controls that fail: a verdict read on a representation in which
no imitator reproduces its data is not a verdict on the paper's mechanism. A pass shows learning only where
the hovering reference (`hover-oldest`, same seeds) would fail the same test: where the teacher itself
stays within CONTROL_TOLERANCE of hovering, a model that only hovers passes, and the notes say the control
cannot tell.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from apdt.registry import FROZEN_SUFFIX
from reports.data import Results

CONTROL_TOLERANCE = 0.10
READS_SEQUENCE_MODELS = ("C1", "C2", "C3", "C4", "C5a", "C5b", "C6", "C7", "C8", "C9")
"""The claims that read DT or APDT (with C0 of DT, APDT and their variants): their notes name the controls
that fail."""
SEQUENCE_MODELS = ("dt", "apdt")


def reads_sequence_models(cid: str) -> bool:
    if cid in READS_SEQUENCE_MODELS:
        return True
    return cid.startswith("C0-") and is_sequence_row(cid.removeprefix("C0-"))
HEADER = ["control", "stack", "teacher", "seeds", "eval AoI", "teacher eval AoI", "AoI ratio",
          "eval energy kJ", "teacher energy kJ", "energy ratio", "passes", "DT/APDT stack here",
          "hovering passes too"]
"""`DT/APDT stack here`: whether a DT or APDT row of the experiment uses the control's stack (what the claims
read; reports.readme counts only those controls). `hovering passes too`: whether `hover-oldest` on the same
seeds is within the tolerance of the teacher as well (then a pass shows nothing; '-' where it did not run)."""
HOVERING = "hover-oldest"
MODEL_HEADER = ["model", "rho", *[h for h in HEADER[1:] if h != "DT/APDT stack here"]]
"""model_controls.md: a DT or APDT row's frozen deployment against its data's expert at one density (no
stack-here column: the row is itself a DT or APDT row)."""


@dataclass(frozen=True)
class Control:
    row: str
    stack: str
    teacher: str
    seeds: int
    aoi: float
    teacher_aoi: float
    energy: float
    teacher_energy: float
    hover_aoi: float | None = None
    """`hover-oldest`'s evaluation AoI and energy on the same seeds (None where it did not run)."""
    hover_energy: float | None = None

    def _near_teacher(self, aoi: float, energy: float) -> bool:
        return bool(abs(aoi / self.teacher_aoi - 1.0) <= CONTROL_TOLERANCE
                    and abs(energy / self.teacher_energy - 1.0) <= CONTROL_TOLERANCE)

    @property
    def passes(self) -> bool:
        return self._near_teacher(self.aoi, self.energy)

    @property
    def hovering_passes(self) -> bool | None:
        """Whether hovering would pass the same test (None: not known here)."""
        if self.hover_aoi is None or self.hover_energy is None:
            return None
        return self._near_teacher(self.hover_aoi, self.hover_energy)

    @property
    def shows_learning(self) -> bool:
        """A pass that a model which only hovers would not also get."""
        return self.passes and not self.hovering_passes

    def cells(self, read: set[str] | None = None) -> list[str]:
        """The row of HEADER; `read`: the stacks of the experiment's DT and APDT rows (None: every)."""
        return [self.row, self.stack, self.teacher, str(self.seeds), f"{self.aoi:.3f}",
                f"{self.teacher_aoi:.3f}",
                f"{self.aoi / self.teacher_aoi:.3f}", f"{self.energy:.2f}", f"{self.teacher_energy:.2f}",
                f"{self.energy / self.teacher_energy:.3f}", "yes" if self.passes else "no",
                "yes" if read is None or self.stack in read else "no",
                {None: "-", True: "yes", False: "no"}[self.hovering_passes]]

    def model_cells(self, density: float) -> list[str]:
        """The row of MODEL_HEADER at `density`."""
        cells = self.cells()
        del cells[HEADER.index("DT/APDT stack here")]
        return [cells[0], f"{density:g}", *cells[1:]]


def _against(results: Results, row: str, teacher: str, density: float) -> Control | None:
    """`row` read against `teacher` over the seeds both ran at `density` (None where they share none)."""
    runs, theirs_runs = results.select(row, density), results.select(teacher, density)
    mine = {r.seed: r.summary for r in runs}
    theirs = {r.seed: r.summary for r in theirs_runs}
    seeds = sorted(set(mine) & set(theirs))
    if not seeds:
        return None

    def mean(summaries: dict, key: str) -> float:
        return float(np.mean([summaries[s].get(key, np.nan) for s in seeds]))

    config = runs[0].config.get("config", {})
    stack = config.get("stack") or config.get("representation") or "paper"
    hovering = {r.seed: r.summary for r in results.select(HOVERING, density)}
    hover = ((mean(hovering, "eval_aoi"), mean(hovering, "eval_energy_kj"))
             if set(seeds) <= set(hovering) and teacher != HOVERING else (None, None))
    hover = tuple(None if v is None or not np.isfinite(v) else v for v in hover)  # not known: not read
    return Control(row, stack, teacher, len(seeds), mean(mine, "eval_aoi"), mean(theirs, "eval_aoi"),
                   mean(mine, "eval_energy_kj"), mean(theirs, "eval_energy_kj"), *hover)


def controls(results: Results, density: float) -> list[Control]:
    """Every control row that ran at `density` beside its teacher, read over the seeds both have."""
    out = []
    for row in results.algorithms():
        runs = results.select(row, density)
        teacher = runs[0].config.get("config", {}).get("teacher", "") if runs else ""
        found = _against(results, row, teacher, density) if teacher else None
        if found is not None:
            out.append(found)
    return out


def is_sequence_row(row: str) -> bool:
    """DT, APDT and the rows named after them (`dt-pointer`, `apdt-frozen`, ...)."""
    return any(row == m or row.startswith(f"{m}-") for m in SEQUENCE_MODELS)


def model_controls(results: Results) -> list[tuple[float, Control]]:
    """Each DT and APDT model read as a control of itself, at every density: its frozen deployment
    (`<row>-frozen`, a row whose base algorithm is DT or APDT) against the expert whose episodes alone it
    learnt from (`<expert>-frozen`, where the data hold no mixture), by the same rule as a cloner. A
    model that fails here has not learnt what its data show, at its plateau or not; one whose held-out
    loss still falls but which passes here has little left to gain as an imitator of those data. Under
    a mixture there is no one teacher, and nothing is read."""
    out = []
    for row in results.algorithms():
        runs = [r for r in results.runs if r.algorithm == row]
        if not row.endswith(FROZEN_SUFFIX) or runs[0].tags.get("base_algorithm") not in SEQUENCE_MODELS:
            continue
        data = runs[0].config.get("data", {})
        expert = data.get("expert")
        if not expert or data.get("mixture"):
            continue
        for density in sorted({r.density for r in runs}):
            found = _against(results, row, f"{expert}{FROZEN_SUFFIX}", density)
            if found is not None:
                out.append((density, found))
    return out


UNUSED_STACK_FAILS = "positive control fails only in a stack no DT or APDT row here uses"
"""How a note names the failing controls of stacks the claims do not read (controls.md's last column
says the same for reports.readme)."""


def sequence_stacks(results: Results) -> set[str]:
    """The stacks ('paper', 'extension') of the DT and APDT rows in `results`: what their claims read."""
    out = set()
    for row in results.algorithms():
        if is_sequence_row(row):
            run = next(r for r in results.runs if r.algorithm == row)
            out.add(run.config.get("config", {}).get("representation") or "paper")
    return out


def _described(found: list[Control]) -> str:
    return ", ".join(f"{c.row} ({c.stack} stack) {c.aoi:.2f} against {c.teacher}'s {c.teacher_aoi:.2f}"
                     for c in found)


def failing_note(found: list[Control], read: set[str] | None = None) -> str:
    """The note a claim reading a sequence model carries where a control fails, or where none ran in the
    stacks it reads ('' where every control of those stacks passes and none fails elsewhere). `read`: the
    stacks of the experiment's DT and APDT rows (None: every stack of `found`); a failing control of a
    stack no such row uses is named apart, and the passing controls of the read stacks stand beside; where
    a read stack's control passes only as hovering would, the note says that it cannot tell (the same rule
    as reports.readme's check: every control of the read stacks must show learning)."""
    read = {c.stack for c in found} if read is None else read
    used = [c for c in found if c.stack in read]
    failed = [c for c in used if not c.passes]
    elsewhere = [c for c in found if c.stack not in read and not c.passes]
    blind = [c for c in used if c.passes and not c.shows_learning]
    parts = []
    if failed:
        which = "it does" if len(failed) == 1 else "they do"
        parts.append(f"positive control fails: {_described(failed)}: {which} not reproduce the teacher here, "
                     "so this reading is about the suite's models, not the paper's mechanism")
    elif blind:
        hover = "; ".join(f"{c.hover_aoi:.2f}, ratio {c.hover_aoi / c.teacher_aoi:.2f}" for c in blind)
        parts.append(f"positive control cannot tell: {_described(blind)}, but {HOVERING} ({hover}) is also "
                     f"within {CONTROL_TOLERANCE * 100:g} % of its teacher here, so a model that only hovers "
                     "passes: nothing shows that the DT and APDT models learn more than hovering, and this "
                     "reading is about the suite's models, not the paper's mechanism")
    elif read and not used:
        parts.append(f"no positive control ran in the {' and '.join(sorted(read))} stack of the DT and APDT "
                     "rows here: nothing shows that they can learn what their data hold, so this reading is "
                     "about the suite's models, not the paper's mechanism")
    if elsewhere:
        parts.append(f"{UNUSED_STACK_FAILS}: {_described(elsewhere)}")
    passing = [c for c in used if c.shows_learning]
    if parts and passing:
        parts.append(", ".join(f"{c.row} ({c.stack} stack) passes, {c.aoi:.2f} against {c.teacher}'s "
                               f"{c.teacher_aoi:.2f}" for c in passing))
    return "; ".join(parts)


NO_CONTROL_NOTE = ("no positive control ran here: nothing shows that the DT and APDT models it reads can "
                   "learn what their data hold, so this reading is about the suite's models, not the paper's "
                   "mechanism")
"""What a claim that reads DT or APDT says where no cloner was read against its teacher."""


def with_control_notes(table: list, found: list[Control], read: set[str] | None = None) -> list:
    """`table` (reports.claims.Claim) with the failing controls in the notes of the claims that read DT
    or APDT (`read`: the stacks of those rows, `sequence_stacks`), or, where no control ran, that none
    did."""
    note = failing_note(found, read) if found else NO_CONTROL_NOTE
    if not note:
        return table
    return [dataclasses.replace(c, note=f"{c.note}; {note}" if c.note else note)
            if reads_sequence_models(c.id) else c for c in table]
