"""The `apdt` command line (docs/protocol.md §8). Bad input: one line naming what is wrong, exit code 2."""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from apdt.results import EnvironmentFaultError
from apdt_bench.lock import FolderBusyError, writer_lock

EXIT_USAGE = 2
NOTHING_TO_DO = -1
"""What `_run_sweeps` returns when every run of every file was already FINISHED (no Ray started)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error on one line (no usage block) and exits 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message}\n")


class UsageError(ValueError):
    """Raised by a verb, before any work starts, for input that is wrong (exit code 2)."""


def results_dir(args: argparse.Namespace) -> Path:
    return Path(args.results or os.environ.get("APDT_RESULTS") or "results").resolve()


def _simulate(args: argparse.Namespace) -> int:
    from apdt.rollout import run_episodes
    from apdt.scenario import Scenario

    overrides = {}
    if args.density is not None:
        overrides["density"] = args.density
    if args.num_users is not None:
        overrides["num_users"] = args.num_users
    if args.episodes < 1:
        raise UsageError(f"--episodes={args.episodes}: must be >= 1")
    if args.num_envs < 1:
        raise UsageError(f"--num-envs={args.num_envs}: must be >= 1")
    if args.sweep is not None:  # its [plugins] and [variants] become names --policy knows
        sweep = _load_sweep(args.sweep)[0]
        if args.preset is None and args.model is None:
            args.preset = sweep.preset
    policies = [p for group in args.policy or [] for p in group.split(",") if p]
    model = _model_meta(args.model) if args.model is not None else None
    said, warned = [], []  # printed once the input is known to be good: bad input prints nothing else
    if model is not None:
        trained = model.get("algorithm")
        if not policies:  # the checkpoint names its algorithm
            policies = [trained]
            said.append(f"--model {args.model}: a pre-trained {trained} (deployed as --policy {trained})")
        elif len(policies) != 1:
            raise UsageError(f"--model={args.model}: give one --policy to deploy it as, or none (the "
                             f"checkpoint's own, {trained})")
        own = model.get("preset")
        if args.preset is None:
            args.preset = own or "binding"
        elif own and args.preset != own:
            warned.append(f"warning: --model {args.model} was trained under --preset {own}; deploying it "
                          f"under {args.preset}, a scenario it has not seen")
    if args.preset is None:
        args.preset = "binding"
    if not policies:
        policies = list(DEFAULT_POLICIES)
    try:
        scenario = Scenario.preset(args.preset, **overrides)
        algos = [_policy(name, scenario, args, model, said) for name in policies]
    except ValueError as error:
        raise UsageError(str(error)) from None
    for line in warned:
        print(line, file=sys.stderr)
    for line in said:
        print(line)

    population = (f"rho={scenario.density:g}" if scenario.dynamic else f"{scenario.num_users} users")
    print(f"preset={args.preset} ({population}, channel={scenario.channel}, "
          f"packet={scenario.packet_bits / 1e6:g} Mb, budget={scenario.energy_budget_j / 1e3:g} kJ) "
          f"seed={args.seed}")
    print(f"{'policy':>14} {'episode':>7} {'aoi':>8} {'energy_kj':>9} {'violation':>9} "
          f"{'oldest_first':>12} {'lower_bound':>11}")
    summary = []
    for name, algo in zip(policies, algos, strict=False):
        def show(j: int, row: dict[str, float], name: str = name) -> None:
            print(f"{name:>14} {j:>7d} {row['aoi']:>8.3f} {row['energy_kj']:>9.3f} "
                  f"{int(row['violation']):>9d} {row['oldest_first_aoi']:>12.3f} "
                  f"{row['lower_bound_aoi']:>11.3f}", flush=True)

        rows = run_episodes(scenario, algo, args.episodes, seed=args.seed,
                            num_envs=args.num_envs, on_episode=show)
        summary.append((name, {k: np.array([r[k] for r in rows]) for k in rows[0]}))

    print(f"\nmean over {args.episodes} episodes (same users for every policy)")
    print(f"{'policy':>14} {'aoi':>8} {'+-95%':>6} {'oldest_first':>12} {'aoi/ref':>7} {'lower_bound':>11} "
          f"{'energy_kj':>9} {'violation':>9} {'served':>7}")
    for name, m in summary:
        half = 1.96 * m["aoi"].std(ddof=1) / np.sqrt(len(m["aoi"])) if len(m["aoi"]) > 1 else 0.0
        print(f"{name:>14} {m['aoi'].mean():>8.3f} {half:>6.3f} {m['oldest_first_aoi'].mean():>12.3f} "
              f"{m['aoi'].mean() / m['oldest_first_aoi'].mean():>7.3f} {m['lower_bound_aoi'].mean():>11.3f} "
              f"{m['energy_kj'].mean():>9.3f} "
              f"{m['violation'].mean():>9.2f} {m['served_fraction'].mean():>7.3f}")
    return 0


DEFAULT_POLICIES = ("hover-oldest", "fly-oldest", "random")
"""What `simulate` runs without --policy or --model."""


def _model_meta(path: str) -> dict:
    """The metadata of a checkpoint given to --model (its algorithm, config, preset), or a UsageError."""
    from apdt.checkpoint import IntegrityError, load_arrays

    try:
        _, meta = load_arrays(path)
    except (OSError, IntegrityError, ValueError, KeyError) as error:
        raise UsageError(f"--model={path}: {error}") from None
    return meta


def _policy(name: str, scenario, args: argparse.Namespace, model: dict | None, said: list[str]):
    """A policy for `simulate`: the pre-trained model of --model (`model`: its metadata), else the
    algorithm as it starts; a method that needs pre-training on datasets is refused without one, a
    learner says (into `said`) that it starts untrained."""
    from apdt import registry

    cls = registry.algorithm_class(name)
    if model is None:
        if cls.uses_datasets:
            raise UsageError(f"--policy {name}: needs a pre-trained model; give --model PATH (a "
                             f"<results>/models/{name}-*.npz written by `apdt sweep`)")
        algo = registry.make(name, scenario=scenario, seed=args.seed)
        algo.begin_online()  # a frozen control (`<method>-frozen`) stays as it starts
        if algo.learning:
            said.append(f"{name}: starts untrained and " + ("never learns (a frozen control)" if algo.frozen
                        else "learns during these episodes") + " (--model PATH deploys a pre-trained one)")
        return algo
    if model.get("algorithm") != cls.name:
        raise UsageError(f"--model={args.model}: the checkpoint is a {model.get('algorithm')} model, and "
                         f"--policy {name} needs a {cls.name} one; leave --policy out to deploy it as "
                         f"{model.get('algorithm')}")
    algo = registry.make(name, dict(model["config"]), scenario=scenario, seed=args.seed)
    algo.load(args.model)
    algo.learning = False  # deploy it as it was trained
    said.append(f"{name}: pre-trained model {args.model} (learning off)")
    return algo


def _int_list(text: str, option: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{option}={text!r}: expected comma-separated integers") from None


def _collect(args: argparse.Namespace) -> int:
    from apdt import registry
    from apdt.experts import expert_datasets, expert_spec
    from apdt.scenario import Scenario

    users = _int_list(args.users, "--users")
    if not users:
        raise UsageError("--users: give at least one training population")
    if args.noise < 0:
        raise UsageError(f"--noise={args.noise}: must be >= 0")
    if args.pretrain_episodes is not None and args.pretrain_episodes < 1:
        raise UsageError(f"--pretrain-episodes={args.pretrain_episodes}: must be >= 1")
    overrides = {} if args.pretrain_episodes is None else {"pretrain_episodes": args.pretrain_episodes}
    try:
        scenarios = [Scenario.preset(args.preset, num_users=n) for n in users]
        if args.expert_steps < scenarios[0].horizon:
            raise ValueError(f"--expert-steps={args.expert_steps}: must be at least one episode "
                             f"({scenarios[0].horizon} slots)")
        for scenario in scenarios:  # every expert config builds before any work starts
            registry.make(args.expert, overrides or None, scenario=scenario, seed=args.seed)
    except ValueError as error:
        raise UsageError(str(error)) from None

    try:
        spec = expert_spec(args.preset, tuple(users), expert=args.expert, config=overrides, seed=args.seed)
        spec.full_config()  # the expert's config builds
    except ValueError as error:
        raise UsageError(str(error)) from None
    root = results_dir(args)
    with writer_lock(root):
        expert_datasets(root, args.preset, spec, steps=args.expert_steps, noise=args.noise,
                        num_envs=args.num_envs)
    return 0


def _load_sweep(name: str):
    """(Sweep, its raw table) or a UsageError naming the file and field."""
    from sweeps.spec import SweepError, parse, read_table, resolve

    try:
        path = resolve(name)
        raw = read_table(path)
        return parse(raw, str(path)), raw
    except SweepError as error:
        raise UsageError(str(error)) from None


def _sweep_rows(experiment: str) -> tuple[str, ...] | None:
    """The algorithms of the sweep file in `sweeps/` that names `experiment` (what its report shows), or
    None where no file there names it (a sweep run from another path: every row in the DB). Two files
    naming it, or one that does not parse, is a UsageError naming them."""
    from sweeps.spec import SWEEPS_DIR, SweepError, read_table

    named = []
    for path in sorted(SWEEPS_DIR.glob("*.toml")):
        try:
            if read_table(path).get("experiment") == experiment:
                named.append(path)
        except SweepError:
            continue  # not a sweep file: it names nothing
    if len(named) > 1:
        raise UsageError(f"{', '.join(str(p) for p in named)}: each names experiment {experiment!r}; "
                         "give one of them another name")
    return _load_sweep(str(named[0]))[0].algorithms if named else None


def _run_sweeps(names: list[str], root: Path, resume: bool, verbose: bool = False,
                seeds: tuple[int, ...] | None = None, rows: tuple[str, ...] | None = None) -> int:
    from apdt.results import ResultsDB, check_cluster, check_db, tracking_uri
    from apdt.wording import count
    from sweeps.launcher import banners, init_ray, plan, run_sweep, shutdown_ray
    from sweeps.pipeline import finished_cells
    from sweeps.progress import JobProgress

    loaded = [_load_sweep(name) for name in names]  # every file valid before anything runs
    if seeds is not None:
        loaded = [_only_seeds(sweep, raw, seeds) for sweep, raw in loaded]
    if rows is not None:
        loaded = [only_rows(sweep, raw, rows) for sweep, raw in loaded]
    try:
        check_cluster(tracking_uri(root), os.environ.get("RAY_ADDRESS"))
    except ValueError as error:
        raise UsageError(str(error)) from None
    check_db(tracking_uri(root), reading=False)
    status = 0
    with contextlib.ExitStack() as stack:
        stack.enter_context(writer_lock(root))  # a second writer is refused before Ray starts
        with banners(root, verbose):  # what is already in the DB, read before Ray starts
            finished = [finished_cells(sweep, root, ResultsDB.at(root)) for sweep, _ in loaded]
        todo = []
        for (sweep, raw), done in zip(loaded, finished, strict=True):
            if len(done) < len(sweep.cells()):
                todo.append((sweep, raw, done))
            else:
                print(f"sweep {sweep.source}: all {count(len(sweep.cells()), 'run')} of experiment "
                      f"{sweep.experiment!r} are FINISHED in {root}; nothing to do", flush=True)
        if not todo:
            return NOTHING_TO_DO
        stack.callback(shutdown_ray)  # and its temporary files
        with banners(root, verbose):
            init_ray(verbose)  # a cluster that refuses: one line, the folder left as it was
        job = JobProgress(_cores())
        for sweep, _, done in todo:
            plan(job, sweep, root, done)
        print(f"job: {job.summary()} ({count(len(todo), 'sweep')})", flush=True)
        for sweep, raw, done in todo:
            runs = count(len(sweep.cells()), "run")
            print(f"sweep {sweep.source}: experiment {sweep.experiment!r}, {runs} "
                  f"({count(len(sweep.algorithms), 'algorithm')}, {count(len(sweep.densities), 'density')}, "
                  f"{count(len(sweep.seeds), 'seed')}; {len(done)} FINISHED before), "
                  f"{count(sweep.online_episodes, 'online episode')} each, results in {root}", flush=True)
            failed = run_sweep(sweep, raw, root, resume=resume, verbose=verbose,
                               log=functools.partial(print, file=sys.stdout, flush=True), job=job)
            status = status or (1 if failed else 0)
    return status


def _seed_list(text: str) -> tuple[int, ...]:
    """`--seeds 0,1`: distinct integers, in the order given."""
    try:
        seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of integers") from None
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: a seed given twice")
    return seeds


def _part(sweep, raw: dict, option: str, chosen: tuple, have: tuple, noun: str, part: dict):
    """A part of the sweep (`part`: its raw table with `option`'s selection), parsed, or one line naming
    what the file lacks; the file's own checks still apply to the part, and a part they refuse is refused
    in one line too."""
    from sweeps.spec import SweepError, parse

    given = ",".join(map(str, chosen))
    missing = [c for c in chosen if c not in have]
    if missing:
        raise UsageError(f"--{option} {given}: {sweep.source} has no {noun} {', '.join(map(str, missing))} "
                         f"(its {noun}s: {', '.join(map(str, have))})")
    try:
        return parse(part, sweep.source), part
    except SweepError as error:
        raise UsageError(f"--{option} {given}: {error}") from None


def _only_seeds(sweep, raw: dict, seeds: tuple[int, ...]):
    """The sweep restricted to some of its seeds (a part of it, for a session or a machine): the same
    cells, so the same run identities and numbers, as the whole sweep makes for those seeds."""
    return _part(sweep, raw, "seeds", seeds, sweep.seeds, "seed",
                 {**raw, "seeds": [s for s in sweep.seeds if s in seeds]})


def row_list(text: str) -> tuple[str, ...]:
    """`--rows dt,dt-frozen`: distinct row names, in the order given."""
    rows = tuple(part.strip() for part in text.split(","))
    if not all(rows):
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated list of row names")
    if len(set(rows)) != len(rows):
        raise argparse.ArgumentTypeError(f"{text!r}: a row given twice")
    return rows


def only_rows(sweep, raw: dict, rows: tuple[str, ...]):
    """The sweep restricted to some of the rows its file lists: the rows whose config changed (a new
    budget), run again beside an imported record of the rest. The same cells, so the same run identities
    and numbers, as the whole sweep makes for those rows (a frontier's targets come with their row, and a
    frontier setting no chosen row has is left out of the part; no identity reads it). A row whose helper
    row is not in the part plays its helper live, to the same numbers (docs/harness.md). Also what
    scripts/check_results.py expects of such a part."""
    from apdt import registry

    listed = tuple(raw["algorithms"])
    targets = [r for r in rows if r in sweep.algorithms and r not in listed]
    if targets:
        parents = ", ".join(dict.fromkeys(registry.parent(t) for t in targets))
        raise UsageError(f"--rows {','.join(rows)}: {', '.join(targets)} comes with its row {parents}: "
                         "give the row alone")
    part = {**raw, "algorithms": [a for a in listed if a in rows]}
    for knob in registry.FRONTIER_KNOBS:
        values = getattr(sweep, f"{knob}s")
        if values and not any(registry.frontier_row(r, values[0], knob) in sweep.algorithms
                              for r in part["algorithms"]):
            part.pop(f"{knob}s", None)
    return _part(sweep, raw, "rows", rows, listed, "row", part)


def _cores() -> int:
    """The CPUs Ray gives the trials (one each)."""
    import ray

    return int(ray.cluster_resources().get("CPU", 1)) or 1


def _sweep(args: argparse.Namespace) -> int:
    root = results_dir(args)
    status = _run_sweeps([args.sweep_file], root, args.resume, args.verbose, args.seeds, args.rows)
    if status != NOTHING_TO_DO:
        experiment = _load_sweep(args.sweep_file)[0].experiment
        where = f"--results {root} " if args.results else ""
        print(f"the report: apdt {where}report --experiment {experiment}", flush=True)
    return 0 if status == NOTHING_TO_DO else status


def _reproduce(args: argparse.Namespace) -> int:
    from apdt.results import tracking_uri
    from apdt_bench import stamp
    from sweeps.spec import SweepError, profile_sweeps, read_table, resolve

    root = results_dir(args)
    try:
        names = profile_sweeps(args.profile)
        files = [resolve(name) for name in names]
        experiments = [read_table(path)["experiment"] for path in files]
    except SweepError as error:
        raise UsageError(str(error)) from None
    uri = tracking_uri(root)
    prints = [stamp.fingerprint(root, path, experiment, uri)
              for path, experiment in zip(files, experiments, strict=True)]
    if all(stamp.up_to_date(root, e, f) for e, f in zip(experiments, prints, strict=True)):
        for path, experiment in zip(files, experiments, strict=True):
            print(f"sweep {path}: every run of experiment {experiment!r} is FINISHED in {root} and its "
                  "report is up to date; nothing to do", flush=True)
            print(f"report: {root / 'reports' / experiment / 'report.pdf'}")
        return 0
    return _reproduce_all(args, root, names)


def _reproduce_all(args: argparse.Namespace, root: Path, names: list[str]) -> int:
    """Every sweep of the profile (what is finished is not redone), then each report; an experiment all
    of whose runs finished, with its report built, is stamped so that the next call can tell at once."""
    from apdt.results import tracking_uri
    from apdt_bench import stamp
    from reports.build import ReportError, build_report
    from sweeps.spec import resolve

    status = _run_sweeps(names, root, resume=True, verbose=args.verbose)
    status = 0 if status == NOTHING_TO_DO else status
    for name in names:
        sweep, _ = _load_sweep(name)
        try:
            pdf = build_report(root, sweep.experiment, log=lambda line: print(line, flush=True),
                               rows=sweep.algorithms)
        except ReportError as error:  # e.g. every run of the experiment failed
            print(f"apdt reproduce: no report for {sweep.experiment}: {error}", file=sys.stderr)
            status = 1
            continue
        stamp.write(root, sweep.experiment, None if status else
                    stamp.fingerprint(root, resolve(name), sweep.experiment, tracking_uri(root)))
        print(f"report: {pdf}")
    return status


def _report(args: argparse.Namespace) -> int:
    from apdt.results import ResultsDB, ResultsUnavailableError, check_db, tracking_uri
    from reports.build import ReportError, build_report

    check_db(tracking_uri(results_dir(args)), reading=True)  # read only: never a schema written
    experiment = _chosen_experiment(args.experiment, ResultsDB.at(results_dir(args)))
    rows = _sweep_rows(experiment)
    try:
        if args.publish:
            from reports.publish import publish

            publish(results_dir(args), experiment, Path(args.publish).resolve(),
                    log=lambda line: print(line, flush=True), rows=rows)
            pdf = results_dir(args) / "reports" / experiment / "report.pdf"
        else:
            pdf = build_report(results_dir(args), experiment, log=lambda line: print(line, flush=True),
                               rows=rows)
    except ReportError as error:
        raise UsageError(str(error)) from None
    except OSError as error:  # e.g. a read-only results folder
        raise ResultsUnavailableError(f"{error.filename or results_dir(args)}: cannot write the report "
                                      f"({error.strerror}); make the folder writable or copy it") from None
    print(f"report: {pdf}")
    return 0


def _chosen_experiment(experiment: str | None, db) -> str:
    """`--experiment`, checked against the DB, or the DB's only experiment with FINISHED runs."""
    names = db.experiments() if db.exists() else []
    if experiment is None:
        if len(names) != 1:
            raise UsageError(f"{db.uri}: " + (f"holds the experiments {', '.join(names)}; choose one with "
                                              "--experiment" if names else "no finished runs yet"))
        return names[0]
    if db.exists() and experiment not in names:
        raise UsageError(f"--experiment={experiment}: no finished runs of it in {db.uri}; the experiments "
                         f"with results are {', '.join(names)}" if names else
                         f"--experiment={experiment}: {db.uri} holds no finished runs yet")
    return experiment


def _export(args: argparse.Namespace) -> int:
    from apdt.results import ResultsDB, check_db, tracking_uri
    from apdt.transfer import TransferError, export_runs

    root, target = results_dir(args), Path(args.path)
    if target.suffix != ".npz":
        raise UsageError(f"{target}: a record is written as a .npz file (with its .npz.json manifest)")
    check_db(tracking_uri(root), reading=True)
    db = ResultsDB.at(root)
    if not db.exists():
        raise UsageError(f"{db.uri}: no results DB (run `apdt sweep` first)")
    experiment = _chosen_experiment(args.experiment, db)
    try:
        meta = export_runs(db, root, experiment, target, rows=_sweep_rows(experiment))
    except TransferError as error:
        raise UsageError(str(error)) from None
    except OSError as error:  # e.g. a folder that does not exist or cannot be written
        raise UsageError(f"{error.filename or target}: cannot write the record ({error.strerror})") from None
    print(f"exported {meta['runs']} runs of {experiment!r} (seeds {', '.join(map(str, meta['seeds']))}; "
          f"{'; '.join(meta['machines'])}) to {target}")
    return 0


def _import(args: argparse.Namespace) -> int:
    from apdt.results import ResultsDB, check_db, tracking_uri
    from apdt.transfer import TransferError, import_runs, read_record

    root = results_dir(args)
    source = Path(args.path)
    try:
        record = read_record(source)  # the whole record checked before anything is written
    except TransferError as error:
        raise UsageError(str(error)) from None
    check_db(tracking_uri(root), reading=False)
    with writer_lock(root):  # not beside a sweep writing the same folder
        imported, skipped = import_runs(ResultsDB.at(root), root, record,
                                        log=lambda line: print(line, flush=True))
    print(f"imported {imported} runs into {root}" + (f"; {skipped} were there already" if skipped else ""))
    return 0


def _tune(args: argparse.Namespace) -> int:
    from apdt.results import check_db, tracking_uri
    from sweeps.launcher import shutdown_ray
    from sweeps.spec import SWEEPS_DIR
    from sweeps.tuning import SPACES, run_tuning, space

    sweep, raw = _load_sweep(args.sweep)
    algorithms = [a for a in args.algorithms.split(",") if a]
    for name in algorithms:
        try:
            space(name)
        except (KeyError, ValueError):
            raise UsageError(f"--algorithms: {name!r} has no search space (tunable: {', '.join(SPACES)}, "
                             "or a class with a `search_space`)") from None
    if args.trials < 1:
        raise UsageError(f"--trials={args.trials}: must be >= 1")
    output = Path(args.output) if args.output else SWEEPS_DIR / "tuned" / f"{sweep.preset}.toml"
    root = results_dir(args)
    check_db(tracking_uri(root), reading=False)
    with writer_lock(root), contextlib.ExitStack() as stack:
        stack.callback(shutdown_ray)
        run_tuning(sweep, raw, root, algorithms, args.trials, output,
                   log=lambda line: print(line, flush=True))
    print(f"tuned values: {output}")
    return 0


def _ui(args: argparse.Namespace) -> int:
    from apdt.results import ResultsDB, ResultsUnavailableError, check_db, tracking_uri
    from apdt_bench import ui

    root = results_dir(args)
    uri = tracking_uri(root)
    check_db(uri, reading=True)
    if not ResultsDB(uri).exists():
        raise UsageError(f"{uri}: no results DB yet (run `apdt reproduce` or `apdt sweep` first)")
    if args.ready_timeout <= 0:
        raise UsageError(f"--ready-timeout={args.ready_timeout:g}: must be > 0 seconds")
    if ui.port_in_use(args.host, args.port):
        raise UsageError(f"--port={args.port}: something already answers on {args.host}:{args.port}; stop it "
                         "or choose another port")
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    command = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri, "--host", args.host,
               "--port", str(args.port)]
    if uri.startswith("sqlite:"):
        command += ["--default-artifact-root", (root / "artifacts").as_uri()]
    log = None if args.verbose else root / "ui.log"  # MLflow's and Uvicorn's banners and warnings
    base = f"http://{args.host}:{args.port}"
    print(f"starting the MLflow UI over {uri}" + (f" (its output: {log})" if log else ""), flush=True)

    def ready() -> None:
        print(f"MLflow UI on {base} (Ctrl-C stops it)", flush=True)
        db = ResultsDB(uri)
        for name in db.experiments():  # MLflow 3 opens on its GenAI welcome page: here are the runs pages
            print(f"  {name}: {base}/#/experiments/{db.experiment_id(name, create=False)}/runs", flush=True)

    try:
        return ui.serve(command, args.host, args.port, log, env, args.ready_timeout, ready)
    except ui.ServerError as error:
        raise ResultsUnavailableError(str(error)) from None
    except OSError as error:  # the log cannot be written (a read-only results folder)
        raise ResultsUnavailableError(f"{error.filename or root}: cannot write the UI's log "
                                      f"({error.strerror}); use --verbose to show it here instead") from None


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("apdt-bench")
    except PackageNotFoundError:  # a checkout run without installing it
        from apdt_bench import __version__

        return __version__


def build_parser() -> argparse.ArgumentParser:
    from apdt import registry
    from apdt.scenario import PRESETS
    from sweeps.spec import PROFILES, profile_sweeps, sweep_names

    parser = OneLineParser(prog="apdt", description="apdt-bench: re-run the APDT paper's experiments.")
    parser.add_argument("--version", action="version", version=f"apdt-bench {_version()}")
    parser.add_argument("--results", metavar="DIR",
                        help="results folder (default: $APDT_RESULTS or ./results)")
    parser.add_argument("--verbose", action="store_true",
                        help="show Ray's and MLflow's own banners and INFO lines (otherwise they go to "
                             "<results>/ray/driver.log)")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    def verb(*names, **kwargs) -> argparse.ArgumentParser:
        """A verb that also takes --results after it (`apdt reproduce --results DIR`)."""
        sub = verbs.add_parser(*names, **kwargs)
        sub.add_argument("--results", metavar="DIR", default=argparse.SUPPRESS,
                         help="results folder (default: $APDT_RESULTS or ./results)")
        sub.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS,
                         help="show Ray's and MLflow's own banners and INFO lines")
        return sub

    sim = verb("simulate", help="run policies in a scenario and print per-episode metrics",
                description="Run policies in one scenario; every policy meets the same "
                            "users (paired). Prints one line per episode and a summary.")
    sim.add_argument("--preset", choices=list(PRESETS),
                     help="scenario preset (default: the --model's own, else binding, as in the sweeps)")
    population = sim.add_mutually_exclusive_group()
    population.add_argument("--density", type=float, help="dynamic population with mean rho users")
    population.add_argument("--num-users", type=int, help="fixed population of N users")
    sim.add_argument("--policy", action="append", metavar="NAME",
                     help=f"policy (repeat or comma-separate); one of {', '.join(registry.names())} "
                          "(default: the --model's algorithm, else hover-oldest, fly-oldest, random)")
    sim.add_argument("--episodes", type=int, default=10, help="episodes per policy (default: 10)")
    sim.add_argument("--seed", type=int, default=0, help="run seed (default: 0)")
    sim.add_argument("--num-envs", type=int, default=16,
                     help="episodes simulated side by side (default: 16); results do not depend on it")
    sim.add_argument("--model", metavar="PATH",
                     help="a pre-trained model (.npz from <results>/models/ or a run's checkpoint) to "
                          "deploy, learning off, as its own algorithm (or the one --policy); dt and apdt "
                          "need one")
    sim.add_argument("--sweep", metavar="FILE",
                     help="a sweep file whose [plugins] and [variants] --policy may name (its preset is "
                          "the default --preset)")
    sim.set_defaults(run=_simulate, policy=None)

    col = verb("collect", help="train the expert and collect the offline datasets",
                description="Pre-train the expert (TD3-Lag, default config) in all training "
                            "populations together, as a sweep's td3-lag row is (cached under "
                            "<results>/models/, resumed from its checkpoint), then in each population "
                            "collect episodes with small action noise and keep those within the budget, "
                            "under <results>/datasets/.")
    col.add_argument("--preset", default="binding", choices=list(PRESETS),
                     help="scenario preset of the training scenarios (default: binding)")
    col.add_argument("--users", default="11,13,15", help="fixed populations (default: 11,13,15)")
    col.add_argument("--expert-steps", type=int, default=100_000,
                     help="slots collected per training scenario (default: 100000, the paper's)")
    col.add_argument("--noise", type=float, default=0.05,
                     help="std of the Gaussian action noise while collecting (default: 0.05)")
    col.add_argument("--expert", default="td3-lag", metavar="NAME",
                     help="the expert policy (default: td3-lag, the paper's); any registered algorithm")
    col.add_argument("--pretrain-episodes", type=int,
                     help="the expert's pre-training episodes over all populations (default: 1920)")
    col.add_argument("--seed", type=int, default=0, help="run seed (default: 0)")
    col.add_argument("--num-envs", type=int, default=16, help="episodes collected side by side")
    col.set_defaults(run=_collect)

    swp = verb("sweep", help="run a sweep definition through Ray Tune into the results DB",
                description="Run a sweep file (a name in sweeps/: "
                            f"{', '.join(sweep_names())}; sweeps/NAME; "
                            "or a path; with or without .toml): expert data, pre-training, the online grid. "
                            "Runs already FINISHED in the DB are not redone; with all of them FINISHED, "
                            "nothing runs.")
    swp.add_argument("sweep_file", metavar="SWEEP",
                     help="sweep file: a name in sweeps/, sweeps/NAME or a path, with or without .toml")
    swp.add_argument("--resume", action="store_true",
                     help="continue an interrupted sweep from its trial checkpoints")
    swp.add_argument("--seeds", type=_seed_list, metavar="S,S",
                     help="run only these of the file's seeds (a part of the sweep; the rest later, or on "
                          "another machine: docs/harness.md)")
    swp.add_argument("--rows", type=row_list, metavar="A,A",
                     help="run only these of the file's rows (e.g. the rows whose budget changed, beside "
                          "an imported record of the rest: docs/harness.md)")
    swp.set_defaults(run=_sweep)

    rep = verb("reproduce", help="the whole pipeline: data, pre-training, sweeps, report",
                description="Every sweep of a profile, then its report (resumes what an earlier "
                            "call left unfinished).")
    rep.add_argument("--profile", default="quick", choices=list(PROFILES),
                     help="budget profile (default: quick, about half an hour on 2 cores; paper and "
                          "ablation take hours): its sweep files, in order: "
                          + "; ".join(f"{name}: {', '.join(profile_sweeps(name, strict=False))}"
                                      for name in PROFILES))
    rep.set_defaults(run=_reproduce)

    rpt = verb("report", help="build the PDF report from the results DB alone",
                description="Figures, claims table and per-density tables of one experiment, "
                            "under <results>/reports/<experiment>/.")
    rpt.add_argument("--experiment",
                     help="MLflow experiment (default: the DB's only experiment with finished runs)")
    rpt.add_argument("--publish", metavar="DIR",
                     help="also copy claims.md, per_density.md and the figures to DIR with a provenance.md "
                          "(e.g. docs/results/paper); runs of another protocol are refused")
    rpt.set_defaults(run=_report)

    exp = verb("export", help="write an experiment's runs to one file, for another results folder",
               description="The newest FINISHED run of every cell of an experiment (tags, params, every "
                           "metric's history, the artifacts the report reads, the stage clocks) to one "
                           ".npz record with a SHA-256 manifest: a sweep split over sessions or machines "
                           "(docs/harness.md).")
    exp.add_argument("path", metavar="FILE.npz", help="the record to write (and FILE.npz.json)")
    exp.add_argument("--experiment",
                     help="MLflow experiment (default: the DB's only experiment with finished runs)")
    exp.set_defaults(run=_export)

    imp = verb("import", help="add the runs of an exported record to this results folder",
               description="Write a record's runs into the results DB as FINISHED runs; cells it holds "
                           "already are skipped, and a sweep run afterwards does not redo the imported "
                           "cells. Refuses a record of another protocol.")
    imp.add_argument("path", metavar="FILE.npz", help="a record written by `apdt export`")
    imp.set_defaults(run=_import)

    tun = verb("tune", help="Optuna search, the same trial budget for every learned algorithm",
                description="Tune each learned algorithm with the same number of trials (one "
                            "online run at the Fig. 3 density with the base sweep's budgets, on a "
                            "seed no sweep uses); writes the best values to sweeps/tuned/.")
    tun.add_argument("--sweep", default="quick",
                     help="base sweep whose budgets a trial uses (default: quick)")
    tun.add_argument("--trials", type=int, default=4, help="trials per algorithm (default: 4)")
    tun.add_argument("--algorithms", default="apdt,dt,td3-lag,sac-lag,ipo",
                     help="comma-separated algorithms or variants (default: the five learned algorithms)")
    tun.add_argument("--output", help="TOML to write (default: sweeps/tuned/<preset>.toml)")
    tun.set_defaults(run=_tune)

    ui = verb("ui", help="the MLflow UI over the results DB",
               description="Serve the MLflow UI over the same DB (127.0.0.1 unless told).")
    ui.add_argument("--host", default="127.0.0.1", help="bind address (default: 127.0.0.1)")
    ui.add_argument("--port", type=int, default=5000, help="port (default: 5000)")
    ui.add_argument("--ready-timeout", type=float, default=300.0, metavar="S",
                    help="seconds to wait for the server to answer (default: 300; it takes 5-45 s)")
    ui.set_defaults(run=_ui)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (UsageError, FolderBusyError) as error:  # the lock's refusal: the user picks the folder
        print(f"apdt {args.verb}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except EnvironmentFaultError as error:  # the DB, a server, a cluster: one line, what to do
        print(f"apdt {args.verb}: error: {error}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
