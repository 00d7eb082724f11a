"""The results database (docs/protocol.md §6): MLflow, embedded SQLite under the results folder unless
MLFLOW_TRACKING_URI names a tracking server. Every read and write of runs goes through here.

A run is one (algorithm, density, seed) cell of a sweep. Its identity is `config_hash`, the hash of
everything that determines its numbers; a FINISHED run with the same hash is never redone, which is what
makes an interrupted sweep resumable without lost or duplicated runs.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import platform
import shutil
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PROTOCOL = "7"
"""The protocol a run follows, as its `protocol` tag (docs/protocol.md): 3 = the paper's heads and claims as
written, one TD3-Lag for the expert, the row and DT's helper, one pre-training budget for the DRL methods;
4 = 3 with runs that say whether they learn (`improved`, `improvement`; `convergence_episode` read on
improving runs only) beside frozen controls (§5.3); 5 = 4 with the episodes that do not depend on each
other (frozen controls, heuristics, every evaluation) played side by side in batches, which draws the
exploring and random policies' noise in another order; 6 = 5 with DT's and APDT's own actions held in their
context (and in APDT's online prompts) with the user component at the chosen row's centre, as the datasets
hold it (the same users chosen; before, the context held the head's raw a3, where the datasets hold a3 at bin
centres whenever someone is present); 7 = 6 with the extension's relative head computing its move only at
the rows a slot uses (the same function in another float order: the cloners' numbers move, `bc-paced` 37.44
to 37.98 in `quick`; the paper-stack rows do not), from which the paper profile's DT and APDT pre-train to
their measured held-out plateau (sweeps/paper.toml).
`apdt report --publish` publishes only runs of the current protocol."""


def stage_times(root: Path) -> dict[str, dict[str, float]]:
    """experiment -> stage -> wall seconds the driver spent in it (summed over resumed calls)."""
    path = Path(root) / "timings.json"
    return json.loads(path.read_text()) if path.exists() else {}


def add_stage_time(root: Path, experiment: str, stage: str, seconds: float) -> None:
    times = stage_times(root)
    stages = times.setdefault(experiment, {})
    stages[stage] = stages.get(stage, 0.0) + seconds
    tmp = Path(root) / "timings.json.tmp"
    tmp.write_text(json.dumps(times, indent=1, sort_keys=True))
    os.replace(tmp, Path(root) / "timings.json")


class StageClock:
    """A stage's wall time into `timings.json` while it runs (every `every` seconds, from a thread) and
    when it ends, so that a driver killed mid-stage (SIGKILL: no `finally`) loses at most `every` seconds
    of it and a resumed sweep adds the rest. One `with` per instance."""

    def __init__(self, root: Path, experiment: str, stage: str, every: float = 60.0) -> None:
        self.root, self.experiment, self.stage, self.every = Path(root), experiment, stage, every
        self.lock = threading.Lock()

    def _add(self) -> None:
        with self.lock:
            now = time.monotonic()
            add_stage_time(self.root, self.experiment, self.stage, now - self.last)
            self.last = now

    def _tick(self) -> None:
        while not self.stop.wait(self.every):
            try:
                self._add()
            except (OSError, ValueError):  # a full disk or a damaged file: the stage's end tries again
                continue

    def __enter__(self) -> StageClock:
        self.last = time.monotonic()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._tick, name=f"clock-{self.stage}", daemon=True)
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join()
        self._add()


RUN_TAGS = ("algorithm", "density", "seed", "profile", "git_sha", "config_hash", "dataset_sha256")
METRICS_PER_BATCH = 900  # MLflow accepts at most 1000 metrics in one log_batch


def tracking_uri(results: Path) -> str:
    """MLFLOW_TRACKING_URI if set, else the embedded SQLite DB `<results>/mlflow.db` (absolute path)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path(results).resolve() / 'mlflow.db'}"


def uri_origin(uri: str) -> str:
    """Where a tracking URI came from, for messages: the variable, or the default."""
    if os.environ.get("MLFLOW_TRACKING_URI") == uri:
        return f"MLFLOW_TRACKING_URI={uri!r}"
    return f"the results DB {uri!r} (the default without MLFLOW_TRACKING_URI)"


def check_cluster(uri: str, ray_address: str | None) -> None:
    """A SQLite file is not reachable from the workers of a remote Ray cluster: refuse the pair."""
    local = ray_address in (None, "", "local", "auto") or ray_address.startswith(("127.0.0.1", "localhost"))
    if uri.startswith("sqlite:") and not local:
        raise ValueError(f"{uri_origin(uri)}: a SQLite DB cannot be shared with the Ray cluster at "
                         f"RAY_ADDRESS={ray_address!r}; point MLFLOW_TRACKING_URI at a tracking server")


class EnvironmentFaultError(RuntimeError):
    """Something outside the suite (the DB, a tracking server, a cluster) cannot be used as it is; the
    command line says the message in one line and exits 1."""


class ResultsUnavailableError(EnvironmentFaultError):
    """The results DB cannot be used as it is (corrupt, empty, unreachable); the message says what to do."""


SERVER_TIMEOUT_S = 10.0
"""How long a tracking server gets to answer its health check."""


def check_db(uri: str, reading: bool) -> None:
    """Before MLflow touches it: an embedded DB that exists must be a readable MLflow DB (an empty file
    too, when only reading: the report never writes a schema into it); a server must answer."""
    import sqlite3
    import urllib.error
    import urllib.request

    if uri.startswith("sqlite:"):
        path = Path(uri.removeprefix("sqlite:///"))
        if not path.exists() or (path.stat().st_size == 0 and not reading):
            return
        try:
            # read-write where the file allows it (never creating it): a process killed inside a write
            # leaves a hot journal, which only a writable connection rolls back to the last commit;
            # read-only, SQLite refuses the file ("attempt to write a readonly database")
            with contextlib.closing(sqlite3.connect(f"file:{path}?mode=rw", uri=True)) as db:
                if db.execute("PRAGMA quick_check").fetchone()[0] != "ok":
                    raise sqlite3.DatabaseError("quick_check failed")
                db.execute("SELECT count(*) FROM experiments").fetchone()
        except sqlite3.Error as error:
            journal = Path(f"{path}-journal")
            hint = (f"; {journal.name} beside it needs write access to the folder to roll back"
                    if journal.exists() else "")
            raise ResultsUnavailableError(
                f"{path}: not a readable MLflow DB ({error}{hint}); restore it, or move it aside to start a "
                "new one") from None
        return
    if uri.startswith(("http://", "https://")):
        try:
            with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=SERVER_TIMEOUT_S):
                pass
        except (urllib.error.URLError, OSError) as error:
            reason = getattr(error, "reason", error)
            raise ResultsUnavailableError(
                f"{uri_origin(uri)}: no tracking server answers ({reason}); start it, or unset "
                "MLFLOW_TRACKING_URI to use the results folder's own DB") from None


def flatten_params(config: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> {"a.b": "value"} as MLflow params (strings)."""
    out: dict[str, str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_params(value, f"{name}."))
        else:
            out[name] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)
    return out


@functools.cache
def git_sha() -> str:
    """The commit of the code that produced a run ('unknown' outside a git checkout)."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


SOURCE_SUFFIXES = (".py", ".toml")
"""Untracked files with these suffixes are code a run may have used (a plugin, a sweep file)."""


@functools.cache
def git_dirty(extra: tuple[str, ...] = (), checkout: str | None = None) -> str:
    """'1' when the run's code is not the commit's alone: tracked files differ from it, an untracked,
    not ignored source file (SOURCE_SUFFIXES) lies in the checkout, or a file of `extra` (the modules a
    sweep file's `[plugins]` loaded) is not tracked (outside the checkout, untracked, or in an ignored
    folder); '0' when none is; 'unknown' outside a git checkout. The tag `git_dirty`, which provenance
    reports. `checkout`: a folder of the checkout to ask (default: this package's). Asked once per process
    and arguments: a sweep's code is taken as it was when its first run started."""
    import subprocess

    here = Path(checkout) if checkout else Path(__file__).resolve().parent
    try:
        def git(*args: str) -> subprocess.CompletedProcess:
            return subprocess.run(["git", "--no-optional-locks", *args], capture_output=True, text=True,
                                  timeout=10, cwd=here)

        top = git("rev-parse", "--show-toplevel")
        changed = git("status", "--porcelain", "--untracked-files=no")
        untracked = git("ls-files", "-z", "--others", "--exclude-standard", "--full-name", ":/")
        tracked = git("ls-files", "-z", "--full-name", ":/")
        if top.returncode or changed.returncode or untracked.returncode or tracked.returncode:
            return "unknown"
        root = Path(top.stdout.strip()).resolve()
        loose = [n for n in untracked.stdout.split("\0") if n.endswith(SOURCE_SUFFIXES)]
        held = {root / n for n in tracked.stdout.split("\0") if n}
        uncommitted = [f for f in (Path(name).resolve() for name in extra) if f not in held]
        return "1" if changed.stdout.strip() or loose or uncommitted else "0"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def memory_gib() -> str:
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        return f"{pages * size / 2**30:.0f} GiB"
    except (ValueError, OSError):
        return "unknown"


@functools.cache
def machine() -> str:
    """The machine a run ran on (its `machine` tag: OS, CPU model, cores, memory; not the host name, which a
    new container of the same machine changes): the same seed and config give the same numbers on one
    machine, not necessarily on another CPU, so provenance names the machines of its runs."""
    cpu = f"CPU {cpu_model()}, {os.cpu_count()} cores"
    return f"{platform.system()} {platform.machine()}, {cpu}, {memory_gib()}"


@functools.cache
def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("apdt-bench", "torch", "numpy", "ray", "mlflow", "optuna", "gymnasium", "numba"):
        try:
            out[f"version.{name}"] = version(name)
        except PackageNotFoundError:
            out[f"version.{name}"] = "absent"
    return out


def datasets_read(tags: Mapping[str, str]) -> str | None:
    """The digest of the datasets a run read (its `dataset_sha256` tag), or None for a run whose sweep
    collected none (its tags then name no dataset file)."""
    return tags["dataset_sha256"] if any(k.startswith("dataset_sha256.") for k in tags) else None


def newest_per_cell(runs: Sequence[Any], rows: Sequence[str] | None = None) -> list:
    """The newest of `runs` (MLflow runs, oldest first, as `ResultsDB.runs` gives them) in each
    (algorithm, density, seed) cell, of `rows` only if given: the runs the report reads."""
    newest: dict[tuple[str, str, str], Any] = {}
    for run in runs:  # a later run of a cell supersedes an earlier one
        tags = run.data.tags
        if rows is None or tags["algorithm"] in rows:
            newest[(tags["algorithm"], tags["density"], tags["seed"])] = run
    return list(newest.values())


@dataclass
class ResultsDB:
    """MLflow access for one tracking URI; `experiment` is created on first use (in the driver)."""

    uri: str
    artifacts: Path | None = None
    """Where an embedded DB keeps artifacts (`<results>/artifacts`); a server decides its own."""

    @classmethod
    def at(cls, results: Path) -> ResultsDB:
        uri = tracking_uri(results)
        return cls(uri, Path(results).resolve() / "artifacts" if uri.startswith("sqlite:") else None)

    def exists(self) -> bool:
        """False for an embedded DB that was never written (a server is assumed to be there)."""
        return not self.uri.startswith("sqlite:") or Path(self.uri.removeprefix("sqlite:///")).exists()

    @property
    def client(self):
        if "_client" not in self.__dict__:
            from mlflow import MlflowClient

            if self.uri.startswith("sqlite:"):
                Path(self.uri.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
            self._client = MlflowClient(tracking_uri=self.uri)
        return self._client

    def experiment_id(self, name: str, create: bool = True) -> str | None:
        found = self.client.get_experiment_by_name(name)
        if found is not None:
            return found.experiment_id
        if not create:
            return None
        location = None if self.artifacts is None else (self.artifacts / name).as_uri()
        return self.client.create_experiment(name, artifact_location=location)

    def experiments(self) -> list[str]:
        """Names of the experiments that hold at least one FINISHED run, in name order."""
        names = [e.name for e in self.client.search_experiments()]
        return sorted(n for n in names if self.runs(n))

    # ------------------------------------------------------------------ writing one run
    def finished_run(self, experiment: str, key: str) -> str | None:
        """The id of a FINISHED run with this config hash, if one exists."""
        exp = self.experiment_id(experiment, create=False)
        if exp is None:
            return None
        query = f"tags.config_hash = '{key}' and attributes.status = 'FINISHED'"
        runs = self.client.search_runs([exp], query, max_results=1)
        return runs[0].info.run_id if runs else None

    def start_run(self, experiment: str, name: str, tags: Mapping[str, Any],
                  params: Mapping[str, str]) -> str:
        from mlflow.entities import Param

        run = self.client.create_run(self.experiment_id(experiment),
                                     tags={k: str(v) for k, v in tags.items()}, run_name=name)
        items = [Param(k, v) for k, v in sorted(params.items())]
        for i in range(0, len(items), 100):  # params per log_batch are capped at 100
            self.client.log_batch(run.info.run_id, params=items[i:i + 100])
        return run.info.run_id

    def reopen(self, run_id: str) -> None:
        """A retried trial continues its run: back to RUNNING."""
        self.client.update_run(run_id, status="RUNNING")

    def logged_steps(self, run_id: str, key: str = "aoi") -> set[int]:
        return {m.step for m in self.client.get_metric_history(run_id, key)}

    def mark_stale(self, experiment: str) -> list[str]:
        """Runs left RUNNING by a killed sweep become KILLED (called while no trial runs)."""
        stale = [r.info.run_id for r in self.runs(experiment, "RUNNING")]
        for run_id in stale:
            self.finish(run_id, "KILLED")
        return stale

    def log_rows(self, run_id: str, rows: Iterable[tuple[int, Mapping[str, float]]]) -> None:
        """Per-episode metrics, step = episode index, in as few batches as MLflow allows."""
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        metrics = [Metric(k, float(v), now, step) for step, row in rows for k, v in sorted(row.items())]
        for i in range(0, len(metrics), METRICS_PER_BATCH):
            self.client.log_batch(run_id, metrics=metrics[i:i + METRICS_PER_BATCH])

    def log_summary(self, run_id: str, summary: Mapping[str, float]) -> None:
        self.log_rows(run_id, [(0, summary)])

    def log_artifacts(self, run_id: str, files: Iterable[Path]) -> None:
        for path in files:
            self.client.log_artifact(run_id, str(path))

    def finish(self, run_id: str, status: str = "FINISHED") -> None:
        self.client.set_terminated(run_id, status=status)

    # ------------------------------------------------------------------ reading for the report
    def runs(self, experiment: str, status: str = "FINISHED") -> list:
        """Runs of an experiment with this status, oldest first."""
        exp = self.experiment_id(experiment, create=False)
        if exp is None:
            return []
        out, token = [], None
        while True:
            page = self.client.search_runs([exp], f"attributes.status = '{status}'", max_results=1000,
                                           order_by=["attributes.start_time ASC"], page_token=token)
            out.extend(page)
            token = page.token
            if not token:
                return out

    def history(self, run_id: str, key: str) -> list[tuple[int, float]]:
        """(step, value) of one metric, by step."""
        return sorted((m.step, m.value) for m in self.client.get_metric_history(run_id, key))

    def local_artifacts(self, experiment: str, run_id: str) -> Path | None:
        """An embedded DB's artifact folder of a run, found under the results folder itself (so a moved or
        copied results folder still finds its artifacts, whatever absolute path the DB recorded)."""
        return None if self.artifacts is None else self.artifacts / experiment / run_id / "artifacts"

    def artifact_names(self, experiment: str, run_id: str) -> list[str]:
        """The run's artifacts: under the results folder if they are there, else where the DB says."""
        local = self.local_artifacts(experiment, run_id)
        if local is not None and local.is_dir():
            return sorted(p.name for p in local.iterdir())
        try:
            return [a.path for a in self.client.list_artifacts(run_id)]
        except OSError:  # the recorded location is gone too (a moved folder of another layout)
            return []

    def download(self, run_id: str, name: str, dst: Path, experiment: str | None = None) -> Path:
        dst.mkdir(parents=True, exist_ok=True)
        local = None if experiment is None else self.local_artifacts(experiment, run_id)
        if local is not None and (local / name).is_file():
            return Path(shutil.copy2(local / name, dst / name))
        os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
        from mlflow.artifacts import download_artifacts

        return Path(download_artifacts(run_id=run_id, artifact_path=name, dst_path=str(dst),
                                       tracking_uri=self.uri))
