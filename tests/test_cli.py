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
    (["simulate", "--model", "nowhere.npz"], "--model=nowhere.npz: "),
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


def test_a_model_alone_deploys_its_own_algorithm_and_another_preset_warns_once(tmp_path, capsys):
    """`--model` without `--policy` deploys the checkpoint's algorithm and says which; it runs under the
    preset it was trained under unless told, and under another one with one warning line."""
    from apdt import registry
    from apdt.scenario import Scenario

    algo = registry.make("td3-lag", {"hidden": 16}, scenario=Scenario.preset("contested", num_users=4),
                         seed=3)
    algo.save(tmp_path / "td3.npz")
    common = ["simulate", "--num-users", "4", "--model", str(tmp_path / "td3.npz"), "--episodes", "1",
              "--num-envs", "1"]
    assert main(common) == 0
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert out[0] == f"--model {tmp_path / 'td3.npz'}: a pre-trained td3-lag (deployed as --policy td3-lag)"
    assert out[2].startswith("preset=contested ") and captured.err == ""
    assert main([*common, "--preset", "binding"]) == 0
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "trained under --preset contested" in captured.err
    assert any(line.startswith("preset=binding ") for line in captured.out.splitlines())


def test_a_model_of_another_algorithm_is_refused_in_a_sentence(tmp_path, capsys):
    from apdt import registry
    from apdt.scenario import Scenario

    registry.make("td3-lag", {"hidden": 16}, scenario=Scenario.preset("binding", num_users=4),
                  seed=3).save(tmp_path / "td3.npz")
    assert main(["simulate", "--policy", "sac-lag", "--model", str(tmp_path / "td3.npz")]) == 2
    err = capsys.readouterr().err
    assert (f"--model={tmp_path / 'td3.npz'}: the checkpoint is a td3-lag model, and --policy sac-lag needs "
            "a sac-lag one; leave --policy out to deploy it as td3-lag") in err


def test_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--version"])
    assert exit_info.value.code == 0 and capsys.readouterr().out.strip() == "apdt-bench 0.1.0"


def test_counts_read_as_words():
    from apdt.wording import count

    assert [count(1, "density"), count(3, "density"), count(1, "seed"), count(0, "trial"),
            count(2, "online episode"), count(1, "CPU"), count(2, "CPU")] == [
        "1 density", "3 densities", "1 seed", "0 trials", "2 online episodes", "1 CPU", "2 CPUs"]


@pytest.mark.parametrize("given", ["smoke", "smoke.toml", "sweeps/smoke", "sweeps/smoke.toml",
                                   "SWEEPS/smoke"])
def test_a_sweep_is_found_by_name_or_path(given, tmp_path, monkeypatch):
    from sweeps.spec import SWEEPS_DIR, resolve

    monkeypatch.chdir(tmp_path)  # not the checkout: `sweeps/NAME` still means the suite's
    given = given.replace("SWEEPS", str(SWEEPS_DIR))
    assert resolve(given) == (SWEEPS_DIR / "smoke.toml").resolve()


def test_a_sweep_elsewhere_is_found_with_or_without_toml(tmp_path, monkeypatch):
    from sweeps.spec import SweepError, resolve

    (tmp_path / "mine.toml").write_text("")
    monkeypatch.chdir(tmp_path)
    found = {resolve("mine"), resolve("mine.toml"), resolve(str(tmp_path / "mine"))}
    assert found == {(tmp_path / "mine.toml").resolve()}
    with pytest.raises(SweepError, match="other/smoke: no such sweep file; give a path or one of the names"):
        resolve(str(tmp_path / "other" / "smoke"))  # another folder's file is not looked for in sweeps/


def test_a_sweep_field_error_names_the_file_then_the_field():
    from sweeps.spec import SweepError, parse

    raw = {"experiment": "x", "profile": "smoke", "preset": "binding", "algorithms": ["td3-lag"],
           "densities": "20", "seeds": [0], "online_episodes": 2}
    with pytest.raises(SweepError) as error:
        parse(raw, "/x/wrong_type.toml")
    assert str(error.value) == "/x/wrong_type.toml: densities='20': expected list"


def test_report_of_an_unknown_experiment_lists_those_with_results(tmp_path, capsys, monkeypatch):
    from apdt.results import ResultsDB

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    db = ResultsDB.at(tmp_path)
    for name in ("quick", "smoke"):
        run = db.client.create_run(db.experiment_id(name))
        db.client.set_terminated(run.info.run_id, "FINISHED")
    db.experiment_id("empty")
    capsys.readouterr()
    assert main(["--results", str(tmp_path), "report", "--experiment", "nope"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.endswith("the experiments with results are quick, smoke\n")
