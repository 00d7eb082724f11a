"""Progress of a whole job (every stage of every sweep it runs): done/total, elapsed and ETA for the
stage and for the job, one line per finished trial.

A trial's duration is estimated from the finished trials of its own kind (the expert data, one method's
pre-training, one method's online runs), else from the recorded clock of the same work made before (a
cached model's own `pretrain_wall_s`: a resumed or reusing sweep), else from those of the row it modifies
(`related`: `apdt-flat`'s pre-training from `apdt`'s), else of its family (any pre-training, any online
run), else of its own stage's trials on the same side of the online line, else from the family's recorded
clocks; with none of these it has no estimate yet (`?`: a pre-training says nothing about an online run,
even where a stage holds both).
What is already there when the job is planned (a FINISHED run, a cached model) counts as done from the
start. A stage's remaining time is its remaining work over the cores (never less than its longest
remaining trial), and stages run one after another, so the job's is the sum of its stages'; where only
some remaining trials have an estimate, the ETA is what those take, as a lower bound (`>4m10s`).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

from apdt.wording import count

SKIP = "skip"
"""The kind of a trial whose result is already there (a FINISHED run, a cached model)."""


def duration(seconds: float | None) -> str:
    """`1h05m`, `4m07s`, `?` (no estimate yet)."""
    if seconds is None or seconds != seconds:
        return "?"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes // 60}h{minutes % 60:02d}m" if minutes >= 60 else f"{minutes}m{secs:02d}s"


@dataclass
class Stage:
    """The planned trials of one stage: trial kind per grid index; what started when; what finished (the
    skips from the start); how long the others took."""

    label: str
    kinds: list[str]
    started: dict[int, float] = field(default_factory=dict)
    finished: set[int] = field(default_factory=set)
    start: float | None = None
    durations: list[tuple[str, float]] = field(default_factory=list)
    """(kind, seconds) of each finished trial but skips."""


class JobProgress:
    """The plan of a job and the durations of its finished trials, by kind."""

    def __init__(self, cpus: int = 1, clock: Callable[[], float] = time.monotonic) -> None:
        self.stages: dict[str, Stage] = {}
        self.durations: dict[str, list[float]] = defaultdict(list)
        self.recorded: dict[str, list[float]] = defaultdict(list)
        """Seconds the same kind of work took before this job (a cached model's own clock): estimates only,
        never a finished trial of this job."""
        self.related: dict[str, str] = {}
        """Kind -> the kind of the row it modifies, whose durations stand in for its own."""
        self.cpus, self.clock, self.start = max(1, cpus), clock, clock()

    def record(self, kind: str, seconds: float) -> None:
        """The clock of work of this kind made before the job (what a skip took when it was made)."""
        self.recorded[kind].append(float(seconds))

    def relate(self, kind: str, to: str) -> None:
        """Estimate `kind` from `to` while neither it nor its own records have a duration."""
        self.related[kind] = to

    def plan(self, stage: str, kinds: list[str], label: str | None = None) -> None:
        """Add a stage's trials (in its grid's order) to the job, under the key `stage`; `label` names
        it in the lines (default: the key). Its skips are done already."""
        self.stages[stage] = Stage(label or stage, list(kinds),
                                   finished={i for i, kind in enumerate(kinds) if kind == SKIP})

    def trial_started(self, stage: str, index: int) -> None:
        s = self.stages[stage]
        s.start = self.clock() if s.start is None else s.start
        s.started.setdefault(index, self.clock())

    def trial_finished(self, stage: str, index: int) -> None:
        s = self.stages[stage]
        if index in s.finished:
            return
        now = self.clock()
        s.start = now if s.start is None else s.start
        s.finished.add(index)
        took = now - s.started.get(index, now)  # never a skip's: those are done from the start
        self.durations[s.kinds[index]].append(took)
        s.durations.append((s.kinds[index], took))

    def estimate(self, kind: str, stage: str | None = None) -> float | None:
        """Mean duration of finished trials of this kind, else its recorded clocks, else the same two of
        its related kind (and up that chain), else of finished trials of the same family ("online dt" ->
        "online"), else of `stage`'s finished trials but skips that are online runs if this is one and not
        if it is not, else the family's recorded clocks; None when there is none of these."""
        k, seen = kind, set()
        while k is not None and k not in seen:  # the kind, then up the rows it modifies
            for known in (self.durations, self.recorded):
                if known.get(k):
                    return _mean(known[k])
            seen.add(k)
            k = self.related.get(k)
        family = _of_family(self.durations, kind)
        if family:
            return _mean(family)
        online = _family(kind) == "online"
        rest = [took for k, took in (self.stages[stage].durations if stage in self.stages else [])
                if (_family(k) == "online") == online]
        if rest:
            return _mean(rest)
        before = _of_family(self.recorded, kind)
        return _mean(before) if before else None

    def left_s(self, stage: str) -> tuple[float, bool]:
        """The stage's remaining seconds from the trials that have an estimate, and whether every remaining
        trial has one (else the seconds are a lower bound)."""
        s, now, work, longest, whole = self.stages[stage], self.clock(), 0.0, 0.0, True
        for index, kind in enumerate(s.kinds):
            if index in s.finished:
                continue
            guess = self.estimate(kind, stage)
            if guess is None:
                whole = False
                continue
            left = max(guess - (now - s.started[index]), 0.0) if index in s.started else guess
            work, longest = work + left, max(longest, left)
        return max(work / self.cpus, longest), whole

    def line(self, stage: str) -> str:
        """`[online 5/11, 0m23s, ETA 0m12s | job 18/26, 1m05s, ETA 0m40s]`; `ETA >4m10s` where some
        remaining trials have no estimate yet (at least that long), `?` where none has."""
        s, now = self.stages[stage], self.clock()
        lefts = [self.left_s(name) for name in self.stages
                 if len(self.stages[name].finished) < len(self.stages[name].kinds)]
        job_left = (sum(seconds for seconds, _ in lefts), all(whole for _, whole in lefts))
        done = sum(len(x.finished) for x in self.stages.values())
        total = sum(len(x.kinds) for x in self.stages.values())
        stage_elapsed = now - (s.start if s.start is not None else now)
        return (f"[{s.label} {len(s.finished)}/{len(s.kinds)}, {duration(stage_elapsed)}, ETA "
                f"{_eta(*self.left_s(stage))} | job {done}/{total}, {duration(now - self.start)}, "
                f"ETA {_eta(*job_left)}]")

    def summary(self) -> str:
        total = sum(len(x.kinds) for x in self.stages.values())
        return f"{count(total, 'trial')} in {count(len(self.stages), 'stage')}"


def _eta(seconds: float, whole: bool) -> str:
    """`4m10s` when every remaining trial has an estimate, `>4m10s` when only some have, `?` when the
    ones with an estimate are all due (or there are none) and the rest have no estimate."""
    if whole:
        return duration(seconds)
    return f">{duration(seconds)}" if round(seconds) > 0 else "?"


def _family(kind: str) -> str:
    """'online dt' -> 'online', 'pretrain apdt' -> 'pretrain', 'data' -> 'data'."""
    return kind.split()[0]


def _of_family(durations: dict[str, list[float]], kind: str) -> list[float]:
    """Every duration in `durations` of a kind of `kind`'s family."""
    return [d for k, ds in durations.items() if _family(k) == _family(kind) for d in ds]


def _mean(values: list[float]) -> float:
    return sum(values) / len(values)
