"""Whether a finished experiment has anything left to do, told without MLflow, Ray or torch.

After `apdt reproduce` has finished every run of a sweep and built its report, it writes a stamp beside
the report: a fingerprint of everything that could make a later call do something else (the sweep file,
the suite's code and tuned values, the experiment's runs in the DB, the datasets). A later call whose
fingerprint equals the stamp has nothing to do: no run to start, and a report built from the same DB.
Any difference (a changed file, a new or re-opened run, a dataset touched) and the call takes the full
path, which checks every run's identity. With a tracking server (not the embedded SQLite DB) there is no
fingerprint, and every call takes the full path.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import sqlite3
from pathlib import Path

STAMP_FILE = "up_to_date.json"
PACKAGES = ("apdt", "baselines", "sweeps", "reports", "apdt_bench")
"""The suite's own packages, whose code and tuned values decide run identities and the report."""


@functools.cache
def _code_digest() -> str:
    """Read once per process: `apdt reproduce` fingerprints every sweep of a profile with it."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*")):
            if path.suffix in (".py", ".toml") and path.is_file():
                digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _runs_digest(db_path: Path, experiment: str) -> str | None:
    """The experiment's runs as the DB holds them (id, status, times, deleted or not), or None when the
    DB cannot be read without writing (absent, locked, another schema)."""
    if not db_path.is_file():
        return None
    try:
        with contextlib.closing(sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=5)) as db:
            rows = db.execute(
                "SELECT r.run_uuid, r.status, r.start_time, r.end_time, r.lifecycle_stage FROM runs r "
                "JOIN experiments e ON r.experiment_id = e.experiment_id WHERE e.name = ? "
                "ORDER BY r.run_uuid", (experiment,)).fetchall()
    except sqlite3.Error:
        return None
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest() if rows else None


def _datasets_digest(root: Path) -> str:
    """Every file under <results>/datasets by name, size and modification time."""
    folder = root / "datasets"
    entries = [(str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns)
               for p in sorted(folder.rglob("*")) if p.is_file()] if folder.is_dir() else []
    return hashlib.sha256(json.dumps(entries).encode()).hexdigest()


def fingerprint(root: Path, sweep_file: Path, experiment: str, tracking_uri: str) -> str | None:
    """What a stamp must equal for `experiment` (run from `sweep_file`) to have nothing to do, or None
    where it cannot be told cheaply (a tracking server, no DB, no runs)."""
    db_path = Path(root).resolve() / "mlflow.db"
    if tracking_uri != f"sqlite:///{db_path}":
        return None
    runs = _runs_digest(db_path, experiment)
    if runs is None:
        return None
    parts = {"sweep_file": hashlib.sha256(Path(sweep_file).read_bytes()).hexdigest(),
             "code": _code_digest(), "runs": runs, "datasets": _datasets_digest(Path(root))}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def stamp_path(root: Path, experiment: str) -> Path:
    return Path(root) / "reports" / experiment / STAMP_FILE


def up_to_date(root: Path, experiment: str, current: str | None) -> bool:
    """True when the stamp of `experiment` equals `current` and its report is there."""
    path = stamp_path(root, experiment)
    if current is None or not path.is_file() or not (path.parent / "report.pdf").is_file():
        return False
    try:
        return json.loads(path.read_text()).get("fingerprint") == current
    except (OSError, ValueError, AttributeError):
        return False


def write(root: Path, experiment: str, current: str | None) -> None:
    """Stamp `experiment` as finished with its report built (nothing is written without a fingerprint)."""
    path = stamp_path(root, experiment)
    if current is None:
        path.unlink(missing_ok=True)
        return
    path.write_text(json.dumps({"fingerprint": current}) + "\n")
