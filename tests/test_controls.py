"""Positive controls: the extension's view of the users worked out by hand, behaviour cloning of one behaviour
of a mixture (it learns a rule it can represent, and refuses a behaviour the data do not hold), and the
report's reading of a control against its teacher, with the note every sequence-model claim then carries."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from apdt import registry
from apdt.datasets import Dataset, collect_mixture
from apdt.env import BatchedUavAoi
from apdt.env.actions import user_row
from apdt.extension import (
    RelativeHead,
    RelativeMove,
    oldest_first,
    ranked_action,
    ranked_dim,
    ranked_view,
    relative_loss,
)
from apdt.features import normalised_users, progress_features, set_features, user_set_features
from apdt.registry import PretrainSetup, Transition
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from reports.claims import Claim
from reports.controls import NO_CONTROL_NOTE, UNUSED_STACK_FAILS, Control, failing_note, with_control_notes
from reports.data import Results


def test_the_extensions_user_features_by_hand():
    scenario = Scenario.preset("binding", num_users=3, horizon=20)
    half = scenario.half_width_m
    uav = np.array([[0.0, 0.0]])
    users = np.zeros((1, 4, 3))
    users[0, :3] = [[3.0, 4.0, 2.0], [-6.0, 8.0, 4.0], [0.0, 1.0, 6.0]]
    mask = np.array([[True, True, True, False]])
    per, glob = user_set_features(uav, users, mask, scenario)
    assert per.shape == (1, 4, 9) and glob.shape == (1, 3)
    # row 1: (dx, dy) = (-6, 8), distance 10, AoI 4 over the mean 4 and over the largest 6, row 1 of 4
    # rows and the middle of the 3 present (1.5 / 3), second in the oldest-first order (1 / 2) and 2
    # slots behind the oldest (1 / 3)
    np.testing.assert_allclose(per[0, 1], [-6 / half, 8 / half, 10 / half, 1.0, 4 / 6, 0.25, 0.5, 0.5, 1 / 3],
                               rtol=1e-6)
    assert not per[0, 3].any()  # an absent row is zero
    np.testing.assert_allclose(glob[0], [0.0, 0.0, 0.75])
    users[0, :3, 2] = [5.0, 3.0, 5.0]  # a tie at the top: the earlier row comes first
    per, _ = user_set_features(uav, users, mask, scenario)
    np.testing.assert_allclose(per[0, :3, 7], [1.0, 1 / 3, 0.5])
    np.testing.assert_allclose(per[0, :3, 8], [1.0, 1 / 3, 1.0])
    # the sequence models cut the rows past the last present user first: the same features, of K_max
    cut_per, cut_glob = set_features(torch.as_tensor(uav / half),
                                     torch.as_tensor(normalised_users(users, mask, scenario))[:, :3],
                                     torch.as_tensor(mask)[:, :3], max_users=4)
    np.testing.assert_allclose(cut_per.numpy(), per[:, :3], rtol=1e-6)
    np.testing.assert_allclose(cut_glob.numpy(), [[0.0, 0.0, 0.75]])
    # slot 5 of 20 with half the budget spent: 15 slots left, each with (E/2 - 15 hover slots) / 15 to spare
    low, high = scenario.slot_energy_range_j
    pace = (scenario.energy_budget_j / 2 - 15 * low) / 15 / (high - low)
    np.testing.assert_allclose(progress_features(np.array([5]), np.array([scenario.energy_budget_j / 2]),
                                                 scenario)[0], [5 / 20, 0.5, pace], rtol=1e-6)


def test_a_control_passes_within_ten_percent_of_aoi_and_energy_and_says_so_in_the_notes():
    good = Control("bc-paced", "extension", "paced-oldest", 2, 35.0, 33.0, 46.0, 46.3)
    bad = Control("bc-paced-paper", "paper", "paced-oldest", 2, 51.2, 33.6, 41.9, 46.3)
    assert good.passes and not bad.passes  # 35 / 33 = 1.06; 51.2 / 33.6 = 1.52
    assert good.cells()[-2:] == ["yes", "-"] and bad.cells()[6] == "1.524"
    assert failing_note([good]) == ""
    note = failing_note([good, bad])
    assert note.startswith("positive control fails: bc-paced-paper (paper stack) 51.20 against "
                           "paced-oldest's 33.60")
    assert note.endswith("; bc-paced (extension stack) passes, 35.00 against paced-oldest's 33.00")

    def claim(cid, text=""):
        return Claim(cid, "c", "m", "x", 0.0, 0.0, 0.0, "n/a", "holds", 5, "threshold", text)

    from reports.summary import verdict_summary

    lines = verdict_summary(Results("e", []), [], [good, bad])
    assert lines[-2] == ("Positive controls: bc-paced passes (35.00 against paced-oldest 33.00); "
                         "bc-paced-paper fails (51.20 against paced-oldest 33.60); the claims that read DT "
                         "or APDT name those of their stacks in their notes.")
    table = with_control_notes([claim("C0-td3-lag"), claim("C3", "DT 20.8"), claim("C9"), claim("C0-dt"),
                                claim("C0-apdt-pointer")], [good, bad])
    assert table[0].note == ""  # C0 of a DRL method reads no sequence model
    assert table[1].note == f"DT 20.8; {note}" and table[2].note == note
    assert table[3].note == note and table[4].note == note
    # where no control ran, the claims that read DT or APDT say that too; where every control passes, none
    table = with_control_notes([claim("C0-td3-lag"), claim("C3", "DT 20.8")], [])
    assert table[0].note == "" and table[1].note == f"DT 20.8; {NO_CONTROL_NOTE}"
    assert with_control_notes([claim("C3", "DT 20.8")], [good])[0].note == "DT 20.8"
    # a sweep whose DT and APDT rows are the paper's only (`paper`): the extension's failing control is
    # named apart, and the readings stand beside the paper stack's passing one
    fine = Control("bc-expert-paper", "paper", "td3-lag-frozen", 5, 18.0, 19.0, 40.5, 40.4)
    wrong = Control("bc-expert", "extension", "td3-lag-frozen", 5, 45.9, 19.0, 41.0, 40.4)
    passing = "bc-expert-paper (paper stack) passes, 18.00 against td3-lag-frozen's 19.00"
    (c3,) = with_control_notes([claim("C3")], [fine, wrong], {"paper"})
    assert c3.note == (f"{UNUSED_STACK_FAILS}: bc-expert (extension stack) 45.90 against td3-lag-frozen's "
                       f"19.00; {passing}")
    assert fine.cells({"paper"})[-3:-1] == ["yes", "yes"] and wrong.cells({"paper"})[-3:-1] == ["no", "no"]
    # both stacks read: the failing one makes the reading the suite's models'
    (c3,) = with_control_notes([claim("C3")], [fine, wrong], {"paper", "extension"})
    assert c3.note.startswith("positive control fails: bc-expert (extension stack) 45.90")
    assert c3.note.endswith(f"not the paper's mechanism; {passing}")
    # a stack read with no control of its own: a passing control elsewhere does not stand for it
    (c3,) = with_control_notes([claim("C3")], [Control("bc-expert", "extension", "td3-lag-frozen", 5, 19.5,
                                                       19.0, 40.5, 40.4)], {"paper"})
    assert c3.note.startswith("no positive control ran in the paper stack of the DT and APDT rows here")
    # no DT or APDT row at all: only what fails is named
    assert failing_note([fine, wrong], set()) == (f"{UNUSED_STACK_FAILS}: bc-expert (extension stack) 45.90 "
                                                  "against td3-lag-frozen's 19.00")
    assert failing_note([fine], set()) == ""


def test_a_pass_that_hovering_would_get_too_shows_no_learning_and_the_notes_say_so():
    """`paper-contested`'s case: the TD3-Lag expert under `contested` ends near hovering, so hovering is
    within 10 % of it too (50.6 / 47.7 = 1.061, 40.0 / 40.2 = 0.995) and a pass there cannot tell a cloner
    from a model that only hovers. Under `binding` hovering is far from the expert (10.4 / 19.0 = 0.547)."""
    near = Control("bc-expert-paper", "paper", "td3-lag-frozen", 5, 47.5, 47.7, 40.35, 40.2, 50.6, 40.0)
    far = Control("bc-expert-paper", "paper", "td3-lag-frozen", 5, 18.0, 19.0, 40.5, 40.4, 10.4, 40.0)
    assert near.passes and near.hovering_passes and not near.shows_learning
    assert far.passes and far.hovering_passes is False and far.shows_learning
    assert near.cells()[-3:] == ["yes", "yes", "yes"] and far.cells()[-1] == "no"
    assert failing_note([far], {"paper"}) == ""
    blind = ("positive control cannot tell: bc-expert-paper (paper stack) 47.50 against "
             "td3-lag-frozen's 47.70, but hover-oldest (50.60, ratio 1.06) is also within 10 % of its "
             "teacher here, so a model that only hovers passes: nothing shows that the DT and APDT models "
             "learn more than hovering, and this reading is about the suite's models, not the paper's "
             "mechanism")
    assert failing_note([near], {"paper"}) == blind
    # every control of a read stack must show learning (as the README's check counts them)
    assert failing_note([near, far], {"paper"}) == (
        f"{blind}; bc-expert-paper (paper stack) passes, 18.00 against td3-lag-frozen's 19.00")
    assert failing_note([near], {"extension"}) .startswith("no positive control ran in the extension stack")

    from reports.summary import verdict_summary

    assert verdict_summary(Results("e", []), [], [near])[-2] == (
        "Positive controls: bc-expert-paper passes only as hovering would (47.50 against td3-lag-frozen "
        "47.70); the claims that read DT or APDT name those of their stacks in their notes.")


def test_the_readme_check_counts_a_pass_that_hovering_gets_too_as_no_learning(tmp_path):
    """reports.readme reads a published folder's controls.md: 'hovering passes too' = yes takes the pass
    away; a folder published before that column counts its passes as they read."""
    from reports.readme import models_checked

    header = ["control", "stack", "teacher", "seeds", "eval AoI", "teacher eval AoI", "AoI ratio",
              "eval energy kJ", "teacher energy kJ", "energy ratio", "passes", "DT/APDT stack here"]
    row = ["bc-expert-paper", "paper", "td3-lag-frozen", "5", "47.5", "47.7", "0.996", "40.35", "40.2",
           "1.004", "yes", "yes"]

    def table(columns: list[str], cells: list[str]) -> str:
        return "\n".join("| " + " | ".join(r) + " |" for r in (columns, ["---"] * len(columns), cells)) + "\n"

    (tmp_path / "claims.md").write_text(table(["id", "note"], ["C2", "rule: threshold"]))
    (tmp_path / "pretraining.md").write_text(table(["row", "seed", "plateau reached"], ["apdt", "0", "yes"]))
    (tmp_path / "controls.md").write_text(table(header, row))
    plateau = "plateau reached by 1 of 1 models (apdt)"
    assert models_checked(tmp_path, "C2") == f"yes: controls 1 of 1 pass, {plateau}"
    (tmp_path / "controls.md").write_text(table([*header, "hovering passes too"], [*row, "yes"]))
    assert models_checked(tmp_path, "C2") == (
        f"**no**: controls 0 of 1 pass (1 passes only as hovering would), {plateau}")


def test_the_stacks_read_are_those_of_the_dt_and_apdt_rows():
    from reports.controls import sequence_stacks
    from reports.data import Run

    def run(row, representation=None):
        config = {"config": {"representation": representation} if representation else {}}
        return Run("id", row, 20.0, 0, "h", "g", {}, {}, config, {})

    assert sequence_stacks(Results("e", [run("td3-lag", "extension"), run("bc-expert")])) == set()
    # rows that cannot learn read no stack: a claim there has no DT or APDT to vouch for
    assert sequence_stacks(Results("e", [run("hover-oldest"), run("random"), run("td3-lag-frozen")])) == set()
    assert sequence_stacks(Results("e", [run("dt-frozen"), run("random")])) == {"paper"}
    assert sequence_stacks(Results("e", [run("dt"), run("apdt-frozen")])) == {"paper"}
    assert sequence_stacks(Results("e", [run("dt"), run("dt-ext", "extension")])) == {"paper", "extension"}


@pytest.fixture(scope="module")
def mixture(tmp_path_factory):
    """A two-behaviour mixture per scenario: hovering and serving the oldest user, or a random policy."""
    root, paths = tmp_path_factory.mktemp("mixture"), {}
    for n in (4, 5):
        scenario = Scenario.preset("binding", num_users=n, horizon=20)
        behaviours = {"hover-oldest": registry.make("hover-oldest", scenario=scenario),
                      "random": registry.make("random", scenario=scenario, seed=n)}
        paths[f"u{n}"] = root / f"u{n}.npz"
        collect_mixture(behaviours, scenario, 40 * 20, seed=n, noise_std=0.0).save(paths[f"u{n}"])
    return paths


TRAIN = tuple(Scenario.preset("binding", num_users=n, horizon=20) for n in (4, 5))


@pytest.mark.parametrize("stack", ["extension", "paper"])
def test_a_cloner_of_one_behaviour_learns_the_oldest_first_rule_where_its_stack_can(stack, mixture):
    target = Scenario.preset("binding", num_users=5, horizon=20)
    algo = registry.make("bc", {"behaviour": "hover-oldest", "teacher": "hover-oldest", "stack": stack,
                                "steps": 400, "eval_every": 100, "holdout": 0.2}, scenario=target, seed=0)
    summary = algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=mixture, log=lambda _: None))
    held = algo.pretrain_curves()["pretrain_curve_heldout"]
    assert [s for s, _ in held] == [0, 100, 200, 300, 400] and held[-1][1] < held[0][1]
    assert summary["pretrain_slots"] == 2 * 16 * 20  # 20 of each scenario's 40 episodes, 4 held out
    clone = run_episodes(target, algo, 4, seed=7, num_envs=4)
    teacher = run_episodes(target, registry.make("hover-oldest", scenario=target), 4, seed=7, num_envs=4)
    aoi, want = np.mean([r["aoi"] for r in clone]), np.mean([r["aoi"] for r in teacher])
    if stack == "extension":  # a pointer over users with a scale-free AoI: the rule in 400 steps
        assert aoi == pytest.approx(want, rel=0.10)
    assert np.mean([r["energy_kj"] for r in clone]) == pytest.approx(
        np.mean([r["energy_kj"] for r in teacher]), rel=0.10)  # both hover


def test_a_cloner_refuses_a_behaviour_the_data_do_not_hold_and_is_deterministic(mixture, tmp_path):
    target = Scenario.preset("binding", num_users=5, horizon=20)
    algo = registry.make("bc", {"behaviour": "paced-oldest", "steps": 10}, scenario=target, seed=0)
    refused = r"behaviour='paced-oldest': no such episodes .*hover-oldest, random"
    with pytest.raises(ValueError, match=refused):
        algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=mixture, log=lambda _: None))

    def actions(seed):
        bc = registry.make("bc", {"behaviour": "random", "steps": 20, "eval_every": 10}, scenario=target,
                           seed=seed)
        bc.pretrain(PretrainSetup(TRAIN, seed=seed, datasets=mixture, log=lambda _: None))
        bc.save(tmp_path / f"bc-{seed}.npz")
        again = registry.make("bc", {"behaviour": "random", "steps": 20, "eval_every": 10}, scenario=target,
                              seed=seed)
        again.load(tmp_path / f"bc-{seed}.npz")
        rows = [run_episodes(target, a, 2, seed=3, num_envs=2) for a in (bc, again)]
        assert rows[0] == rows[1]  # a checkpoint deploys the same policy
        return rows[0]

    assert actions(0) == actions(0)
    assert user_row(np.array([0.0]), np.array([5]))[0] == 2  # (a3 + 1) / 2 x 5 = 2.5: row 2


def test_the_control_rule_fed_rows_that_cannot_learn_passes_a_copy_and_fails_the_rest():
    """Heuristic and random rows standing in for cloners of `hover-oldest`: an exact copy of the teacher
    passes, `random` (near its energy but not its AoI) and a row that hovers at twice the AoI fail."""
    from reports.controls import controls
    from reports.data import Run

    def run(row, seed, aoi, energy, teacher=""):
        config = {"config": {"teacher": teacher, "stack": "paper"}} if teacher else {}
        return Run(f"{row}{seed}", row, 20.0, seed, "k", "sha", {"eval_aoi": aoi, "eval_energy_kj": energy},
                   {}, config, {})

    runs = [run("hover-oldest", s, 10.0 + s, 40.0) for s in (0, 1)]
    runs += [run("copy", s, 10.0 + s, 40.0, "hover-oldest") for s in (0, 1)]
    runs += [run("random", s, 25.0, 43.0, "hover-oldest") for s in (0, 1)]
    runs += [run("hover-worse", s, 21.0, 40.0, "hover-oldest") for s in (0, 1)]
    runs += [run("orphan", 5, 10.0, 40.0, "hover-oldest")]  # no seed in common with its teacher
    found = {c.row: c for c in controls(Results("e", runs), 20.0)}
    assert set(found) == {"copy", "random", "hover-worse"}
    assert found["copy"].hovering_passes is None  # its teacher is the hovering reference itself
    runs += [run("expert", s, 19.0, 40.2) for s in (0, 1)]
    runs += [run("clone", s, 19.5, 40.4, "expert") for s in (0, 1)]
    clone = next(c for c in controls(Results("e", runs), 20.0) if c.row == "clone")
    assert (clone.hover_aoi, clone.hover_energy) == (10.5, 40.0) and clone.shows_learning  # 10.5 / 19 = 0.55
    assert found["copy"].passes and found["copy"].aoi == 10.5
    assert not found["random"].passes and abs(found["random"].energy / 40.0 - 1) <= 0.10  # energy alone
    assert not found["hover-worse"].passes  # within the energy, twice the AoI


def test_the_relative_move_acts_and_is_trained_as_worked_out_by_hand():
    # two present rows of three; row 1 scores ln 3 above row 0, so it is served with weight 3 / 4
    mask = torch.tensor([[True, True, False]])
    # each row's encoding is its move before the head's squashing (distance atanh, turn (cos, sin)), and
    # the move's net reads it as it is (the state has no width here)
    move = RelativeMove(scores=torch.tensor([[0.0, math.log(3.0), -1e9]]),
                        toward=torch.tensor([[0.0, math.pi / 2, 0.0]]), state=torch.zeros(1, 0),
                        encoded=torch.tensor([[[math.atanh(0.9), 0.0, 1.0], [math.atanh(0.2), 1.0, 0.0],
                                               [0.0, 1.0, 0.0]]]), net=lambda x: x)
    # fly 0.2 along the direction to row 1's user (pi / 2, no turn): a2 = (pi / 2) / pi - 1; row 1 of 2
    # at its bin centre 2 (1 + 1/2) / 2 - 1
    np.testing.assert_allclose(move.actions(mask).numpy(), [[0.2, -0.5, 0.5]], atol=1e-6)
    # the teacher did just that: only the choice's cross-entropy is left, -ln(3 / 4)
    teacher = torch.tensor([[0.2, -0.5, 0.5]])
    np.testing.assert_allclose(relative_loss(move, teacher, mask).numpy(), [-math.log(0.75)], rtol=1e-5)
    # it served row 0, flying 0.9 toward it: -ln(1/4), plus the turn error of row 0, |(0, 1) - (1, 0)|^2
    other = torch.tensor([[0.9, -1.0, -0.5]])
    np.testing.assert_allclose(relative_loss(move, other, mask).numpy(), [-math.log(0.25) + 2.0], rtol=1e-5)
    # hovering (a1 = -1) has no heading label; with nobody present there is nothing to learn
    hover = torch.tensor([[-1.0, -1.0, -0.5]])
    np.testing.assert_allclose(relative_loss(move, hover, mask).numpy(), [-math.log(0.25) + 1.9 ** 2],
                               rtol=1e-5)
    assert relative_loss(move, hover, torch.zeros_like(mask)).item() == 0.0
    np.testing.assert_allclose(move.actions(torch.zeros_like(mask)).numpy(), [[-1.0, 0.0, 0.0]])  # hover


@pytest.mark.parametrize("lead", [(5,), (2, 3)])
def test_the_relative_head_computes_what_it_would_computing_every_users_move(lead):
    """The head scores with W_k^T q and computes the move only at the rows it uses; against the move and
    the key computed for every user (the head as first written), the same actions and loss."""
    torch.manual_seed(0)
    head = RelativeHead(8, 6, 16)
    k = 4
    state, encoded = torch.randn(*lead, 8), torch.randn(*lead, k, 6)
    per = torch.randn(*lead, k, 9)
    mask = torch.ones(*lead, k, dtype=torch.bool)
    mask[..., 3] = False
    move = head(state, encoded, per, mask)
    scores = (head.key(encoded) * head.query(state)[..., None, :]).sum(-1) * head.scale
    np.testing.assert_allclose(move.scores.detach().numpy(), scores.masked_fill(~mask, -1e9).detach().numpy(),
                               rtol=1e-5, atol=1e-5)  # the same up to float order
    every = head.move(torch.cat([state[..., None, :].expand(*lead, k, 8), encoded], -1))  # every row
    row = scores.masked_fill(~mask, -1e9).argmax(-1)
    at_row = every.gather(-2, row[..., None, None].expand(*lead, 1, 3))[..., 0, :]
    with torch.no_grad():
        distance, turn, toward = move.at(row[..., None])
        np.testing.assert_allclose(distance.numpy(), torch.tanh(at_row[..., 0]).numpy(), rtol=1e-6)
        np.testing.assert_allclose(turn.numpy(), F.normalize(at_row[..., 1:], dim=-1).numpy(), rtol=1e-6)
        direction = torch.atan2(per[..., 1], per[..., 0]).gather(-1, row[..., None])[..., 0]
        np.testing.assert_allclose(toward.numpy(), direction.numpy())


def test_the_ranked_view_and_action_of_the_drl_extension_as_worked_out_by_hand():
    """Three present users of four rows (AoI 3, 7, 7: rows 1 and 2 tie, row 1 arrived first), the UAV at
    the origin. The view lays the rows out oldest-first (1, 2, 0, then the absent row 3); a3 = -1 is the
    oldest (row 1, at (0, 10): direction pi / 2), so a straight flight at it is a2 = (pi / 2) / pi - 1 and
    a3 its row's bin centre of 3, 0; a3 = 0.9 is the third rank, row 0 at (10, 0), turned by pi / 2."""
    scenario = Scenario.preset("binding", num_users=4, max_users=4)
    obs = {"uav": np.array([[0.0, 0.0]]), "mask": np.array([[True, True, True, False]]),
           "users": np.array([[[10.0, 0.0, 3.0], [0.0, 10.0, 7.0], [5.0, 5.0, 7.0], [9.0, 9.0, 99.0]]])}
    assert oldest_first(obs["users"], obs["mask"]).tolist() == [[1, 2, 0, 3]]
    view = ranked_view(obs, scenario)
    per, glob = user_set_features(obs["uav"], obs["users"], obs["mask"], scenario)
    assert view.shape == (1, ranked_dim(scenario)) == (1, 9 * 4 + 3)
    np.testing.assert_array_equal(view[0, :36].reshape(4, 9), per[0, [1, 2, 0, 3]])
    np.testing.assert_array_equal(view[0, 36:], glob[0])
    np.testing.assert_allclose(ranked_action(np.array([[0.5, 0.0, -1.0]]), obs), [[0.5, -0.5, 0.0]])
    np.testing.assert_allclose(ranked_action(np.array([[0.5, 0.5, 0.9]]), obs), [[0.5, -0.5, -2.0 / 3.0]])
    # a turn of pi from the direction to row 1 (pi / 2) heads to 3 pi / 2: a2 = 0.5; out-of-range a1 clips
    np.testing.assert_allclose(ranked_action(np.array([[2.0, 1.0, -1.0]]), obs), [[1.0, 0.5, 0.0]])
    nobody = {**obs, "mask": np.zeros((1, 4), bool)}
    np.testing.assert_allclose(ranked_action(np.array([[0.5, 0.3, 0.2]]), nobody), [[-1.0, 0.0, 0.0]])


def test_a_drl_extension_row_learns_from_what_its_networks_chose_and_acts_through_the_decoding():
    """`td3-lag-ext` reads the ranked view, hands the env `ranked_action` of its networks' action, and
    stores the networks' action (not the env's) with the ranked views of both observations."""
    scenario = Scenario.preset("binding", num_users=4, horizon=3)
    algo = registry.make("td3-lag-ext", {"warmup_steps": 10_000}, scenario=scenario, seed=0)
    assert algo.obs_dim == ranked_dim(scenario)
    stored = []
    algo.store = lambda x, action, reward, cost, next_x, truncated: stored.append((x, action, next_x))
    env = BatchedUavAoi(scenario, num_envs=2, seed=3)
    obs = env.reset(3)
    algo.begin_episode(obs)
    for _ in range(scenario.horizon):
        env_action = algo.act(obs)
        np.testing.assert_allclose(env_action, ranked_action(algo.taken, obs))
        next_obs, reward, cost, truncated, info = env.step(env_action)
        algo.observe(Transition(obs, env_action, reward, cost, next_obs, truncated, info))
        x, action, next_x = stored[-1]
        np.testing.assert_array_equal(action, algo.taken.astype(np.float32))
        np.testing.assert_array_equal(x, ranked_view(obs, scenario))
        np.testing.assert_array_equal(next_x, ranked_view(next_obs, scenario))
        obs = next_obs
    assert len(stored) == scenario.horizon
    with pytest.raises(ValueError, match="representation"):
        registry.make("td3-lag", {"representation": "ranked"}, scenario=scenario)


def test_the_cost_conditioned_cloner_paces_against_each_episodes_own_energy_and_steers_with_its_target(
        mixture):
    """C9's positive control: in training the pace feature is reckoned against what each episode spent
    (hindsight), online against C(1); trained on hovering and random flight, a low C(1) hovers and a high
    one flies."""
    target = Scenario.preset("binding", num_users=5, horizon=20)
    config = {"steps": 400, "eval_every": 200, "holdout": 0.0, "hidden": 32}
    algo = registry.make("bc-cost", config, scenario=target, seed=0)
    data = Dataset.load(mixture["u5"])
    np.testing.assert_allclose(algo.paced_against(data), data.costs.sum(axis=1))
    algo.pretrain(PretrainSetup(TRAIN, seed=0, datasets=mixture, log=lambda _: None))
    budget = target.energy_budget_j  # 46.75 kJ; hovering 20 slots costs 8 kJ, the random episodes up to 9.8
    energy = {}
    for joules in (8_000.0, 9_350.0):  # hovering's energy; one that the random episodes reach
        deployed = registry.make("bc-cost", {**config, "target_cost": joules / budget}, scenario=target,
                                 seed=0)
        deployed.model.load_state_dict(algo.model.state_dict())
        assert deployed.deployed_budget() == pytest.approx(joules)
        rows = run_episodes(target, deployed, 4, seed=7, num_envs=4)
        energy[joules] = 1e3 * np.mean([r["energy_kj"] for r in rows])
    assert energy[8_000.0] == pytest.approx(8_000.0, rel=0.02)  # at hovering's energy it hovers
    assert energy[9_350.0] == pytest.approx(9_350.0, rel=0.05)  # within 5 % of a target the data hold
    assert registry.make("bc-cost", config, scenario=target).deployed_budget() == budget


def test_dt_at_one_behaviours_return_reads_that_behaviours_mean_return_per_user(mixture):
    """`target_behaviour`: R(1) is the behaviour's mean episode return per present user in the datasets,
    times the target's users, in place of the rule; a behaviour the data do not hold is refused."""
    target = Scenario.preset("binding", num_users=5, horizon=20)
    data = [Dataset.load(p) for p in mixture.values()]
    returns, labels = [], []
    for d in data:
        returns.append(d.rewards.sum(axis=1) / np.maximum(d.mask.sum(axis=2).mean(axis=1), 1))
        labels += d.meta["episode_policy"]
    by_hand = np.concatenate(returns)[np.array(labels) == "hover-oldest"].mean()
    dt = registry.make("dt", {"target_behaviour": "hover-oldest", "teacher": "hover-oldest"}, scenario=target)
    dt.set_targets(data)
    assert dt.initial_targets(target)[0] == pytest.approx(5 * by_hand)
    rule = registry.make("dt", None, scenario=target)
    rule.set_targets(data)
    assert rule.initial_targets(target)[0] == pytest.approx(5 * rule.targets["return_per_user"])
    assert rule.initial_targets(target)[0] != pytest.approx(5 * by_hand)
    unknown = registry.make("dt", {"target_behaviour": "paced-oldest"}, scenario=target)
    unknown.set_targets(data)
    with pytest.raises(ValueError, match=r"target_behaviour='paced-oldest': no such episodes .*hover-oldest"):
        unknown.initial_targets(target)
    assert registry.pretrains_as("dt-ext-paced") == registry.pretrains_as("dt-ext")  # its model is dt-ext's


def test_the_list_in_view_sets_the_papers_flat_state_beside_a_slots_own_features_and_nothing_else():
    from apdt.features import flat_dim, flatten
    from apdt.model import DecisionModel
    from apdt.pretrained import ModelSpec
    from apdt.windows import Window

    scenario = Scenario.preset("binding", num_users=3, horizon=20)
    half = scenario.half_width_m
    k = scenario.max_users
    obs = {"uav": np.array([[10.0, -20.0]]), "users": np.zeros((1, k, 3)), "mask": np.arange(k)[None] < 2}
    obs["users"][0, :2] = [[3.0, 4.0, 2.0], [-6.0, 8.0, 5.0]]
    progress = np.array([[0.25, 0.5, 0.3]], np.float32)
    plain = registry.make("bc", scenario=scenario).features(obs, progress)
    listed = registry.make("bc", {"list_in_view": True}, scenario=scenario).features(obs, progress)
    np.testing.assert_array_equal(listed["users"], plain["users"])
    # the UAV's own 3 and the progress 3 as before, then the flat state: the UAV / half width, each row's
    # (x / half, y / half, AoI / 10), the K_max - 2 absent rows zero
    flat = [10 / half, -20 / half, 3 / half, 4 / half, 0.2, -6 / half, 8 / half, 0.5, *[0] * 3 * (k - 2)]
    np.testing.assert_allclose(listed["glob"][0], [*plain["glob"][0], *flat], rtol=1e-6)
    assert len(flat) == flat_dim(scenario)
    with pytest.raises(ValueError, match=r"^bc.config.list_in_view=True: only with stack = 'extension'"):
        registry.make("bc-expert-paper", {"list_in_view": True}, scenario=scenario)
    with pytest.raises(ValueError, match=r"^dt.config.list_in_view=True: only with representation ="):
        registry.make("dt", {"list_in_view": True}, scenario=scenario)
    # DT's and APDT's set encoder reads the same flat state beside the UAV's own features
    model = registry.make("dt-ext", {"list_in_view": True}, scenario=scenario).model
    assert isinstance(model, DecisionModel) and model.list_in_view
    first = model.set_encoder.user[0][0]
    assert first.in_features == 9 + 3 + flat_dim(scenario)
    window = Window(rtg=np.zeros((1, 1)), ctg=np.zeros((1, 1)), uav=obs["uav"][:, None] / half,
                    users=normalised_users(obs["users"], obs["mask"], scenario)[:, None],
                    mask=obs["mask"][:, None], actions=np.zeros((1, 1, 3)),
                    timesteps=np.zeros((1, 1), np.int64), padding=np.zeros((1, 1), bool)).to_torch()
    seen = []
    model.set_encoder.register_forward_hook(lambda _m, args, _out: seen.append(args[1]))
    model.encode_users(window)
    np.testing.assert_allclose(seen[0][0, 0, 3:].numpy(), flatten(obs, scenario)[0], rtol=1e-6)
    # at its default it is left out of a model's key: the published rows keep theirs
    spec = ModelSpec("bc-expert", {}, 0, (scenario,))
    assert spec.key == ModelSpec("bc-expert", {"list_in_view": False}, 0, (scenario,)).key
    assert spec.key != ModelSpec("bc-expert", {"list_in_view": True}, 0, (scenario,)).key


def test_each_frozen_dt_and_apdt_model_is_read_against_the_expert_of_its_data_and_only_there():
    """`paper`'s case by hand: at rho = 20 `dt-frozen` 19.8 / 19.2 = 1.031 of `td3-lag-frozen`'s AoI at
    40.4 / 40.4 kJ passes, `apdt-frozen` 23.2 / 19.2 = 1.208 fails; hovering (10.4 / 19.2 = 0.54) would not
    pass; each density is read on its own (at 25 `dt-frozen` 24.0 / 21.0 = 1.143 fails). A row that learns
    online, a frozen row of another base algorithm (even one named `dt-...`) and a model trained on a
    mixture are not read."""
    from reports.controls import MODEL_HEADER, model_controls
    from reports.data import Run

    def run(row, seed, aoi, energy, base, density=20.0, mixture=()):
        data = {"expert": "td3-lag", "mixture": list(mixture)}
        return Run(f"{row}{seed}{density}", row, density, seed, "k", "sha",
                   {"eval_aoi": aoi, "eval_energy_kj": energy}, {}, {"config": {}, "data": data},
                   {"base_algorithm": base})

    runs = [run("td3-lag-frozen", s, 19.0 + 0.4 * s, 40.4, "td3-lag") for s in (0, 1)]
    runs += [run("hover-oldest", s, 10.4, 40.0, "hover-oldest") for s in (0, 1)]
    runs += [run("dt-frozen", s, 19.6 + 0.4 * s, 40.4, "dt") for s in (0, 1)]
    runs += [run("apdt-frozen", s, 23.2, 41.0, "apdt") for s in (0, 1)]
    runs += [run("dt", s, 19.0, 40.4, "dt") for s in (0, 1)]  # learns online: not a frozen deployment
    runs += [run("dt-like-frozen", s, 19.0, 40.4, "bc") for s in (0, 1)]  # a cloner named like DT
    runs += [run("td3-lag-frozen", s, 21.0, 40.4, "td3-lag", 25.0) for s in (0, 1)]
    runs += [run("dt-frozen", s, 24.0, 40.4, "dt", 25.0) for s in (0, 1)]
    found = {(c.row, d): c for d, c in model_controls(Results("e", runs))}
    assert set(found) == {("dt-frozen", 20.0), ("apdt-frozen", 20.0), ("dt-frozen", 25.0)}
    dt, apdt = found["dt-frozen", 20.0], found["apdt-frozen", 20.0]
    assert dt.teacher == "td3-lag-frozen" and dt.teacher_aoi == pytest.approx(19.2)
    assert dt.passes and dt.shows_learning and not apdt.passes and not found["dt-frozen", 25.0].passes
    assert found["dt-frozen", 25.0].hover_aoi is None  # no hovering run at 25: not known there
    assert dt.model_cells(20.0) == ["dt-frozen", "20", "paper", "td3-lag-frozen", "2", "19.800", "19.200",
                                    "1.031", "40.40", "40.40", "1.000", "yes", "no"]
    assert len(MODEL_HEADER) == len(dt.model_cells(20.0)) and MODEL_HEADER[:2] == ["model", "rho"]
    mixed = [run(r.algorithm, r.seed, r.summary["eval_aoi"], r.summary["eval_energy_kj"],
                 r.tags["base_algorithm"], r.density, ("hover-oldest",)) for r in runs]
    assert model_controls(Results("e", mixed)) == []


def test_the_readme_check_reads_each_model_against_its_expert_both_ways(tmp_path):
    """A DT whose held-out loss still falls but whose frozen deployment ends within 10 % of its expert at
    every density, on every seed its curves have and where hovering would not, counts as shown to learn;
    an APDT at its plateau that fails there does not; so does not a pass that hovering would get, that no
    hovering run checks, or that covers fewer seeds than the curves."""
    from reports.readme import also_learned, models_checked

    def table(columns: list[str], *rows: list[str]) -> str:
        return "\n".join("| " + " | ".join(r) + " |" for r in (columns, ["---"] * len(columns), *rows)) + "\n"

    (tmp_path / "claims.md").write_text(table(["id", "note"], ["C3", "rule: threshold"]))
    (tmp_path / "controls.md").write_text(table(["control", "passes"], ["bc-expert-paper", "yes"]))
    curves = [["apdt", "0", "yes"], ["apdt", "1", "yes"], ["dt", "0", "no"], ["dt", "1", "yes"]]
    (tmp_path / "pretraining.md").write_text(table(["row", "seed", "plateau reached"], *curves))
    columns = ["model", "rho", "teacher", "seeds", "AoI ratio", "passes", "hovering passes too"]
    plateau = "controls 1 of 1 pass, plateau reached by 3 of 4 models (apdt, dt)"
    assert models_checked(tmp_path, "C3") == f"**no**: {plateau}"  # nothing read of the models themselves
    dt = [["dt-frozen", "15", "td3-lag-frozen", "2", "0.962", "yes", "no"],
          ["dt-frozen", "20", "td3-lag-frozen", "2", "1.031", "yes", "no"]]
    (tmp_path / "model_controls.md").write_text(table(columns, *dt))
    dt_passes = "dt-frozen passes against td3-lag-frozen (AoI ratio 0.96-1.03 over 2 rho)"
    assert models_checked(tmp_path, "C3") == f"yes: {plateau}, {dt_passes}"
    # a second reading in the README's last column gives the same answer in a word
    assert also_learned(tmp_path, "C3") == "; shown to learn: yes"
    assert also_learned(tmp_path, "C0-td3-lag") == ""  # reads no DT or APDT
    assert models_checked(tmp_path, "C2") == (
        "yes: controls 1 of 1 pass, plateau reached by 2 of 2 models (apdt)")
    # APDT at its plateau but far from its expert: no, and named
    (tmp_path / "model_controls.md").write_text(table(
        columns, ["apdt-frozen", "20", "td3-lag-frozen", "2", "1.213", "no", "no"], *dt))
    assert models_checked(tmp_path, "C2") == (
        "**no**: controls 1 of 1 pass, plateau reached by 2 of 2 models (apdt), apdt-frozen fails against "
        "td3-lag-frozen (AoI ratio 1.21)")
    assert also_learned(tmp_path, "C2") == "; shown to learn: no"
    assert models_checked(tmp_path, "C3") == (
        f"**no**: {plateau}, apdt-frozen fails against td3-lag-frozen (AoI ratio 1.21), {dt_passes}")
    for hovering, seeds, how in (("yes", "2", "passes only as hovering would"),
                                 ("-", "2", "passes, hovering not read"),
                                 ("no", "1", "passes on fewer seeds than its curves")):
        (tmp_path / "model_controls.md").write_text(table(
            columns, ["dt-frozen", "20", "td3-lag-frozen", seeds, "1.031", "yes", hovering]))
        assert models_checked(tmp_path, "C0-dt") == (
            "**no**: controls 1 of 1 pass, plateau reached by 1 of 2 models (dt), dt-frozen "
            f"{how} against td3-lag-frozen (AoI ratio 1.03)"), how
