"""Faults a sweep meets (docs/harness.md, the fault table): a second writer, kill -9 and resume, corrupted
cached models, bad sweep files and an unusable results DB. Each runs the real `apdt` command."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apdt.results import ResultsDB, check_db
from tests.test_harness import tiny_sweep
from tests.test_sweeps import REPO, finished_count, finished_steps

TD3 = "[config.td3-lag]\nnum_envs = 4\nhidden = 16\nwarmup_steps = 200\n"


def command(root: Path, *argv: str) -> list[str]:
    return [sys.executable, "-m", "apdt_bench.cli", "--results", str(root), *argv]


def environment() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("MLFLOW_TRACKING_URI", None)
    env.pop("RAY_ADDRESS", None)
    return env


def running_steps(path: Path) -> int:
    """Episodes a RUNNING run has logged so far (read with sqlite3, as the sweep writes)."""
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as connection:
            return connection.execute(
                "SELECT count(DISTINCT m.step) FROM metrics m JOIN runs r ON m.run_uuid = r.run_uuid "
                "WHERE r.status = 'RUNNING' AND m.key = 'aoi'").fetchone()[0]
    except sqlite3.Error:
        return 0


def wait_for(condition, seconds: float = 240) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not condition():
        time.sleep(0.2)
    assert condition(), "timed out"


def test_a_second_writer_is_refused_in_one_line_and_no_run_doubles(tmp_path):
    path = tiny_sweep(tmp_path, algorithms=("slow", "hover-oldest"), extra="[config.slow]\nsleep_s = 0.3\n")
    root = tmp_path / "results"
    first = subprocess.Popen(command(root, "sweep", str(path)), env=environment(),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    lock = root / ".writer.lock"
    wait_for(lambda: lock.exists() and lock.read_text().strip() == str(first.pid))
    time.sleep(1.0)
    second = subprocess.run(command(root, "sweep", str(path)), env=environment(), capture_output=True,
                            text=True, timeout=120)
    assert second.returncode == 2
    assert second.stderr.strip().splitlines() == [
        f"apdt sweep: error: {root}: in use by another apdt process (pid {first.pid}); wait for it to end "
        "or use another --results"]
    assert first.wait(timeout=240) == 0
    assert set(finished_steps(ResultsDB.at(root), "tiny")) == {"slow-rho4-s0", "hover-oldest-rho4-s0"}


def kill_9_sweep_file(folder: Path) -> Path:
    """One learning td3-lag row beside a heuristic, long enough to be killed halfway."""
    path = tiny_sweep(folder, algorithms=("hover-oldest", "td3-lag"), episodes=40, extra=TD3,
                      top="pretrain_episodes = 8")
    path.write_text(path.read_text().replace("checkpoint_every = 2", "checkpoint_every = 5"))
    return path


def td3_history(results: ResultsDB) -> list[tuple[int, float]]:
    (run,) = [r for r in results.runs("tiny") if r.info.run_name == "td3-lag-rho4-s0"]
    return results.history(run.info.run_id, "aoi")


@pytest.fixture(scope="module")
def uninterrupted_td3_history(tmp_path_factory) -> list[tuple[int, float]]:
    """The kill-9 sweep run through once: what both kill-9 cases must end with (run once for both)."""
    folder = tmp_path_factory.mktemp("uninterrupted")
    done = subprocess.run(command(folder / "results", "sweep", str(kill_9_sweep_file(folder))),
                          env=environment(), capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return td3_history(ResultsDB.at(folder / "results"))


@pytest.mark.parametrize("damage", ["none", "checkpoint lost", "state cut short"])
def test_kill_9_mid_sweep_then_resume_matches_an_uninterrupted_sweep(tmp_path, damage,
                                                                    uninterrupted_td3_history):
    """SIGKILL of the whole process group while a learning td3-lag run is halfway: the same command again
    marks the stale run, finishes every cell once with each step logged once, and td3-lag's history is
    the uninterrupted sweep's. Also when the kill left Tune's state naming a checkpoint that is gone (it
    struck while Ray replaced one), or Tune's state file cut short (it struck while Ray wrote it): the
    stage then runs again as a fresh grid."""
    root, path = tmp_path / "results", kill_9_sweep_file(tmp_path / "b")
    first = subprocess.Popen(command(root, "sweep", str(path)), env=environment(),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    wait_for(lambda: finished_count(root / "mlflow.db") >= 1 and running_steps(root / "mlflow.db") >= 10)
    os.killpg(first.pid, signal.SIGKILL)
    first.wait(timeout=60)
    db = ResultsDB.at(root)
    assert [r.info.run_name for r in db.runs("tiny", "RUNNING")] == ["td3-lag-rho4-s0"], "killed too late"
    # both rows' models need no datasets: their runs are the pretrain stage's
    stage = root / "ray" / "tiny-pretrain"
    if damage == "checkpoint lost":
        lost = [p for p in stage.glob("*/checkpoint_*") if p.is_dir()]
        assert lost
        for folder in lost:
            shutil.rmtree(folder)
    if damage == "state cut short":
        state = sorted(stage.glob("experiment_state-*.json"))[-1]
        state.write_bytes(state.read_bytes()[: state.stat().st_size // 2])
    again = subprocess.run(command(root, "sweep", str(path), "--resume"), env=environment(),
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-2000:]
    assert "1 run left RUNNING by an interrupted sweep marked KILLED" in again.stdout
    if damage == "checkpoint lost":
        assert "their last checkpoint is gone" in again.stdout
    if damage == "state cut short":
        assert "Tune's saved state is unreadable" in again.stdout
    steps = finished_steps(db, "tiny")  # fails on a cell FINISHED twice
    assert steps == {"hover-oldest-rho4-s0": list(range(40)), "td3-lag-rho4-s0": list(range(40))}
    assert db.runs("tiny", "RUNNING") == []
    assert td3_history(db) == uninterrupted_td3_history


def test_corrupted_cached_models_are_said_moved_aside_and_rebuilt(tmp_path):
    path = tiny_sweep(tmp_path, algorithms=("td3-lag", "random"), extra=TD3, top="pretrain_episodes = 8")
    root = tmp_path / "results"
    assert subprocess.run(command(root, "sweep", str(path)), env=environment(), capture_output=True,
                          timeout=300).returncode == 0
    models = sorted((root / "models").glob("*.npz"))
    assert models
    for model in models:
        raw = bytearray(model.read_bytes())
        raw[len(raw) // 2] ^= 0xFF
        model.write_bytes(bytes(raw))
    path.write_text(path.read_text().replace("online_episodes = 6", "online_episodes = 7"))  # new runs
    again = subprocess.run(command(root, "sweep", str(path)), env=environment(), capture_output=True,
                           text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "Traceback" not in again.stdout + again.stderr
    for model in models:
        assert f"{model}: corrupted, expected sha256" in again.stdout
        assert (model.parent / f"{model.name}.corrupt").exists() and model.exists()  # rebuilt
    rebuilt = [line for line in again.stdout.splitlines() if "algorithm=td3-lag, seed=0 done" in line]
    assert rebuilt and "not redone" not in rebuilt[0]  # the progress counts it as work, not as there


@pytest.mark.parametrize("content, message", [
    (bytes(range(256)) * 8, "not UTF-8 text"),
    (b"seeds = [" + b", ".join(str(i).encode() for i in range(300_000)) + b"]\n", "bytes, more than a sweep"),
    (b"experiment = \n", "not valid TOML"),
])
def test_a_sweep_file_that_is_not_one_exits_2_in_one_line_writing_nothing(tmp_path, content, message):
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    root = tmp_path / "results"
    result = subprocess.run(command(root, "sweep", str(path)), env=environment(), capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert message in result.stderr and not root.exists()


def test_an_unusable_db_or_server_is_one_line_and_nothing_is_written(tmp_path):
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    (truncated / "mlflow.db").write_bytes(b"SQLite format 3\x00" + bytes(4000))
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "mlflow.db").write_bytes(b"")
    sweep = ["sweep", str(tiny_sweep(tmp_path / "s"))]
    server = {"MLFLOW_TRACKING_URI": "http://127.0.0.1:9"}
    cases = [(truncated, {}, "not a readable MLflow DB", [["report"], sweep]),
             (empty, {}, "not a readable MLflow DB", [["report"]]),  # a sweep starts an empty DB afresh
             (tmp_path / "none", server, "no tracking server answers", [["report"], sweep]),
             (tmp_path / "none", {"RAY_ADDRESS": "127.0.0.1:1"}, "RAY_ADDRESS='127.0.0.1:1': nothing answers",
              [sweep])]
    for root, extra, message, commands in cases:
        for argv in commands:
            start = time.monotonic()
            result = subprocess.run(command(root, *argv), env={**environment(), **extra}, capture_output=True,
                                    text=True, timeout=60)
            assert time.monotonic() - start < 30
            assert result.returncode == 1 and len(result.stderr.strip().splitlines()) == 1, result.stderr
            assert message in result.stderr
    assert (empty / "mlflow.db").stat().st_size == 0  # the report never writes a schema
    assert sorted(p.name for p in truncated.iterdir()) == ["mlflow.db"]
    assert not (tmp_path / "none").exists()


def test_a_db_left_with_a_hot_journal_is_rolled_back_to_its_last_commit(tmp_path):
    """A process killed inside a write leaves the DB beside a hot journal: the check before a sweep or a
    report rolls it back (SQLite's recovery) instead of calling the file unreadable."""
    live, left = tmp_path / "live.db", tmp_path / "left"
    left.mkdir()
    with contextlib.closing(sqlite3.connect(live, isolation_level=None)) as db:
        db.execute("PRAGMA journal_mode=DELETE")
        db.execute("CREATE TABLE experiments (name TEXT)")
        db.execute("INSERT INTO experiments VALUES ('committed')")
        db.execute("PRAGMA cache_size=1")  # the open write spills its pages into the file itself
        db.execute("BEGIN")
        db.executemany("INSERT INTO experiments VALUES (?)", [("x" * 500,)] * 2000)
        journal = live.with_name("live.db-journal")
        assert journal.stat().st_size > 0
        shutil.copy(live, left / "mlflow.db")  # what a kill at this moment leaves on disk
        shutil.copy(journal, left / "mlflow.db-journal")
        db.execute("ROLLBACK")
    check_db(f"sqlite:///{left / 'mlflow.db'}", reading=True)
    assert not (left / "mlflow.db-journal").exists()
    with contextlib.closing(sqlite3.connect(left / "mlflow.db")) as db:
        assert db.execute("SELECT name FROM experiments").fetchall() == [("committed",)]
