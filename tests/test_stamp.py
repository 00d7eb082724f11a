"""A finished experiment with its report built is told at once to have nothing to do, and anything that could
change a run or the report (the DB's runs, the sweep file, the code, the datasets) takes the full path."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from apdt_bench import cli, stamp
from sweeps.spec import profile_sweeps, read_table, resolve


def _db(root: Path, runs: list[tuple[str, str, str]]) -> None:
    """The two tables of an MLflow DB a fingerprint reads: (run id, experiment, status) per run."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / "mlflow.db"
    path.unlink(missing_ok=True)
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE experiments (experiment_id INTEGER, name TEXT)")
        db.execute("CREATE TABLE runs (run_uuid TEXT, experiment_id INTEGER, status TEXT, start_time INTEGER,"
                   " end_time INTEGER, lifecycle_stage TEXT)")
        names = sorted({e for _, e, _ in runs})
        db.executemany("INSERT INTO experiments VALUES (?, ?)", list(enumerate(names)))
        db.executemany("INSERT INTO runs VALUES (?, ?, ?, 1, 2, 'active')",
                       [(rid, names.index(e), status) for rid, e, status in runs])


def _uri(root: Path) -> str:
    return f"sqlite:///{root.resolve() / 'mlflow.db'}"


def test_the_fingerprint_moves_with_the_runs_the_sweep_file_and_the_datasets_only(tmp_path):
    root, sweep = tmp_path / "results", tmp_path / "s.toml"
    sweep.write_text('experiment = "e"\n')
    _db(root, [("a", "e", "FINISHED"), ("b", "other", "FINISHED")])
    first = stamp.fingerprint(root, sweep, "e", _uri(root))
    assert first is not None and first == stamp.fingerprint(root, sweep, "e", _uri(root))
    _db(root, [("a", "e", "FINISHED"), ("b", "other", "FINISHED"), ("c", "other", "RUNNING")])
    assert stamp.fingerprint(root, sweep, "e", _uri(root)) == first  # another experiment's runs
    _db(root, [("a", "e", "FINISHED"), ("c", "e", "RUNNING")])
    assert stamp.fingerprint(root, sweep, "e", _uri(root)) != first
    _db(root, [("a", "e", "FINISHED"), ("b", "other", "FINISHED")])
    assert stamp.fingerprint(root, sweep, "e", _uri(root)) == first
    sweep.write_text('experiment = "e"\nseeds = [0]\n')
    assert stamp.fingerprint(root, sweep, "e", _uri(root)) != first
    sweep.write_text('experiment = "e"\n')
    (root / "datasets").mkdir()
    (root / "datasets" / "u11.npz").write_bytes(b"x")
    assert stamp.fingerprint(root, sweep, "e", _uri(root)) != first
    assert stamp.fingerprint(root, sweep, "none-such", _uri(root)) is None  # no runs: nothing to compare
    assert stamp.fingerprint(root, sweep, "e", "http://tracking:5000") is None  # a server: the full path


def test_a_stamp_counts_only_with_its_report_and_its_own_fingerprint(tmp_path):
    root = tmp_path / "results"
    (root / "reports" / "e").mkdir(parents=True)
    stamp.write(root, "e", "f1")
    assert not stamp.up_to_date(root, "e", "f1")  # no report.pdf
    (root / "reports" / "e" / "report.pdf").write_bytes(b"%PDF")
    assert stamp.up_to_date(root, "e", "f1")
    assert not stamp.up_to_date(root, "e", "f2") and not stamp.up_to_date(root, "e", None)
    stamp.write(root, "e", None)  # an unfinished or failed call removes it
    assert not stamp.up_to_date(root, "e", "f1")


def test_reproduce_of_a_finished_stamped_profile_does_nothing_and_a_changed_db_does_the_work(
        tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    root = tmp_path / "results"
    files = [resolve(name) for name in profile_sweeps("smoke")]
    experiments = [read_table(path)["experiment"] for path in files]
    _db(root, [(f"r-{e}", e, "FINISHED") for e in experiments])
    for path, experiment in zip(files, experiments, strict=True):
        (root / "reports" / experiment).mkdir(parents=True)
        (root / "reports" / experiment / "report.pdf").write_bytes(b"%PDF")
        stamp.write(root, experiment, stamp.fingerprint(root, path, experiment, _uri(root)))
    called = []
    monkeypatch.setattr(cli, "_reproduce_all", lambda args, root, names: called.append(names) or 0)
    assert cli.main(["--results", str(root), "reproduce", "--profile", "smoke"]) == 0
    out = capsys.readouterr().out
    assert not called and "report is up to date; nothing to do" in out
    _db(root, [(f"r-{e}", e, "FINISHED") for e in experiments] + [("new", experiments[0], "RUNNING")])
    assert cli.main(["--results", str(root), "reproduce", "--profile", "smoke"]) == 0
    assert called == [profile_sweeps("smoke")]


@pytest.mark.parametrize("status, stamped", [(0, True), (1, False)])
def test_only_a_call_that_finished_everything_leaves_a_stamp(tmp_path, monkeypatch, status, stamped):
    """`_reproduce_all` stamps each experiment after its report, and never after a failed run."""
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    root = tmp_path / "results"
    experiment = read_table(resolve("smoke"))["experiment"]
    _db(root, [("r", experiment, "FINISHED")])
    monkeypatch.setattr(cli, "_run_sweeps", lambda *args, **kwargs: status)

    def fake_report(root, experiment, log, rows):
        (root / "reports" / experiment).mkdir(parents=True, exist_ok=True)
        (root / "reports" / experiment / "report.pdf").write_bytes(b"%PDF")
        return root / "reports" / experiment / "report.pdf"

    import reports.build

    monkeypatch.setattr(reports.build, "build_report", fake_report)
    args = cli.build_parser().parse_args(["--results", str(root), "reproduce", "--profile", "smoke"])
    assert cli._reproduce_all(args, root, ["smoke"]) == status
    assert stamp.stamp_path(root, experiment).is_file() == stamped
