"""docs/extending.md's example, as a new user runs it: a policy in a file of its own and a sweep file outside
sweeps/ that registers it, through `apdt sweep`, `apdt simulate --policy` and `apdt report`; and the
provenance of code that no commit holds (`git_dirty`)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from apdt.env.actions import user_row
from apdt.results import ResultsDB, git_dirty

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"


def test_hover_nearest_serves_the_closest_present_user_and_never_flies():
    sys.path.insert(0, str(EXAMPLES))
    try:
        from nearest_user import HoverNearest
    finally:
        sys.path.remove(str(EXAMPLES))
    from apdt.scenario import Scenario

    policy = HoverNearest(HoverNearest.config_cls(), Scenario.preset("binding", density=20.0), seed=0)
    users = np.zeros((1, 40, 3))
    users[0, :3, :2] = [[10.0, 0.0], [3.0, 4.0], [0.0, 6.0]]  # 10 m, 5 m, 6 m from the UAV at (0, 0)
    mask = np.zeros((1, 40), dtype=bool)
    mask[0, :3] = True
    action = policy.act({"uav": np.zeros((1, 2)), "users": users, "mask": mask})
    assert action[0, 0] == -1.0  # distance 0: a1 at the bottom of its range
    assert user_row(action[:, 2], np.array([3]))[0] == 1
    users[0, 3, :2] = [1.0, 0.0]  # closer, but absent
    assert user_row(policy.act({"uav": np.zeros((1, 2)), "users": users, "mask": mask})[:, 2],
                    np.array([3]))[0] == 1


def _apdt(*argv: str, root: Path, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("MLFLOW_TRACKING_URI", None)
    env.pop("APDT_RESULTS", None)
    return subprocess.run([sys.executable, "-m", "apdt_bench.cli", "--results", str(root), *argv], env=env,
                          cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_extension_guide_example_runs_everywhere_a_built_in_algorithm_does(tmp_path):
    own = tmp_path / "my-study"  # the user's own folder, outside the checkout
    own.mkdir()
    for name in ("nearest_user.py", "nearest.toml"):
        shutil.copy(EXAMPLES / name, own / name)
    root = tmp_path / "results"
    sweep = _apdt("sweep", str(own / "nearest.toml"), root=root, cwd=tmp_path)
    assert sweep.returncode == 0, sweep.stdout[-2000:] + sweep.stderr[-2000:]
    assert f"the report: apdt --results {root} report --experiment nearest" in sweep.stdout
    db = ResultsDB.at(root)
    runs = db.runs("nearest", "FINISHED")
    rows = ("hover-nearest", "hover-oldest", "random")
    assert sorted(r.info.run_name for r in runs) == [f"{a}-rho20-s{s}" for a in rows for s in (0, 1)]
    # the plugin's code is in no commit: every run says so
    assert {r.data.tags["git_dirty"] for r in runs} == {"1"}

    simulate = _apdt("simulate", "--sweep", str(own / "nearest.toml"), "--policy", "hover-nearest",
                     "--episodes", "2", "--seed", "0", root=root, cwd=tmp_path)
    assert simulate.returncode == 0, simulate.stderr[-2000:]
    assert "preset=binding" in simulate.stdout and " hover-nearest " in simulate.stdout

    report = _apdt("report", "--experiment", "nearest", root=root, cwd=tmp_path)
    assert report.returncode == 0, report.stdout[-2000:] + report.stderr[-2000:]
    assert (root / "reports" / "nearest" / "report.pdf").is_file()
    from reports.claims import claims
    from reports.data import load
    from reports.summary import verdict_summary

    results = load(db, "nearest")
    assert verdict_summary(results, claims(results, 20.0))[0] == (
        "What ran: 6 runs of 3 rows under `binding` (profile quick), rho 20, 2 seeds, "
        "10 online episodes per run.")


def _git(folder: Path, *argv: str) -> None:
    subprocess.run(["git", "-c", "user.email=t@t", "-c", "user.name=t", *argv], cwd=folder, check=True,
                   capture_output=True)


def test_git_dirty_counts_untracked_sources_but_not_ignored_or_other_files(tmp_path):
    checkout = tmp_path / "repo"
    (checkout / "pkg").mkdir(parents=True)
    (checkout / "pkg" / "a.py").write_text("x = 1\n")
    (checkout / ".gitignore").write_text("results/\n")
    _git(checkout, "init", "-q")
    _git(checkout, "add", ".")
    _git(checkout, "commit", "-q", "-m", "c")
    dirty = git_dirty.__wrapped__  # uncached: the tree changes within this test
    assert dirty((), str(checkout / "pkg")) == "0"
    (checkout / "notes.md").write_text("not code\n")
    (checkout / "results").mkdir()
    (checkout / "results" / "made.py").write_text("ignored\n")
    assert dirty((), str(checkout / "pkg")) == "0"
    assert dirty((str(checkout / "results" / "made.py"),), str(checkout / "pkg")) == "1"  # ignored, loaded
    outside = tmp_path / "plugin.py"
    outside.write_text("y = 2\n")
    assert dirty((str(outside),), str(checkout / "pkg")) == "1"  # a plugin no commit holds
    assert dirty((str(checkout / "pkg" / "a.py"),), str(checkout / "pkg")) == "0"
    (checkout / "pkg" / "new.py").write_text("z = 3\n")
    assert dirty((), str(checkout / "pkg")) == "1"  # an untracked source file
    (checkout / "pkg" / "new.py").unlink()
    (checkout / "pkg" / "a.py").write_text("x = 2\n")
    assert dirty((), str(checkout / "pkg")) == "1"  # a tracked file changed
    assert dirty((), str(tmp_path)) == "unknown"  # not a checkout
