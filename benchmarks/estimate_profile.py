"""Wall time of a profile, measured or estimated from a measured one.

Reads what Ray Tune recorded for each trial of a finished sweep (`<results>/ray/<experiment>-<stage>/*/
result.json`: `time_total_s`, and the run's own clocks: `pretrain_wall_s`, `run_wall_s` for the online
episodes, `finetune_wall_s` for the fine-tuning steps inside them), prints the measured times per stage,
where the core-hours went (per stage: its wall clock from `timings.json`, the trials' busy core-seconds,
the share of the cores' capacity that idled; per row: its core-seconds), and scales them to another
sweep file. A trial's fixed part (process start, loading, the evaluation
episodes, artifacts: its time less the run's clocks) is kept; pre-training scales by the budget fields
(`pretrain_episodes`, `pretrain_steps`, the cloners' `steps`, the largest ratio); the online episodes by
their number, and the fine-tuning seconds in them also by the ratio of fine-tuning steps per episode; the
expert data trial (the expert's pre-training at the data seed, then the collection) by the larger of its
training and collection ratios. Densities between the measured ones are interpolated. The expert's own
(algorithm, data seed) model is the data trial's, not trained again. The total assumes every core busy.
With `--against PAPER_RESULTS` each line also shows what the finished trials of a run of the target
sweep measured. Usage: python benchmarks/estimate_profile.py RESULTS [--sweep quick] [--to paper]
[--cores 2] [--against RESULTS2]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from apdt import registry
from sweeps import pipeline
from sweeps.launcher import STAGES, _grid
from sweeps.spec import Sweep, load

BUDGETS = ("pretrain_episodes", "pretrain_steps", "steps")
"""The config fields a pre-training's time scales with (`steps`: the cloners')."""


def trial_results(root: Path, experiment: str) -> dict[str, list[dict]]:
    """stage -> the last result line of each cell's latest finished trial (its `config.cell`,
    `time_total_s` and the run's summary) from Tune's result files. Left out: trials that did no work of
    their own (a run finished before, a model taken from the cache: their clocks are the first trial's)
    and failed runs (`non_finite`)."""
    out: dict[str, list[dict]] = defaultdict(list)
    latest: dict[str, dict] = {}  # one cell's latest trial across every stage (a layout may have moved it)
    stage_of: dict[str, str] = {}
    for stage in STAGES:
        for result in (root / "ray" / f"{experiment}-{stage}").glob("*/result.json"):
            lines = [json.loads(line) for line in result.read_text().splitlines() if line.strip()]
            if lines and lines[-1].get("done") and did_work(lines[-1]):
                key = json.dumps(lines[-1]["config"]["cell"], sort_keys=True)
                if key not in latest or lines[-1]["timestamp"] > latest[key]["timestamp"]:
                    latest[key], stage_of[key] = lines[-1], stage
    for key in sorted(latest):
        out[stage_of[key]].append(latest[key])
    return {stage: out[stage] for stage in STAGES}


def did_work(result: dict) -> bool:
    """Whether a finished trial measured its own work: not a failed run, not a skipped one, and not
    one whose run clocks exceed its own time (a cached model's or an earlier run's summary)."""
    if "non_finite" in result or result.get("skipped"):
        return False
    clock = float(result.get("run_wall_s", result.get("pretrain_wall_s", 0.0)))
    return clock <= float(result["time_total_s"])


def scaled_pretraining(result: dict, budget: float) -> float:
    """A pre-training trial's seconds with its pre-training `budget` times as long."""
    total, trained = float(result["time_total_s"]), float(result.get("pretrain_wall_s", 0.0))
    return total - trained + trained * budget


def scaled_online(result: dict, episodes: float, steps: float) -> tuple[float, bool]:
    """An online trial's seconds with `episodes` times the episodes and `steps` times the fine-tuning
    steps per episode, and whether that is a bound rather than an estimate (no `finetune_wall_s` to
    tell the fine-tuning apart: the whole episode is scaled by the larger of `steps` and 1)."""
    total, loop = float(result["time_total_s"]), float(result["run_wall_s"])
    tuning = result.get("finetune_wall_s")
    bound = tuning is None and steps != 1.0
    if tuning is None:
        tuning = loop if steps > 1.0 else 0.0
    return total - loop + (loop - tuning) * episodes + float(tuning) * episodes * steps, bound


def resolved(sweep: Sweep, name: str) -> dict:
    """The algorithm's full config in `sweep`."""
    cls = registry.algorithm_class(name)
    return vars(registry.build_config(cls, sweep.algorithm_config(name) or None))


def ratio(source: Sweep, target: Sweep, name: str, fields=BUDGETS, stand: str | None = None) -> float:
    """The largest target / source ratio of `fields` (the source's row `stand`, `name` by default);
    infinite where the source has 0 of a field the target uses (nothing measured to scale)."""
    a, b = resolved(source, stand or name), resolved(target, name)
    ratios = [b[f] / a[f] if a[f] else (float("inf") if b[f] else 1.0) for f in fields if f in a]
    return max(ratios, default=1.0)


def stand_in(target: Sweep, name: str, measured: set[str]) -> str | None:
    """The measured row that estimates `name`: itself, else the row its variant modifies, and so on up
    (`apdt-pointer-c0.8` -> `apdt-pointer` -> `apdt`); None when none of them was measured."""
    while name not in measured:
        up = target.variants.get(name, {}).get("algorithm") or registry.parent(name)
        if up == name:
            return None
        name = up
    return name


def per_run(seconds_at: dict[float, list[float]], densities) -> list[float]:
    """One run's estimated seconds at each density, interpolated between the measured densities' means."""
    xs = sorted(seconds_at)
    return [float(np.interp(rho, xs, [np.mean(seconds_at[x]) for x in xs])) for rho in densities]


def item(cell: dict) -> str:
    """The estimate's line a trial belongs to."""
    if "data" in cell:
        return "expert data"
    return f"{'online' if 'density' in cell else 'pre-training'} {cell['algorithm']}"


def measured_items(results: dict[str, list[dict]]) -> dict[str, tuple[float, int]]:
    """line -> (seconds, trials) of the finished trials of a sweep of the target file."""
    out: dict[str, tuple[float, int]] = {}
    for result in (r for rows in results.values() for r in rows):  # `trial_results`: real work only
        key = item(result["config"]["cell"])
        seconds, count = out.get(key, (0.0, 0))
        out[key] = (seconds + float(result["time_total_s"]), count + 1)
    return out


def stage_clocks(root: Path, experiment: str) -> dict[str, float]:
    """The wall seconds of each stage of `experiment`, as the sweep recorded them (`timings.json`)."""
    path = root / "timings.json"
    return json.loads(path.read_text()).get(experiment, {}) if path.exists() else {}


def where_the_core_hours_go(results: dict[str, list[dict]], clocks: dict[str, float], cores: int
                            ) -> tuple[list[tuple[str, float, float, float]], dict[str, float]]:
    """Per stage (stage, wall s, busy core-s, idle share): the cores' capacity over the stage's wall clock
    less the trials' own clocks, as a share of the capacity (what a core waited while the stage's last
    trials ran, and the scheduler's own time); and core-s per row over all stages, largest first."""
    stages, rows = [], defaultdict(float)
    for stage, trials in results.items():
        busy = sum(r["time_total_s"] for r in trials)
        for r in trials:
            cell = r["config"]["cell"]
            rows["expert data" if "data" in cell else cell["algorithm"]] += r["time_total_s"]
        wall = clocks.get(stage, 0.0)
        if wall > 0:
            stages.append((stage, wall, busy, max(0.0, 1.0 - busy / (cores * wall))))
    return stages, dict(sorted(rows.items(), key=lambda kv: -kv[1]))


def staged_layout(sweep: Sweep) -> dict[str, list[dict]]:
    """The stages' grids before 2026-12-24 (every online run after the whole pretrain stage, the runs
    that replay a recorded row in an online-after stage of their own), to compare layouts."""
    grids = {stage: _grid(sweep, stage) for stage in STAGES}
    made = [c for stage in STAGES for c in grids[stage] if "density" not in c]
    runs = [c for stage in STAGES for c in grids[stage] if "density" in c]
    after = [c for c in runs if pipeline.recorded_bases(sweep, c["algorithm"])]
    return {"prepare": [c for c in made if c in grids["prepare"]],
            "pretrain": [c for c in made if c not in grids["prepare"]],
            "online": [c for c in runs if c not in after], "online-after": after}


def simulated_wall(layout: dict[str, list[dict]], seconds: dict[str, float], cores: int) -> float:
    """The wall seconds of `layout` (stage -> grid, run one stage after another) on `cores`, each stage's
    trials started in grid order as a core frees (as Tune starts a grid's trials), from each cell's
    measured seconds (`seconds`, by cell; a cell not measured takes none): the layout's own idle, with no
    scheduler time."""
    wall = 0.0
    for grid in layout.values():
        free = [0.0] * cores
        for cell in grid:
            first = free.index(min(free))
            free[first] += seconds.get(json.dumps(cell, sort_keys=True), 0.0)
        wall += max(free)
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--sweep", default="quick", help="the measured sweep file")
    parser.add_argument("--to", default="paper", help="the sweep file to estimate")
    parser.add_argument("--cores", type=int, default=2)
    parser.add_argument("--against", type=Path, default=None,
                        help="results of a run of the --to sweep: its measured trial times per line")
    args = parser.parse_args()
    source, target = load(args.sweep), load(args.to)
    results = trial_results(args.results.resolve(), source.experiment)
    print(f"measured trial times of {source.experiment!r} (seconds, one core each)")
    for stage, rows in results.items():
        print(f"  {stage:<12} {len(rows):>3} trials, {sum(r['time_total_s'] for r in rows):8.0f} s")
    total_measured = sum(r["time_total_s"] for rows in results.values() for r in rows)
    print(f"  all          {total_measured:8.0f} core-s = {total_measured / args.cores / 60:.1f} min on "
          f"{args.cores} cores if every core is busy")
    stages, by_row = where_the_core_hours_go(results, stage_clocks(args.results.resolve(), source.experiment),
                                             args.cores)
    if stages:
        wall = sum(w for _, w, _, _ in stages)
        idle = 1.0 - sum(b for _, _, b, _ in stages) / (args.cores * wall)
        print(f"where the core-hours went ({args.cores} cores; idle: the capacity over the stage's clock "
              "that no trial used)")
        for stage, seconds, busy, share in stages:
            print(f"  {stage:<12} wall {seconds:7.0f} s, busy {busy:7.0f} core-s, idle {share:6.1%}")
        print(f"  all stages   wall {wall:7.0f} s, idle {idle:6.1%}")
        print("  per row (core-s, all stages): " + ", ".join(f"{k} {v:.0f}" for k, v in by_row.items()))
    seconds = {json.dumps(r["config"]["cell"], sort_keys=True): float(r["time_total_s"])
               for rows in results.values() for r in rows}
    now = simulated_wall({s: _grid(source, s) for s in STAGES}, seconds, args.cores)
    before = simulated_wall(staged_layout(source), seconds, args.cores)
    print(f"these trials' times scheduled on {args.cores} cores (no scheduler time): in the stages as they "
          f"are {now:.0f} s, as they were before 2026-12-24 {before:.0f} s (ratio {before / now:.3f}); "
          f"{sum(seconds.values()) / args.cores:.0f} s with no core idle")

    d = target.data
    same_expert = d.expert == source.data.expert
    expert_ratio = max(d.expert_steps / source.data.expert_steps * len(d.users) / len(source.data.users),
                       ratio(source, target, d.expert) if same_expert else 1.0)
    data: list[float] = []
    pre: dict[str, list[float]] = defaultdict(list)
    online: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    bounds: set[str] = set()
    unknown: set[str] = set()
    for result in (r for rows in results.values() for r in rows):
        cell = result["config"]["cell"]
        if "data" in cell:
            data.append(float(result["time_total_s"]) * expert_ratio)
            continue
        name = cell["algorithm"]
        if "density" not in cell:
            pre[name].append(result)
        else:
            online[name][float(cell["density"])].append(result)
    # each target row from its own measured trials, or from those of the row it modifies (said below)
    rows = registry.with_helpers(target.algorithms)
    standing = {name: stand_in(target, name, set(pre) | set(online)) for name in rows}
    pre_s: dict[str, list[float]] = defaultdict(list)
    online_s: dict[str, dict[float, list[float]]] = defaultdict(lambda: defaultdict(list))
    for name, measured in standing.items():
        if measured is None:
            continue
        # a frozen or frontier row deploys another's model; a `-scratch` row starts untrained
        own_model = target.pretrains_as(name) == name and not resolved(target, name).get("from_scratch")
        for result in pre.get(measured, []) if own_model else []:
            pre_s[name].append(scaled_pretraining(result, ratio(source, target, name, stand=measured)))
        steps = ratio(source, target, name, ("finetune_steps", "online_finetune_steps"), stand=measured)
        if steps == float("inf"):
            unknown.add(name)
            steps = 1.0
        for density, results_at in online.get(measured, {}).items():
            for result in results_at:
                seconds, bound = scaled_online(result, target.online_episodes / source.online_episodes, steps)
                online_s[name][density].append(seconds)
                bounds |= {name} if bound else set()
    pre, online = pre_s, online_s
    collects = pipeline.uses_data(target)  # a sweep where no row learns from the datasets collects none
    estimate = {"expert data": np.mean(data) if data and collects else 0.0}
    live: set[str] = set()
    for name in rows:
        trained = len([s for s in target.seeds if not collects or (name, s) != (d.expert, d.seed)])
        estimate[f"pre-training {name}"] = np.mean(pre[name]) * trained if pre.get(name) else 0.0
        if online.get(name) and name in target.algorithms:  # a helper only (DT's td3-lag) runs no cell
            runs = per_run(online[name], target.densities_of(name))
            # a helper whose recorded episodes the measured row replayed runs live here (DT without a
            # `td3-lag` row): its online time moves into this row's cells
            learns = resolved(target, name).get("online_learning", True)  # a frozen DT plays no helper
            replayed = set(pipeline.recorded_bases(source, standing[name] or name)) if learns else set()
            for helper in replayed - set(pipeline.recorded_bases(target, name)):
                if online.get(helper):
                    runs = [r + h for r, h in zip(runs, per_run(online[helper], target.densities_of(name)),
                                                  strict=True)]
                    live.add(f"{name} (its {helper} helper)")
            estimate[f"online {name}"] = sum(runs) * len(target.seeds)
    total = sum(estimate.values())
    print(f"\nestimate for {target.experiment!r} ({len(target.algorithms)} methods x {len(target.densities)} "
          f"densities x {len(target.seeds)} seeds, {target.online_episodes} online episodes)")
    against = measured_items(trial_results(args.against.resolve(), target.experiment)) if args.against else {}
    if against:
        print(f"  (beside each line: the finished trials of {args.against}, measured; a trial resumed "
              "after an interruption counts from its resume)")
    for key, seconds in estimate.items():
        measured = against.get(key)
        extra = "" if measured is None else (f"   measured {measured[0] / 3600:6.2f} core-h in "
                                             f"{measured[1]} trials")
        print(f"  {key:<26} {seconds / 3600:7.2f} core-h{extra}")
    print(f"  total                      {total / 3600:7.2f} core-h = {total / args.cores / 3600:.1f} h on "
          f"{args.cores} cores")
    borrowed = {n: m for n, m in standing.items() if m is not None and m != n}
    if borrowed:
        print("  (estimated from the measured trials of the row each modifies, which the measured sweep "
              "ran in its place: " + ", ".join(f"{n} from {m}" for n, m in borrowed.items()) + ")")
    if live:
        print(f"  (with the helper's own online time added, live here where the measured row replayed it: "
              f"{', '.join(sorted(live))})")
    missing = sorted(n for n, m in standing.items() if m is None)
    if missing:
        print(f"  (not estimated, nothing of theirs or of a row they modify measured: {', '.join(missing)})")
    if bounds:
        print(f"  (a bound, not an estimate, for {', '.join(sorted(bounds))}: the measured runs do not say "
              "how much of an episode was fine-tuning)")
    if unknown:
        print(f"  (left out: the fine-tuning of {', '.join(sorted(unknown))}, which the measured sweep "
              "switched off)")
    if source.eval_episodes != target.eval_episodes:
        print(f"  (the evaluation episodes, {source.eval_episodes} measured and {target.eval_episodes} "
              "estimated, are counted as measured: part of each trial's fixed part)")


if __name__ == "__main__":
    main()
