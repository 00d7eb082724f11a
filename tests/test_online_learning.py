"""Protocol 4 (docs/protocol.md §5.3): whether a run learns online, read from the run itself, and the
frozen controls that say what learning online is worth."""

import numpy as np
import pytest
import torch

from apdt import registry
from apdt.metrics import IMPROVE_LEVEL, MIN_IMPROVEMENT, episode_noise, run_summary
from apdt.registry import PretrainSetup
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from tests.test_baselines import OFF_POLICY_TINY, SMALL, TINY, quiet
from tests.test_sequence_models import TARGET, datasets, tiny, trained  # noqa: F401 (a fixture)
from tests.test_sequence_models import TINY as TINY_SEQ

EPISODES = 200


def _noise(seed: int, n: int = EPISODES, sd: float = 0.05) -> np.ndarray:
    return 1.6 + sd * np.random.default_rng(seed).standard_normal(n)


def _summary(ratio: np.ndarray) -> dict[str, float]:
    return run_summary(ratio, np.zeros(len(ratio)), np.ones(len(ratio)))


# ---------------------------------------------------------------------------------------------- the rule
def test_improvement_by_hand():
    """20 episodes at 2.0, then 180 at 1.0: early 2.0 against final 1.0, improvement 2 / 1 - 1 = 1. The
    only successive difference is one of 1.0: noise sqrt(1 / 199 / 2) = 0.0501, standard error
    0.0501 * sqrt(2 / 20) = 0.0159, so the gap of 1 is 63 of them: improved. It settles (one-sided band of
    5 % of 1.0) where the last 10-episode window holding a 2.0 ends: episodes 19..28 average 1.1, the
    window ending at episode 29 is all 1.0, so convergence_episode is 29."""
    ratio = np.r_[np.full(20, 2.0), np.full(180, 1.0)]
    assert episode_noise(ratio) == pytest.approx(np.sqrt(1 / 199 / 2))
    summary = _summary(ratio)
    assert summary["improved"] == 1.0 and summary["improvement"] == pytest.approx(1.0)
    half = 1.96 * np.sqrt(1 / 199 / 2) * np.sqrt(2 / 20)
    assert summary["improvement_low"] == pytest.approx(1.0 - half)
    assert summary["improvement_high"] == pytest.approx(1.0 + half)
    assert summary["convergence_episode"] == 29.0


def test_iid_noise_does_not_improve_and_settles_at_once():
    """A stationary policy: 400 runs of i.i.d. noise (normal, heavy-tailed t with 3 degrees of freedom,
    log-normal), at 200 and at 40 episodes, never read `improved` (the level is 1e-4 per run)."""
    flags = []
    for seed in range(400):
        rng = np.random.default_rng(seed)
        for n in (EPISODES, 40):
            for ratio in (_noise(seed, n), 1.6 + 0.03 * rng.standard_t(3, n),
                          1.2 * np.exp(0.1 * rng.standard_normal(n))):
                summary = _summary(ratio)
                flags.append(summary["improved"])
                assert summary["improved"] or summary["convergence_episode"] == 0.0
    assert sum(flags) == 0


def test_a_run_that_never_varies_does_not_improve():
    """hover-oldest at the AoI floor: every episode exactly the reference (ratio 1), no noise to beat."""
    assert _summary(np.ones(EPISODES))["improved"] == 0.0
    assert _summary(np.r_[np.full(20, 1.0 + MIN_IMPROVEMENT / 2), np.ones(180)])["improved"] == 0.0


def test_one_bad_episode_near_the_end_is_not_learning_nor_a_late_convergence():
    ratio = _noise(1)
    ratio[-3] += 1.0  # 20 standard deviations, in the final window: the run ends worse, one-sided
    summary = _summary(ratio)
    assert summary["improved"] == 0.0 and summary["convergence_episode"] == 0.0
    assert summary["improvement"] < 0


def test_a_step_improvement_and_a_slow_trend_are_learning():
    step = _noise(2)
    step[:30] += 0.3  # six standard deviations worse for the first 30 episodes
    summary = _summary(step)
    assert summary["improved"] == 1.0 and 29 <= summary["convergence_episode"] <= 45
    assert summary["improvement_low"] > 0.15
    trend = _noise(3) + np.linspace(0.3, 0.0, EPISODES)  # worse by 0.3 at the start, falling to 0
    summary = _summary(trend)
    assert summary["improved"] == 1.0 and summary["convergence_episode"] > 100  # it learns to the end


def test_an_improvement_followed_by_a_relapse_is_not_learning():
    ratio = _noise(4)
    ratio[:20] += 0.3
    ratio[100:] += 0.3  # better from episode 20 to 99, then back where it began
    summary = _summary(ratio)
    assert summary["improved"] == 0.0 and summary["convergence_episode"] == 0.0


def test_being_better_than_the_final_level_is_not_being_unsettled():
    """An improving run that dips below its final level mid-run (one-sided band): it has settled."""
    ratio = _noise(5, sd=0.01)
    ratio[:20] += 0.3
    ratio[100:110] -= 0.3  # ten episodes far better than the end
    assert _summary(ratio)["improved"] == 1.0
    assert _summary(ratio)["convergence_episode"] < 40
    assert IMPROVE_LEVEL == 1e-4  # the level docs/protocol.md states


@pytest.mark.parametrize("preset", ["binding", "contested"])
def test_the_stationary_policies_do_not_improve_on_real_episodes(preset):
    """The heuristics and `random` over 40 online episodes at rho = 20 (quick's run length), 2 seeds."""
    scenario = Scenario.preset(preset, density=20.0)
    for name in ("hover-oldest", "fly-oldest", "paced-oldest", "random"):
        for seed in (0, 1):
            rows = run_episodes(scenario, registry.make(name, scenario=scenario, seed=seed), 40, seed=seed)
            summary = run_summary(*(np.array([r[k] for r in rows])
                                    for k in ("aoi", "violation", "oldest_first_aoi")))
            assert summary["improved"] == 0.0, (preset, name, seed, summary)


# ---------------------------------------------------------------------------------------------- frozen rows
def test_every_learned_method_has_a_frozen_control_that_deploys_its_model():
    for method in (*registry.LEARNED, "apdt-pointer", "dt-pointer"):
        frozen = f"{method}-frozen"
        assert registry.variant_overrides(frozen) == {**registry.variant_overrides(method),
                                                      "online_learning": False}
        assert registry.pretrains_as(frozen) == method
        # a sweep that sets more than online fields for it makes it a model of its own
        own = {frozen: {"hidden": 8}}
        assert registry.pretrains_as(frozen, lambda link, own=own: own.get(link, {})) == frozen
    assert registry.pretrains_as("apdt-pointer") == "apdt-pointer"  # the head changes pre-training


def _learner(name: str, frozen: bool):
    config = {**(TINY if name == "ipo" else OFF_POLICY_TINY), "online_learning": not frozen}
    algo = registry.make(name, config, scenario=SMALL, seed=0)
    algo.pretrain(PretrainSetup((SMALL,), seed=0, log=quiet))
    algo.begin_online()
    return algo


def _weights(algo) -> dict[str, np.ndarray]:
    arrays, _ = algo.state()
    return {k: v.copy() for k, v in arrays.items() if not k.startswith("replay") and k != "torch_rng"}


@pytest.mark.parametrize("name", ["td3-lag", "sac-lag", "ipo"])
def test_a_frozen_learner_explores_as_its_row_but_never_updates(name):
    """Same pre-trained model, same users: the learning row's first episode acts as the frozen row's
    (exploration noise included: the same draws), then only the learning row changes its weights, its
    multiplier and its buffer."""
    learning, frozen = _learner(name, False), _learner(name, True)
    assert frozen.frozen and not learning.frozen
    before, lam = _weights(frozen), float(frozen.multiplier.value)
    rows = {which: run_episodes(SMALL, algo, 3, seed=0) for which, algo in (("l", learning), ("f", frozen))}
    assert rows["l"][0]["aoi"] == rows["f"][0]["aoi"] or name != "ipo"  # IPO updates only after an episode
    after = _weights(frozen)
    assert all(np.array_equal(before[k], after[k]) for k in before), name
    assert float(frozen.multiplier.value) == lam
    assert any(not np.array_equal(before[k], v) for k, v in _weights(learning).items()), name
    frozen.learning = False  # evaluation: deterministic actions, as for every row
    assert np.array_equal(frozen.act(_obs()), frozen.act(_obs()))


def _obs():
    from apdt.env import BatchedUavAoi

    return BatchedUavAoi(SMALL, 1, seed=0).reset()


def test_frozen_apdt_keeps_its_pre_training_prompts_and_frozen_dt_does_not_fine_tune(datasets):  # noqa: F811
    apdt, _ = trained("apdt-frozen", datasets)
    apdt.begin_online()
    prompts = [p.ret for p in apdt.prompts]
    run_episodes(TARGET, apdt, 2, seed=0)
    assert [p.ret for p in apdt.prompts] == prompts  # P' not filled
    learning, _ = trained("apdt", datasets)
    learning.begin_online()
    run_episodes(TARGET, learning, 2, seed=0)
    assert [p.ret for p in learning.prompts] != prompts  # its own segments entered P'
    dt, _ = trained("dt-frozen", datasets)
    dt.begin_online()
    weights = {k: v.clone() for k, v in dt.model.state_dict().items()}
    assert run_episodes(TARGET, dt, 2, seed=0)[0].get("loss") is None
    assert all(torch.equal(weights[k], v) for k, v in dt.model.state_dict().items())


@pytest.mark.parametrize("name", ["apdt-frozen", "dt-frozen"])
def test_a_frozen_control_played_side_by_side_meets_each_episode_as_alone(name, datasets):  # noqa: F811
    """The harness plays a frozen control's episodes in batches (`episodes_independent`): episode j
    meets env seed base + j either way, and a deterministic model's metrics are those of one by one."""
    alone, _ = trained(name, datasets)
    alone.begin_online()
    assert alone.episodes_independent
    one_by_one = run_episodes(TARGET, alone, 4, seed=3)
    batched, _ = trained(name, datasets)
    batched.begin_online()
    side_by_side = run_episodes(TARGET, batched, 4, seed=3, num_envs=4)
    assert [r["env_seed"] for r in side_by_side] == [r["env_seed"] for r in one_by_one]
    for key in ("aoi", "energy_kj", "oldest_first_aoi"):
        np.testing.assert_allclose([r[key] for r in side_by_side], [r[key] for r in one_by_one], rtol=1e-5)
    learning, _ = trained(name.removesuffix("-frozen"), datasets)
    learning.begin_online()
    assert not learning.episodes_independent  # its episodes change it: one at a time


def test_apdts_initial_cost_to_go_is_a_setting_and_keeps_the_pre_trained_model(datasets):  # noqa: F811
    """C(1): by the rule (the datasets' quantile, at most the budget), `target_cost_kj` (50 kJ: 50 000 J,
    above TARGET's budget too) or `target_cost` (1.1 of the budget); a variant that only sets it deploys
    `apdt`'s own pre-trained model; both at once is refused."""
    algo, _ = trained("apdt", datasets)
    budget = TARGET.energy_budget_j
    assert algo.initial_targets(TARGET)[1] == min(algo.targets["cost_j"], budget)
    for overrides, expected in (({"target_cost_kj": 50.0}, 50_000.0), ({"target_cost": 1.1}, 1.1 * budget)):
        other = registry.make("apdt", {**TINY_SEQ, **overrides}, scenario=TARGET, seed=0)
        other.targets = dict(algo.targets)
        assert other.initial_targets(TARGET) == (algo.initial_targets(TARGET)[0], pytest.approx(expected))
    registry.register_variant("apdt-cost-1.1", "apdt", {"target_cost": 1.1})
    assert registry.pretrains_as("apdt-cost-1.1") == "apdt"
    with pytest.raises(ValueError, match="target_cost_kj or target_cost, not both"):
        registry.make("apdt", {"target_cost_kj": 40.0, "target_cost": 0.9}, scenario=TARGET)


def test_dts_initial_return_to_go_is_a_setting_and_a_sweep_expands_it(datasets, tmp_path):  # noqa: F811
    """R(1): by the rule (the datasets' per-user quantile times the users), or `target_return` x that
    (returns are negative: 0.8 asks for 20 % less AoI); C(1) untouched; a variant that only sets it
    deploys `dt`'s own model. `target_returns` in a sweep adds `<row>-r<t>` for the DT rows only."""
    from sweeps.spec import load

    algo, _ = trained("dt", datasets)
    ret, cost = algo.initial_targets(TARGET)
    assert ret < 0
    other = registry.make("dt", {**tiny("dt"), "target_return": 0.8}, scenario=TARGET, seed=0)
    other.targets = dict(algo.targets)
    assert other.initial_targets(TARGET) == (pytest.approx(0.8 * ret), cost)
    registry.register_variant("dt-return-0.8", "dt", {"target_return": 0.8})
    assert registry.pretrains_as("dt-return-0.8") == "dt"
    path = tmp_path / "f.toml"
    path.write_text('experiment = "f"\nprofile = "quick"\npreset = "contested"\n'
                    'algorithms = ["apdt", "dt", "hover-oldest"]\ndensities = [20.0]\nseeds = [0]\n'
                    'online_episodes = 4\ntarget_costs = [0.9, 1.1]\ntarget_returns = [0.8, 1.2]\n')
    sweep = load(path)
    assert sweep.algorithms == ("apdt", "dt", "hover-oldest", "apdt-c0.9", "apdt-c1.1", "dt-r0.8", "dt-r1.2")
    assert sweep.algorithm_config("dt-r0.8")["target_return"] == 0.8


def _frontier_results(energy_of, steering=("apdt", "apdt-no-cost")):
    """Runs of apdt-c<t> and apdt-no-cost-c<t> (5 seeds, rho 20, 10 episodes), whose final energy is
    energy_of(row, target, seed) kJ, and hover-oldest at 40 kJ; budget 46.75 kJ."""
    from reports.data import Results, Run

    runs = []
    rows = [(f"{row}-c{t:g}", row, t) for row in steering for t in (0.8, 0.9, 1.0, 1.1)]
    for name, row, target in [*rows, ("hover-oldest", "hover-oldest", 0.0)]:
        for seed in range(5):
            energy = 40.0 if row == "hover-oldest" else energy_of(row, target, seed)
            curves = {"aoi": np.full(10, 30.0), "energy_kj": np.full(10, energy),
                      "oldest_first_aoi": np.full(10, 20.0), "violation": np.zeros(10)}
            runs.append(Run(f"{name}{seed}", name, 20.0, seed, "h", "sha", {"final_aoi": 30.0}, curves,
                            {"energy_budget_kj": 46.75, "config": {"target_cost": target}}, {}))
    return Results("frontier", runs)


def test_c9_reads_the_rank_correlation_of_target_and_final_energy_by_hand():
    """apdt spends 20 + 25 t + 0.1 seed kJ (a spread of 7.5 kJ over targets 0.8-1.1, at least half of
    their 0.3 x 46.75 = 14.0 kJ range): rank correlation 1 at every seed, CI [1, 1] above 0.8: holds.
    Targets at or above hovering's 40 kJ: 0.9, 1.0 and 1.1 of 46.75 (0.8 x 46.75 = 37.4 is below it).
    Means over seeds 42.7, 45.2 and 47.7 kJ against 1.05 x (42.08, 46.75, 51.43) = 44.18, 49.09, 54.0:
    3 of 3 kept; within 5 % of the target (2.10, 2.34, 2.57 kJ) 42.7 (0.63 off) and 45.2 (1.55 off), not
    47.7 (3.73 off): 2 of 3 hit; over all four targets the means run from 20 + 20 + 0.2 = 40.2 to
    20 + 27.5 + 0.2 = 47.7 kJ, at AoI 30. The control without the cost token spends 41 kJ whatever the
    target: correlation 0, kept 3 of 3, hit only 0.9's (1.08 kJ off): 1 of 3."""
    from reports.claims import claims

    results = _frontier_results(lambda row, t, s: 41.0 if row == "apdt-no-cost" else
                                40.0 + 10 * (t - 0.8) if row == "bc-cost" else 20.0 + 25 * t + 0.1 * s,
                                ("apdt", "apdt-no-cost", "bc-cost"))
    c9 = {c.id: c for c in claims(results, 20.0)}["C9"]
    assert (c9.value, c9.low, c9.high, c9.verdict) == (1.0, 1.0, 1.0, "holds")
    assert "(40.0 kJ) kept 3 of 3, hit 2 of 3 (kept: final energy at most 5% over; hit: within 5%)" in c9.note
    assert ("apdt at C(1) x 0.8, 0.9, 1, 1.1 of the budget: final energy 40.20-47.70 kJ, AoI 30.00-30.00"
            in c9.note)
    assert ("apdt-no-cost (control: no cost token): 0.000 [0.000, 0.000], 5 seeds, targets kept 3 of 3, "
            "hit 1 of 3" in c9.note)
    # the positive control spends 40 + 10 (t - 0.8) kJ: 3 kJ over the targets, less than half their 14.0 kJ
    # range, so it counts as steering nothing (0), though it keeps 3 of 3 (41, 42, 43 kJ) and hits 0.9's
    assert ("bc-cost (positive control: a cost-conditioned cloner, relabelled in hindsight): 0.000 [0.000, "
            "0.000], 5 seeds, targets kept 3 of 3, hit 1 of 3") in c9.note
    flat = _frontier_results(lambda row, t, s: 41.0 + 0.1 * ((s + int(10 * t)) % 3))  # no order in t
    assert {c.id: c for c in claims(flat, 20.0)}["C9"].verdict == "does not hold"
    # a monotone response of 5 kJ per unit of target (1.5 kJ over the 14.0 kJ range): no steering
    drift = _frontier_results(lambda row, t, s: 40.0 + 5 * t)
    c9 = {c.id: c for c in claims(drift, 20.0)}["C9"]
    assert (c9.value, c9.verdict) == (0.0, "does not hold")


def test_c9_a_row_that_hovers_or_steers_backwards_does_not_hold_though_hovering_keeps_the_targets():
    """Rows that cannot steer, fed to C9's rule. One that hovers at every target (40 kJ, as hover-oldest
    and a frozen model that ignores C(1) do): spread 0 < 7.0 kJ, correlation 0 at every seed: does not
    hold, while the note's kept count, which hovering passes, reads 3 of 3 (40 <= 44.18, 49.09, 54.0), and
    it hits only 0.9's 42.08 kJ (2.08 off, within its 2.10): 1 of 3; so the verdict rests on the
    correlation, and the note says where the energy sits (40.00-40.00 kJ). One built to fail, spending
    70 - 25 t + 0.1 seed kJ (7.5 kJ over the targets, backwards): correlation -1 at every seed, CI [-1, -1]
    below 0.8: does not hold; kept: 45.2 and 42.7 kJ at 1.0 and 1.1, not 47.7 at 0.9 (> 44.18): 2 of 3;
    hit: only 45.2 at 1.0 (1.55 off; 47.7 is 5.63 off 42.08, 42.7 is 8.73 off 51.43): 1 of 3."""
    from reports.claims import claims

    hovers = {c.id: c for c in claims(_frontier_results(lambda row, t, s: 40.0), 20.0)}["C9"]
    assert (hovers.value, hovers.low, hovers.high, hovers.verdict) == (0.0, 0.0, 0.0, "does not hold")
    assert "kept 3 of 3, hit 1 of 3" in hovers.note
    assert "final energy 40.00-40.00 kJ" in hovers.note
    backwards = {c.id: c for c in claims(_frontier_results(lambda row, t, s: 70.0 - 25 * t + 0.1 * s),
                                         20.0)}["C9"]
    assert (backwards.value, backwards.low, backwards.high) == pytest.approx((-1.0, -1.0, -1.0))
    assert backwards.verdict == "does not hold"
    assert "kept 2 of 3, hit 1 of 3" in backwards.note


def test_c9s_steering_control_fed_rows_that_cannot_steer_reads_no_steering():
    """The steering control's reading in C9's note, fed what cannot steer: a bc-cost that hovers at every
    target (40 kJ, as hover-oldest), one that ignores its target (46 kJ everywhere, as a frozen model
    that never reads C(1)), one whose energy has no order in the target (random) and one built to fail,
    backwards (70 - 25 t): 0, 0, 0 and -1, never the 1 a steering row reads; apdt steers (20 + 25 t)."""
    from reports.claims import claims

    label = "bc-cost (positive control: a cost-conditioned cloner, relabelled in hindsight): "
    for energy, reads in ((lambda t, s: 40.0, "0.000 [0.000, 0.000]"),
                          (lambda t, s: 46.0, "0.000 [0.000, 0.000]"),
                          (lambda t, s: 41.0 + 0.1 * ((s + int(10 * t)) % 3), "0.000 [0.000, 0.000]"),
                          (lambda t, s: 70.0 - 25 * t + 0.1 * s, "-1.000 [-1.000, -1.000]")):
        results = _frontier_results(lambda row, t, s, e=energy: e(t, s) if row == "bc-cost"
                                    else 20.0 + 25 * t, ("apdt", "bc-cost"))
        c9 = {c.id: c for c in claims(results, 20.0)}["C9"]
        assert c9.verdict == "holds" and f"{label}{reads}, 5 seeds" in c9.note


def test_the_frontier_figure_labels_a_steering_row_at_its_ends_and_a_row_that_stays_put_once():
    """apdt spends 20 + 25 t kJ, 40.0 to 47.5 over targets 0.8-1.1, a line across the panel: its end
    targets are labelled "0.8" and "1.1". apdt-no-cost spends 41 kJ at every target, its four points in
    one place (0 of the panel's width and height): one label, "0.8-1.1". With both rows at 41 kJ, each
    gets one label, at a different offset from the other's."""
    import dataclasses

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from reports.data import Results
    from reports.frontier import figure_frontier

    targets = _frontier_results(lambda row, t, s: 41.0 if row == "apdt-no-cost" else 20.0 + 25 * t)
    # the rows themselves, at their default target, as a sweep runs them beside their targets
    rows = [dataclasses.replace(r, algorithm=r.algorithm.removesuffix("-c1"), run_id=f"{r.run_id}-row")
            for r in targets.runs if r.algorithm.endswith("-c1")]
    results = Results("frontier", [*targets.runs, *rows])
    fig = figure_frontier(results, 20.0, 46.75, lambda a: {"apdt": "C0", "apdt-no-cost": "C1"}.get(a))
    labels = sorted(text.get_text() for text in fig.axes[0].texts)
    plt.close(fig)
    assert labels == ["0.8", "0.8-1.1", "1.1"]
    # both rows at 41 kJ, on top of each other: one label each, at different corners
    both = Results("frontier", [dataclasses.replace(r, curves={**r.curves, "energy_kj": np.full(10, 41.0)})
                                for r in results.runs])
    fig = figure_frontier(both, 20.0, 46.75, lambda a: None)
    texts = fig.axes[0].texts
    plt.close(fig)
    assert [t.get_text() for t in texts] == ["0.8-1.1", "0.8-1.1"]
    assert texts[0].xyann != texts[1].xyann


def test_a_method_that_beats_its_control_but_whose_runs_do_not_improve_has_no_speed():
    """APDT beats its frozen control by 2 at every seed, but none of its runs improves (convergence 0,
    `improved` 0): its 0 is not "settled at once", so C1 and C4 are not testable (the ratio would read
    (24 + 1) / (0 + 1) = 25 and hold)."""
    from reports.claims import claims
    from tests.test_harness import FINAL, LEARNING, SETTLE, _five, _synthetic, _with_frozen

    final, settle = _with_frozen(_five(FINAL), {**SETTLE, "apdt": 0.0}, LEARNING)
    table = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}
    assert table["C0-apdt"].verdict == "holds"
    for cid in ("C1", "C4"):
        assert table[cid].verdict == "not testable", cid
        assert "apdt does not learn online" in table[cid].note and "0% of its runs improve" in table[cid].note


def test_a_scratch_row_starts_untrained_and_the_claims_read_it_as_the_drl_method():
    """`td3-lag-scratch` pre-trains nothing (its weights stay the initial ones, the same as an untouched
    td3-lag's of that seed); in an experiment with only scratch DRL rows, best DRL is one of them:
    C2 = 1 - 9 / 10.5 against sac-lag-scratch (FINAL's sac-lag)."""
    from reports.claims import claims
    from tests.test_harness import FINAL, SETTLE, _synthetic

    scratch = registry.make("td3-lag-scratch", OFF_POLICY_TINY, scenario=SMALL, seed=0)
    untouched = _weights(registry.make("td3-lag", OFF_POLICY_TINY, scenario=SMALL, seed=0))
    assert scratch.pretrain(PretrainSetup((SMALL,), seed=0, log=quiet)) == {"pretrain_episodes": 0.0}
    assert all(np.array_equal(untouched[k], v) for k, v in _weights(scratch).items())
    renamed = {(f"{k}-scratch" if k not in ("apdt", "dt") else k): v for k, v in FINAL.items()}
    settle = {(f"{k}-scratch" if k not in ("apdt", "dt") else k): v for k, v in SETTLE.items()}
    c2 = {c.id: c for c in claims(_synthetic(renamed, settle), 20.0)}["C2"]
    assert c2.measured_as.endswith("(sac-lag-scratch)") and c2.value == pytest.approx(1 - 9 / 10.5)


def test_c5_says_when_the_budget_discriminates():
    """hover-oldest at 50 (reference 10: far from the floor), paced-oldest at 38 within the budget: lower
    AoI costs energy, and C5a and C5b say so; with hovering at the reference they say it cannot."""
    from reports.claims import claims
    from reports.data import Results, Run

    def results(hover_aoi: float) -> Results:
        runs = []
        for name, final in (("apdt", 45.0), ("dt", 46.0), ("td3-lag", 44.0), ("hover-oldest", hover_aoi),
                            ("paced-oldest", 38.0)):
            for seed in range(5):
                curves = {"aoi": np.full(10, final), "energy_kj": np.full(10, 42.0),
                          "oldest_first_aoi": np.full(10, 10.0), "violation": np.zeros(10)}
                runs.append(Run(f"{name}{seed}", name, 20.0, seed, "h", "sha",
                                {"final_aoi": final, "final_violation_rate": 0.0}, curves,
                                {"energy_budget_kj": 46.75}, {}))
        return Results("c5", runs)

    table = {c.id: c for c in claims(results(50.0), 20.0)}
    for cid in ("C5a", "C5b"):
        assert "the budget discriminates here: paced-oldest flies within it to a final AoI of 38.00 " \
               "against hovering's 50.00" in table[cid].note, cid
    assert table["C5a"].verdict == "holds"  # APDT 45 and TD3-Lag 44, below hovering's 50 by more than 5 %
    table = {c.id: c for c in claims(results(10.0), 20.0)}
    assert "the budget cannot discriminate here" in table["C5b"].note
    # every compared method at or above hovering's AoI: they meet the budget by hovering
    table = {c.id: c for c in claims(results(46.0), 20.0)}
    assert table["C5a"].verdict == "not testable" and "rule: met by hovering" in table["C5a"].note
    assert "they end at 44.00-45.00" in table["C5a"].note


def test_a_frozen_scratch_row_leaves_its_warm_up_where_its_learning_row_does():
    """Off-policy rows act uniformly at random for `warmup_steps` slots (40 here); a frozen row stores
    nothing but counts its slots, so after 3 episodes of 20 slots both rows have seen 60 and act from
    their networks (the frozen one from its untrained network, with exploration noise)."""
    rows = {}
    for name in ("td3-lag-scratch", "td3-lag-scratch-frozen"):
        algo = registry.make(name, OFF_POLICY_TINY, scenario=SMALL, seed=0)
        algo.pretrain(PretrainSetup((SMALL,), seed=0, log=quiet))
        algo.begin_online()
        run_episodes(SMALL, algo, 3, seed=0)
        rows[name] = algo
    assert rows["td3-lag-scratch"].seen == rows["td3-lag-scratch-frozen"].seen == 60
    assert rows["td3-lag-scratch-frozen"].buffer.size == 0 < rows["td3-lag-scratch"].buffer.size
    # in its warm-up a frozen row's episodes depend on the slots seen: the harness plays them one at a time
    fresh = registry.make("td3-lag-scratch-frozen", OFF_POLICY_TINY, scenario=SMALL, seed=0)
    fresh.begin_online()
    assert not fresh.episodes_independent and rows["td3-lag-scratch-frozen"].episodes_independent


def test_a_speed_claim_can_fail_when_both_methods_learn():
    """Both learn (frozen controls 2 and 1 above, every run improving); APDT settles at episode 30 and
    sac-lag (best DRL) at 4: C1 = (4 + 1) / (30 + 1) = 0.161 at every seed, wholly below 4.5: does not
    hold by the threshold rule, not by a rule about levels."""
    from reports.claims import claims
    from tests.test_harness import FINAL, LEARNING, SETTLE, _five, _synthetic, _with_frozen

    final, settle = _with_frozen(_five(FINAL), {**SETTLE, "apdt": 30.0, "sac-lag": 4.0}, LEARNING)
    c1 = {c.id: c for c in claims(_synthetic(final, settle), 20.0)}["C1"]
    assert c1.value == pytest.approx(5 / 31) and c1.verdict == "does not hold"
    assert c1.note.startswith("rule: threshold")


def _played(policy: str, stream: int, seeds=range(5), episodes: int = 20) -> list:
    """Runs of a stationary policy on real episodes of SMALL (20 slots, 8.5 kJ budget): seed s meets the
    users of seed s whatever the row; `stream` seeds the policy's own noise (random's draws)."""
    from reports.data import Run

    runs = []
    for seed in seeds:
        rows = run_episodes(SMALL, registry.make(policy, scenario=SMALL, seed=100 * stream + seed), episodes,
                            seed=seed)
        curves = {k: np.array([r[k] for r in rows])
                  for k in ("aoi", "energy_kj", "oldest_first_aoi", "violation")}
        summary = run_summary(curves["aoi"], curves["violation"], curves["oldest_first_aoi"])
        runs.append(Run(f"{policy}{stream}-{seed}", policy, 20.0, seed, "h", "sha", summary, curves,
                        {"energy_budget_kj": SMALL.energy_budget_j / 1e3}, {}))
    return runs


def test_the_rules_on_rows_that_cannot_learn_and_on_rows_built_to_fail():
    """Every row here plays a stationary policy on real episodes, 5 seeds; the claims read them as the
    learned methods and their frozen controls. A control against its own twin (random against random,
    other noise; hovering against hovering) must not read `holds`; a row built to fail (random against
    a hovering control; `random`, over SMALL's budget in every episode, as DT or as a DRL row) must read
    `does not hold` or trip the budget; no stationary row reads as improving, so C1 and C4 stay `not
    testable`."""
    import dataclasses

    from reports.claims import claims
    from reports.data import Results
    from reports.learning import false_positives

    rows = {"td3-lag": ("random", 1), "td3-lag-frozen": ("random", 2),  # twins: no effect to find
            "sac-lag": ("random", 1), "sac-lag-frozen": ("hover-oldest", 1),  # built to fail C0
            "ipo": ("hover-oldest", 1), "ipo-frozen": ("random", 2),  # beats its control, learns nothing
            "apdt": ("hover-oldest", 1), "apdt-frozen": ("hover-oldest", 2),  # the same policy exactly
            "dt": ("random", 1), "dt-frozen": ("random", 2),  # over the budget in every episode
            "hover-oldest": ("hover-oldest", 1), "random": ("random", 3)}
    played = {key: _played(*key) for key in set(rows.values())}

    def results(**changed) -> Results:
        chosen = {**rows, **changed}
        return Results("controls", [dataclasses.replace(run, algorithm=name, run_id=f"{name}-{run.seed}")
                                    for name, key in chosen.items() for run in played[key]])

    table = {c.id: c for c in claims(results(), 20.0)}
    runs = results().runs
    assert false_positives(results()) == [] and all(r.summary["improved"] == 0.0 for r in runs)
    assert table["C0-td3-lag"].verdict == "inconclusive"  # random against random: the CI straddles 0
    assert table["C0-apdt"].verdict == "does not hold"    # identical runs: no effect, no spread
    assert table["C0-sac-lag"].verdict == "does not hold" and table["C0-sac-lag"].high < 0
    assert table["C0-ipo"].verdict == "holds"             # hovering beats random ...
    assert table["C1"].verdict == table["C4"].verdict == "not testable"  # ... yet nothing learns online
    assert table["C0-dt"].verdict == "inconclusive"
    assert table["C5b"].verdict == "holds" and table["C5b"].low > 0.10  # DT (random) over the budget
    assert table["C5a"].verdict == "does not hold"  # two DRL rows (random) break it too
    hovering = {c.id: c for c in claims(results(dt=("hover-oldest", 1), **{"td3-lag": ("hover-oldest", 1),
                                                 "sac-lag": ("hover-oldest", 1)}), 20.0)}
    assert hovering["C5b"].verdict == "does not hold"  # DT within the budget: the claim fails
    assert hovering["C5a"].verdict == "not testable"  # met, but by hovering: nothing to credit
