"""`apdt simulate` and the contract for bad input (docs/protocol.md §9): one line, exit 2, nothing written."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from apdt_bench.cli import main


def test_simulate_prints_episodes_and_a_summary(capsys):
    code = main(["simulate", "--preset", "contested", "--episodes", "3", "--num-envs", "2",
                 "--policy", "hover-oldest,fly-oldest", "--seed", "1"])
    out = capsys.readouterr().out.splitlines()
    assert code == 0
    assert out[0].startswith("preset=contested (rho=20, channel=alhourani_urban, packet=90 Mb")
    assert sum(line.split()[:1] in (["hover-oldest"], ["fly-oldest"]) for line in out) == 3 * 2 + 2
    summary = {line.split()[0]: line.split() for line in out[-2:]}
    hover, fly = float(summary["hover-oldest"][1]), float(summary["fly-oldest"][1])
    assert fly < hover  # contested: flying pays off in AoI ...
    assert float(summary["fly-oldest"][6]) > 46.75  # ... and costs more than the binding budget


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--preset", "nope"], "argument --preset: invalid choice: 'nope'"),
    (["simulate", "--bogus"], "unrecognized arguments: --bogus"),
    (["simulate", "--density", "-3"], "scenario.density=-3.0"),
    (["simulate", "--num-users", "0"], "scenario.num_users=0"),
    (["simulate", "--policy", "hover-oldest,sarsa"], "algorithm='sarsa': unknown"),
    (["simulate", "--episodes", "0"], "--episodes=0: must be >= 1"),
    (["simulate", "--density", "20", "--num-users", "5"], "not allowed with argument"),
    (["simulate", "--preset", "binding", "--policy", "apdt", "--episodes", "1"], "--policy apdt: needs a "
                                                                                 "pre-trained model"),
    (["simulate", "--policy", "dt-pointer"], "--policy dt-pointer: needs a pre-trained model"),
    (["simulate", "--model", "nowhere.npz"], "--model=nowhere.npz: give exactly one --policy"),
    (["simulate", "--policy", "apdt", "--model", "nowhere.npz"], "--model=nowhere.npz:"),
    (["report", "--results", "r"], "no finished runs yet"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        sys.exit(main(argv))
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], captured.err
    assert list(tmp_path.iterdir()) == []


def test_results_before_or_after_the_verb_and_a_pretrained_model(tmp_path, capsys):
    """--results goes before or after the verb; `simulate --model` deploys a pre-trained checkpoint with
    learning off (the same numbers as the algorithm it was saved from), and says so."""
    from apdt import registry
    from apdt.rollout import run_episodes
    from apdt.scenario import Scenario

    scenario = Scenario.preset("binding", num_users=4)
    algo = registry.make("td3-lag", {"hidden": 16}, scenario=scenario, seed=3)
    algo.save(tmp_path / "td3.npz")
    algo.learning = False
    expected = run_episodes(scenario, algo, 2, seed=0)
    for argv in (["--results", str(tmp_path / "a"), "simulate"],
                 ["simulate", "--results", str(tmp_path / "b")]):
        code = main([*argv, "--preset", "binding", "--num-users", "4", "--policy", "td3-lag", "--model",
                     str(tmp_path / "td3.npz"), "--episodes", "2", "--num-envs", "1"])
        out = capsys.readouterr().out.splitlines()
        assert code == 0 and "pre-trained model" in out[0] and "learning off" in out[0]
        episodes = [cells for cells in map(str.split, out) if cells[:1] == ["td3-lag"] and len(cells) == 7]
        assert [float(e[2]) for e in episodes] == pytest.approx([r["aoi"] for r in expected], abs=6e-4)


def test_console_script_is_installed():
    env = {**os.environ, "APDT_RESULTS": "/nonexistent"}
    script = Path(sys.executable).with_name("apdt")  # next to the interpreter that runs the tests
    done = subprocess.run([str(script), "simulate", "--help"], capture_output=True, text=True, env=env,
                          check=False)
    assert done.returncode == 0 and "--density" in done.stdout
