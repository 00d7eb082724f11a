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
    assert float(summary["fly-oldest"][5]) > 46.75  # ... and costs more than the binding budget


@pytest.mark.parametrize("argv, message", [
    (["simulate", "--preset", "nope"], "argument --preset: invalid choice: 'nope'"),
    (["simulate", "--bogus"], "unrecognized arguments: --bogus"),
    (["simulate", "--density", "-3"], "scenario.density=-3.0"),
    (["simulate", "--num-users", "0"], "scenario.num_users=0"),
    (["simulate", "--policy", "hover-oldest,sarsa"], "algorithm='sarsa': unknown"),
    (["simulate", "--episodes", "0"], "--episodes=0: must be >= 1"),
    (["simulate", "--density", "20", "--num-users", "5"], "not allowed with argument"),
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


def test_console_script_is_installed():
    env = {**os.environ, "APDT_RESULTS": "/nonexistent"}
    script = Path(sys.executable).with_name("apdt")  # next to the interpreter that runs the tests
    done = subprocess.run([str(script), "simulate", "--help"], capture_output=True, text=True, env=env,
                          check=False)
    assert done.returncode == 0 and "--density" in done.stdout
