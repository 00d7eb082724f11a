"""Sweeps through Ray Tune: retries, failures, interruption and resume, and the CLI's refusals."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from apdt.results import ResultsDB
from apdt_bench.cli import main
from sweeps.launcher import run_sweep
from sweeps.spec import load
from tests.test_harness import tiny_sweep

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ray_session():
    import ray

    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    ray.init(address="local", num_cpus=2, log_to_driver=False, include_dashboard=False)
    yield
    ray.shutdown()


def finished_count(path: Path, status: str = "FINISHED") -> int:
    """Runs of `status`, read with sqlite3 so that polling never races the sweep's schema creation."""
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as connection:
            return connection.execute("SELECT count(*) FROM runs WHERE status = ?", (status,)).fetchone()[0]
    except sqlite3.Error:
        return 0


def finished_steps(db: ResultsDB, experiment: str) -> dict[str, list[int]]:
    """cell name -> logged episode steps of its FINISHED run; fails on a duplicated cell."""
    out: dict[str, list[int]] = {}
    for run in db.runs(experiment):
        name = run.info.run_name
        assert name not in out, f"{name} finished twice"
        out[name] = [s for s, _ in db.history(run.info.run_id, "aoi")]
    return out


def test_a_crashing_trial_is_retried_and_a_nan_trial_fails(tmp_path, ray_session, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    marker = tmp_path / "crashed"
    path = tiny_sweep(tmp_path, algorithms=("crash-once", "nan-loss", "hover-oldest"), episodes=6,
                      extra=f'[config.crash-once]\nmarker = "{marker}"\ncrash_at = 3\n')
    sweep = load(path)
    root = tmp_path / "results"
    failed = run_sweep(sweep, tomllib.loads(path.read_text()), root, log=lambda line: None)
    assert marker.exists()  # the first attempt did crash
    # their models need no datasets, so their online runs are the `pretrain` stage's; the failed one
    # does not stop the others
    assert list(failed) == ["pretrain"] and len(failed["pretrain"]) == 1
    assert "nan-loss" in failed["pretrain"][0]
    db = ResultsDB.at(root)
    assert finished_steps(db, "tiny") == {"crash-once-rho4-s0": list(range(6)),
                                          "hover-oldest-rho4-s0": list(range(6))}
    assert [r.info.run_name for r in db.runs("tiny", "FAILED")] == ["nan-loss-rho4-s0"]


def test_an_interrupted_sweep_resumes_with_no_run_lost_or_duplicated(tmp_path):
    path = tiny_sweep(tmp_path, algorithms=("slow",), episodes=6,
                      extra="[config.slow]\nsleep_s = 0.4\n")
    text = path.read_text().replace("seeds = [0]", "seeds = [0, 1, 2, 3, 4, 5]")
    path.write_text(text)
    root = tmp_path / "results"
    env = {**os.environ, "PYTHONPATH": str(REPO), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("MLFLOW_TRACKING_URI", None)
    command = [sys.executable, "-m", "apdt_bench.cli", "--results", str(root), "sweep", str(path)]
    first_log = tmp_path / "first.log"
    with first_log.open("w") as out:
        first = subprocess.Popen(command, env=env, stdout=out, stderr=subprocess.STDOUT,
                                 start_new_session=True)
    deadline = time.monotonic() + 240
    db_file = root / "mlflow.db"
    # one run done and one in flight (on a loaded machine the next trials may still be starting, with no
    # run yet to mark KILLED)
    while time.monotonic() < deadline and first.poll() is None and not (
            finished_count(db_file) >= 1 and finished_count(db_file, "RUNNING") >= 1):
        time.sleep(0.5)
    os.killpg(first.pid, signal.SIGINT)  # Ctrl-C mid-sweep
    first.wait(timeout=120)
    said = first_log.read_text()  # one line of what is left, never a traceback (trials never started too)
    assert "interrupted with " in said and "Traceback" not in said, said[-2000:]
    db = ResultsDB.at(root)
    before = finished_steps(db, "tiny")
    assert 0 < len(before) < 6, f"the interruption came too late or too early: {len(before)} finished"
    assert not db.runs("tiny", "FAILED") and db.runs("tiny", "KILLED")  # interrupted, not failed
    second = subprocess.run([*command, "--resume"], env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-2000:]
    after = finished_steps(db, "tiny")
    assert after == {f"slow-rho4-s{s}": list(range(6)) for s in range(6)}
    for name, steps in before.items():  # finished runs were kept, not redone
        assert after[name] == steps
    assert len(db.runs("tiny")) == 6
    # the progress counts what the first call finished as done, up to the stage's size; Ray's warnings
    # about trials the interrupt left without results are not shown (no --verbose)
    assert "[pretrain 6/6, " in second.stdout  # `slow`'s model needs no datasets: its runs are pretrain's
    assert "Failed to fetch metrics" not in second.stdout + second.stderr


@pytest.mark.parametrize("argv, message", [
    (["sweep", "no-such-sweep"], "no-such-sweep: no such sweep file"),
    (["report", "--experiment", "nothing"], "no results DB"),
    (["ui"], "no results DB yet"),
    (["reproduce", "--profile", "huge"], "invalid choice: 'huge'"),
    (["sweep", "smoke", "--colour"], "unrecognized arguments: --colour"),
    (["sweep", "smoke", "--seeds", "0,7"], "--seeds 0,7: "),
    (["sweep", "smoke", "--rows", "dt,no-such-row"], "--rows dt,no-such-row: "),
    (["sweep", "smoke", "--rows", "dt,dt"], "'dt,dt': a row given twice"),
    (["sweep", "smoke", "--rows", "dt,,"], "'dt,,': a comma-separated list of row names"),
    (["import", "no-such-record.npz"], "no-such-record.npz: not a readable run record"),
    (["export", "--experiment", "paper", "paper.npz"], "no results DB"),
    (["export", "paper.txt"], "paper.txt: a record is written as a .npz file"),
])
def test_bad_harness_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, argv, message,
                                                                      monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    root = tmp_path / "results"
    try:
        code = main(["--results", str(root), *argv])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert not root.exists()


def test_a_sqlite_db_with_a_remote_cluster_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.setenv("RAY_ADDRESS", "ray://head.example:10001")
    assert main(["--results", str(tmp_path / "r"), "sweep", "smoke"]) == 2
    assert "a SQLite DB cannot be shared with the Ray cluster" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()



def _marked(mark: str) -> list[int]:
    """The live processes whose environment carries `mark`: everything a test's `apdt ui` started."""
    found = []
    for environ in Path("/proc").glob("[0-9]*/environ"):
        with contextlib.suppress(OSError):
            if mark.encode() in environ.read_bytes():
                stat = (environ.parent / "stat").read_text().rpartition(")")[2].split()
                if stat[0] != "Z":
                    found.append(int(environ.parent.name))
    return found


def _lines_until(stream, text: str, timeout_s: float) -> list[str]:
    """The lines of `stream` up to the first containing `text`, waiting at most `timeout_s` (readiness)."""
    import selectors

    deadline, seen = time.monotonic() + timeout_s, []
    with selectors.DefaultSelector() as selector:
        selector.register(stream, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if selector.select(timeout=1.0):
                line = stream.readline()
                if not line:
                    break
                seen.append(line)
                if text in line:
                    return seen
    raise AssertionError(f"no line with {text!r} in {seen!r}")


@pytest.mark.parametrize("kill", [signal.SIGTERM, signal.SIGKILL])
def test_apdt_ui_answers_when_it_says_so_and_leaves_nothing_when_killed(tmp_path, kill):
    import socket
    import urllib.request
    import uuid

    db = ResultsDB.at(tmp_path)
    run = db.client.create_run(db.experiment_id("seen-in-the-ui"))
    db.client.set_terminated(run.info.run_id, "FINISHED")  # the UI links the experiments with results
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    mark = f"apdt-ui-test-{uuid.uuid4().hex}"
    ui = subprocess.Popen([sys.executable, "-m", "apdt_bench.cli", "--results", str(tmp_path), "ui", "--port",
                           str(port)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                          env={**os.environ, "APDT_TEST_MARK": mark})
    try:
        lines = _lines_until(ui.stdout, "seen-in-the-ui: http://", timeout_s=600)
        link = lines[-1].split(": ", 1)[1].strip()
        page = urllib.request.urlopen(link, timeout=30).read().decode()  # at once: it said it is ready
        assert "<html" in page.lower()
        url = f"http://127.0.0.1:{port}/api/2.0/mlflow/experiments/search?max_results=5"
        assert "seen-in-the-ui" in urllib.request.urlopen(url, timeout=30).read().decode()
        assert [line.split()[0] for line in lines] == ["starting", "MLflow", "seen-in-the-ui:"]  # no banners
        ui.send_signal(kill)  # to `apdt ui` only, as `kill PID` or `kill -9 PID` would
        ui.wait(timeout=30)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and _marked(mark):
            time.sleep(0.5)
        assert _marked(mark) == [], "processes of the UI's server outlived `apdt ui`"
        with socket.socket() as probe:
            assert probe.connect_ex(("127.0.0.1", port)) != 0, "the UI's port is still served"
    finally:
        for pid in _marked(mark):  # only what this test started carries its mark
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        ui.stdout.close()
        with contextlib.suppress(subprocess.TimeoutExpired):
            ui.wait(timeout=5)


def test_apdt_ui_refuses_a_port_in_use(tmp_path, capsys):
    import socket

    ResultsDB.at(tmp_path).experiment_id("x")
    capsys.readouterr()  # MLflow's own lines while it made the DB
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        port = server.getsockname()[1]
        assert main(["--results", str(tmp_path), "ui", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"--port={port}: something already answers" in err and err.count("\n") == 1


def test_a_finished_sweep_run_again_says_nothing_to_do_before_ray_starts(tmp_path, capsys, monkeypatch):
    """Every cell FINISHED in the DB: the sweep says so in one line and starts no stage (no Ray)."""
    from sweeps import pipeline
    from tests.test_harness import prepared

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    sweep, root, db = prepared(tmp_path)
    first = pipeline.Cell("hover-oldest", 4.0, 0)
    pipeline.online_run(sweep, first, root, db, log=lambda line: None)
    assert pipeline.finished_cells(sweep, root, db) == {first}  # random's run is still to do
    pipeline.online_run(sweep, pipeline.Cell("random", 4.0, 0), root, db, log=lambda line: None)
    capsys.readouterr()
    assert main(["--results", str(root), "sweep", str(tmp_path / "tiny")]) == 0
    out = capsys.readouterr().out
    assert out == (f"sweep {tmp_path / 'tiny.toml'}: all 2 runs of experiment 'tiny' are FINISHED in {root}; "
                   "nothing to do\n")


@pytest.mark.parametrize("name", ["paper", "paper-contested", "paper-scratch", "ablation", "ablation-apdt",
                                  "ablation-contested", "frontier", "quick", "quick-contested"])
def test_rerun_cell_cuts_a_published_sweep_to_one_cell_with_the_same_settings(name, tmp_path):
    """scripts/rerun_cell.py writes the sweep file back as TOML (tomllib reads it as the original) and
    cuts it to one cell: same budgets, data, tuned values, variants; one algorithm, density, seed."""
    import tomllib

    from scripts.rerun_cell import one_cell_sweep, to_toml

    sweeps = REPO / "sweeps"
    raw = tomllib.loads((sweeps / f"{name}.toml").read_text())
    assert tomllib.loads(to_toml(raw)) == raw
    original = load(sweeps / f"{name}.toml")
    density = min(original.densities)  # rho = 15 in `quick`, where its variants at rho = 20 do not run
    experiment = one_cell_sweep(REPO, f"{name}.toml", "hover-oldest", density, 3, tmp_path / "c.toml")
    cell = load(tmp_path / "c.toml")
    assert experiment == f"{original.experiment}-rerun" and cell.cells() == [("hover-oldest", density, 3)]
    assert (cell.online_episodes, cell.data, cell.checkpoint_every, cell.eval_episodes) == (
        original.online_episodes, original.data, original.checkpoint_every, original.eval_episodes)
    assert cell.algorithm_config("hover-oldest") == original.algorithm_config("hover-oldest")
    assert cell.config == original.config and cell.tuned_at == original.tuned_at
