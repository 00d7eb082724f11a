"""DT and APDT: the transformer's causality, APDT's pooling invariances, the loss's padding, the
targets' decrement, the prompt buffer, checkpoints and determinism."""

import copy
import functools
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from apdt import registry
from apdt.checkpoint import load_arrays
from apdt.datasets import PROMPT_LEN, Dataset, collect, record
from apdt.env import BatchedUavAoi
from apdt.model import UserPooling
from apdt.registry import PretrainSetup, Transition
from apdt.rollout import run_episodes
from apdt.scenario import Scenario, binding_budget_j
from apdt.transformer import CausalTransformer, TransformerConfig
from apdt.windows import windows

TARGET = Scenario.preset("binding", density=4, horizon=20)
TINY = {"pretrain_steps": 30, "context": 4, "d_model": 16, "layers": 1, "batch_size": 8}
TINY_DT = {**TINY, "finetune_steps": 2}


def tiny(name):
    return TINY_DT if name.startswith("dt") else TINY


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("datasets")
    paths = {}
    for n in (3, 4):
        scenario = Scenario.preset("binding", num_users=n, horizon=20)
        data = collect(registry.make("hover-oldest", scenario=scenario), scenario, 200, seed=n, num_envs=5)
        paths[f"u{n}"] = root / f"u{n}.npz"
        data.save(paths[f"u{n}"])
    return paths


TRAIN = tuple(Scenario.preset("binding", num_users=n, horizon=20) for n in (3, 4))
TINY_TD3 = {"hidden": 16, "num_envs": 2, "pretrain_episodes": 8, "warmup_steps": 40, "batch_size": 16,
            "buffer_size": 1000}


@functools.cache
def td3_model(seed: int) -> Path:
    """The `td3-lag` model of a seed, which DT's helper starts from (trained once per test session)."""
    path = Path(tempfile.mkdtemp(prefix="td3-lag-")) / f"td3-lag-s{seed}.npz"
    td3 = registry.make("td3-lag", TINY_TD3, scenario=TARGET, seed=seed)
    td3.pretrain(PretrainSetup(TRAIN, seed=seed, log=lambda _: None))
    td3.save(path)
    return path


def trained(name, datasets, seed=0, **overrides):
    algo = registry.make(name, {**tiny(name), **overrides}, scenario=TARGET, seed=seed)
    models = {b: td3_model(seed) for b in algo.builds_on}
    summary = algo.pretrain(PretrainSetup(TRAIN, seed=seed, datasets=datasets, models=models,
                                          log=lambda _: None))
    return algo, summary


def test_dt_helper_episodes_are_the_td3_lag_rows_own(datasets):
    """DT's helper is the `td3-lag` model of the seed, learning online on the users of DT's own episodes:
    its episodes are exactly those of the `td3-lag` row deployed from that model."""
    dt, _ = trained("dt", datasets)
    helper_aoi = [r["helper_aoi"] for r in run_episodes(TARGET, dt, 3, seed=0)]
    row_aoi = [r["aoi"] for r in run_episodes(TARGET, _loaded_td3(), 3, seed=0)]
    np.testing.assert_allclose(helper_aoi, row_aoi, rtol=1e-6)
    assert len(set(row_aoi)) == 3  # learning and meeting new users: not a constant


def test_dt_replaying_the_td3_lag_rows_recorded_episodes_gives_the_live_numbers(datasets):
    """The speed lever: DT takes the `td3-lag` row's recorded episodes instead of running its helper;
    DT's own episodes, losses and helper AoI are the same, number for number."""
    live, _ = trained("dt", datasets)
    live_rows = run_episodes(TARGET, live, 3, seed=0)
    recorded, row_rows = record(_loaded_td3(), TARGET, 3, seed=0)
    plain = run_episodes(TARGET, _loaded_td3(), 3, seed=0)
    assert [r["aoi"] for r in row_rows] == [r["aoi"] for r in plain]  # recording changes nothing
    replayed, _ = trained("dt", datasets)
    replayed.replay = recorded
    assert run_episodes(TARGET, replayed, 3, seed=0) == live_rows


def test_a_replaying_dt_checkpoints_without_its_helper_and_resumes_exactly(datasets, tmp_path):
    """Replaying, DT never runs its helper, so its checkpoints leave the helper (and its replay buffer)
    out; resumed with the recording again, the run continues number for number. Without the recording
    it says so instead of playing a helper that never learnt along."""
    recorded, _ = record(_loaded_td3(), TARGET, 3, seed=0)
    uninterrupted, _ = trained("dt", datasets)
    uninterrupted.replay = recorded
    reference = run_episodes(TARGET, uninterrupted, 3, seed=0)
    first, _ = trained("dt", datasets)
    first.replay = recorded
    run_episodes(TARGET, first, 2, seed=0)
    first.save(tmp_path / "dt.npz")
    arrays, _ = load_arrays(tmp_path / "dt.npz")
    assert not any(k.startswith("helper.") for k in arrays)
    resumed = registry.make("dt", TINY_DT, scenario=TARGET, seed=0)
    resumed.load(tmp_path / "dt.npz")
    assert resumed.helper is None
    resumed.use_recordings({"td3-lag": recorded})
    assert run_episodes(TARGET, resumed, 3, seed=0, first_episode=2) == reference[2:]
    orphan = registry.make("dt", TINY_DT, scenario=TARGET, seed=0)
    orphan.load(tmp_path / "dt.npz")
    with pytest.raises(RuntimeError, match="no TD3-Lag helper"):
        run_episodes(TARGET, orphan, 3, seed=0, first_episode=2)
    short = registry.make("dt", TINY_DT, scenario=TARGET, seed=0)
    short.load(tmp_path / "dt.npz")
    short.use_recordings({"td3-lag": recorded[:2]})
    with pytest.raises(RuntimeError, match="has 2 episodes"):
        run_episodes(TARGET, short, 3, seed=0, first_episode=2)


@pytest.mark.parametrize("name, overrides", [("dt", {}), ("apdt", {"online_finetune_steps": 2})])
def test_online_fine_tuning_is_clocked_and_leaves_the_model_acting(name, overrides, datasets):
    """After the fine-tuning steps the model is back in eval mode (acting never drops out) and the
    'finetune' clock has counted them; a model that does not fine-tune reports no clock."""
    algo, _ = trained(name, datasets, **overrides)
    assert algo.online_clocks() == {}
    run_episodes(TARGET, algo, 2, seed=0)
    assert not algo.model.training
    assert algo.online_clocks()["finetune"] > 0
    plain, _ = trained("apdt", datasets)
    run_episodes(TARGET, plain, 1, seed=0)
    assert plain.online_clocks() == {}


def _loaded_td3():
    td3 = registry.make("td3-lag", TINY_TD3, scenario=TARGET, seed=0)
    td3.load(td3_model(0))
    return td3


def test_causal_mask_later_tokens_never_change_earlier_outputs():
    torch.manual_seed(0)
    config = TransformerConfig(d_model=16, layers=2, heads=2, dropout=0.0, max_tokens=12)
    model = CausalTransformer(config).eval()
    x = torch.randn(2, 12, 16)
    y = x.clone()
    y[:, 7:] = torch.randn(2, 5, 16)
    out_x, out_y = model(x), model(y)
    torch.testing.assert_close(out_x[:, :7], out_y[:, :7])
    assert not torch.allclose(out_x[:, 7:], out_y[:, 7:])
    padded = torch.zeros(2, 12, dtype=torch.bool)
    padded[:, :3] = True  # left padding: what it holds must not matter
    z = x.clone()
    z[:, :3] = 100.0
    torch.testing.assert_close(model(x, padded)[:, 3:], model(z, padded)[:, 3:])


def test_pooling_ignores_absent_rows_and_the_order_of_present_users():
    torch.manual_seed(1)
    pool = UserPooling(8)
    uav = torch.randn(1, 2)
    users = torch.randn(1, 6, 3)
    mask = torch.tensor([[True, True, True, True, False, False]])
    with torch.no_grad():
        pooled, weights = pool(uav, users, mask)
    junk = users.clone()
    junk[:, 4:] = torch.randn(1, 2, 3) * 50
    torch.testing.assert_close(pool(uav, junk, mask)[0], pooled)
    assert weights[0, 4:].abs().max() == 0 and float(weights[0].sum()) == pytest.approx(1.0)
    order = torch.tensor([2, 0, 3, 1, 4, 5])
    torch.testing.assert_close(pool(uav, users[:, order], mask)[0], pooled, atol=1e-6, rtol=1e-5)
    empty = pool(uav, users, torch.zeros_like(mask))[0]
    assert torch.all(empty == 0)


def test_padded_users_leave_apdt_action_unchanged(datasets):
    algo, _ = trained("apdt", datasets)
    env = BatchedUavAoi(TARGET, 2, seed=3)
    obs = env.reset()
    algo.begin_episode(obs)
    saved = copy.deepcopy(algo.context)
    rng = algo.rng.bit_generator.state
    first = algo.act(obs)
    junk = {k: v.copy() for k, v in obs.items()}
    junk["users"][~obs["mask"]] = 123.0  # rows of absent users
    algo.context, algo.rng.bit_generator.state = saved, rng
    np.testing.assert_allclose(algo.act(junk), first, rtol=1e-6)


def test_an_episodes_prompt_embedded_once_gives_the_same_actions(datasets):
    """Acting embeds the episode's prompt once (`prompt_tokens`); every slot's output must equal the
    forward pass that embeds the prompt window itself, exactly."""
    algo, _ = trained("apdt", datasets)
    env = BatchedUavAoi(TARGET, 3, seed=5)
    obs = env.reset()
    algo.begin_episode(obs)
    assert algo.prompt_tokens is not None
    for _ in range(6):
        output = algo.predict(obs)
        with torch.no_grad():
            reference = algo.model(algo.context.to_torch(), algo.prompt_batch())
        assert torch.equal(output.actions, reference.actions)
        assert torch.equal(output.pooling, reference.pooling)
        action = algo.take(output)
        next_obs, reward, cost, truncated, info = env.step(action)
        algo.observe(Transition(obs, action, reward, cost, next_obs, truncated, info))
        obs = next_obs
    no_prompt, _ = trained("apdt", datasets, prompt=False)
    no_prompt.begin_episode(env.reset())
    assert no_prompt.prompt_tokens is None


def test_the_paper_rows_have_the_scalar_head_and_the_pointer_is_a_variant():
    target = Scenario.preset("binding")
    for name in ("apdt", "dt"):
        assert registry.make(name, scenario=target).config.user_head == "scalar"
        pointer = registry.make(f"{name}-pointer", scenario=target)
        assert pointer.config.user_head == "pointer" and pointer.name == name
        assert registry.base_algorithm(f"{name}-pointer") == name
    assert {"apdt-pointer", "dt-pointer"} <= set(registry.names())


@pytest.mark.parametrize("name, variant", [("apdt-pointer", {}), ("dt-pointer", {})])
def test_user_component_is_a_row_choice_at_a_bin_centre(name, variant, datasets):
    """The pointer head (this suite's extension): a3 is trained as the weighted mean of the rows' bin
    centres and acted on at the top row's centre; absent rows get no weight. Acting on the expectation
    instead chooses the row the weighted mean falls in, at its centre. The paper's scalar head regresses
    a3 and has no row weights."""
    algo, _ = trained(name, datasets, **variant)
    obs = BatchedUavAoi(TARGET, 4, seed=5).reset()
    state = algo.rng.bit_generator.state  # the same prompt for both ways of acting
    algo.begin_episode(obs)
    output = algo.predict(obs)
    action = algo.take(output)
    count = np.maximum(obs["mask"].sum(1), 1)[:, None]
    centres = np.where(obs["mask"], 2 * (np.arange(TARGET.max_users) + 0.5) / count - 1, 0)
    rows = output.row_logp.exp()[:, -1].numpy()
    assert (rows[~obs["mask"]] == 0).all()
    np.testing.assert_allclose(action[:, 2], centres[np.arange(4), rows.argmax(1)], rtol=1e-6, atol=1e-7)
    expectation, _ = trained(name, datasets, **variant, pointer_act="expectation")  # what the MSE trains
    expectation.rng.bit_generator.state = state
    expectation.begin_episode(obs)
    mean = (rows * centres).sum(1)
    row_of_mean = np.minimum(np.floor((mean + 1) / 2 * count[:, 0]), count[:, 0] - 1)
    np.testing.assert_allclose(expectation.act(obs)[:, 2], 2 * (row_of_mean + 0.5) / count[:, 0] - 1,
                               rtol=1e-6, atol=1e-7)
    for scalar in ("dt", "apdt"):
        conventional, _ = trained(scalar, datasets)
        conventional.begin_episode(obs)
        assert conventional.predict(obs).row_logp is None


def test_apdt_pointer_chooses_a_user_not_a_row(datasets):
    """At an episode's first slot the state token is order-invariant, so reordering the present users
    moves the pointer's choice with the user it chose."""
    algo, _ = trained("apdt-pointer", datasets)
    obs = BatchedUavAoi(TARGET, 1, seed=3).reset()
    count = int(obs["mask"][0].sum())
    assert count >= 3
    order = np.r_[np.roll(np.arange(count), 1), np.arange(count, TARGET.max_users)]
    shuffled = {**obs, "users": obs["users"][:, order]}
    chosen = []
    state = algo.rng.bit_generator.state  # the same prompt for both orders
    for o in (obs, shuffled):
        algo.rng.bit_generator.state = state
        algo.begin_episode(o)
        row = min(int((algo.act(o)[0, 2] + 1) / 2 * count), count - 1)
        chosen.append(tuple(o["users"][0, row]))
    assert chosen[0] == chosen[1]


@pytest.mark.parametrize("variant", [{}, {"representation": "extension"}])
def test_loss_ignores_padded_slots(datasets, variant):
    algo, _ = trained("apdt", datasets, **variant)
    data = Dataset.load(datasets["u3"])
    scenario = data.scenario()
    batch = windows(data, np.array([0, 1]), np.array([1, 2]), 4, scenario)  # first slots padded
    prompt = windows(data, np.array([0, 1]), np.array([4, 4]), PROMPT_LEN, scenario).to_torch()
    algo.model.eval()
    base = algo.loss(batch.to_torch(), prompt).item()
    batch.actions = batch.actions.copy()
    batch.actions[batch.padding] = 0.9
    assert algo.loss(batch.to_torch(), prompt).item() == pytest.approx(base, rel=1e-6)
    batch.actions[~batch.padding] += 0.1
    assert algo.loss(batch.to_torch(), prompt).item() != pytest.approx(base, rel=1e-6)


@pytest.mark.parametrize("name", ["apdt", "dt"])
def test_targets_decrement_every_slot(name, datasets):
    algo, _ = trained(name, datasets)
    env = BatchedUavAoi(TARGET, 1, seed=0)
    obs = env.reset()
    algo.begin_episode(obs)
    start = algo.to_go.copy()
    assert start[0, 1] <= TARGET.energy_budget_j and start[0, 0] < 0
    rewards, costs = 0.0, 0.0
    for _ in range(5):
        obs, reward, cost, _, _ = env.step(algo.act(obs))
        algo.observe(Transition(obs, None, reward, cost, obs, np.zeros(1, bool), {}))
        rewards, costs = rewards + reward[0], costs + cost[0]
    np.testing.assert_allclose(algo.to_go[0], [start[0, 0] - rewards, start[0, 1] - costs])
    assert algo.context.rtg[0, -1] == pytest.approx((start[0, 0] - rewards + reward[0]) / (10 * 20))


@pytest.mark.parametrize("name", ["apdt", "dt"])
def test_cost_to_go_token_through_run_episodes_by_hand(name, datasets):
    """Through the shared rollout: the cost-to-go the model reads at slot t is (C0 - the energy of slots
    0 .. t-1) / E_max, with C0 the target cost; hovering costs 400 J a slot and flying d costs
    400 + 30 d / 20 J, so the energies are known from the actions taken (recorded below)."""
    algo, _ = trained(name, datasets)
    seen, energies = [], []
    act = algo.act

    def recording_act(obs):
        action = act(obs)
        seen.append(float(algo.context.ctg[0, -1]))
        energies.append(400.0 + 30.0 * (90.0 * (np.clip(action[0, 0], -1, 1) + 1) / 2) / 20.0)
        return action

    algo.act = recording_act
    run_episodes(TARGET, algo, 1, seed=4)
    c0 = algo.initial_targets(TARGET)[1]
    expected = (c0 - np.concatenate([[0.0], np.cumsum(energies)[:-1]])) / TARGET.energy_budget_j
    np.testing.assert_allclose(seen, expected, rtol=1e-9)
    assert c0 == pytest.approx(min(algo.targets["cost_j"], TARGET.energy_budget_j))


def test_prompt_buffer_is_fifo_at_capacity(datasets):
    algo, _ = trained("apdt", datasets, prompt_buffer=10)
    assert len(algo.prompts) == 10  # P' starts from the pre-training prompts
    run_episodes(TARGET, algo, 3, seed=0)  # 20 slots / K = 5: four segments per episode, 12 in all
    starts = [int(p.segment.timesteps[0]) for p in algo.prompts]
    assert len(algo.prompts) == 10
    assert starts == [10, 15] + [0, 5, 10, 15] * 2  # the two oldest of the 12 fell out


@pytest.mark.parametrize("name, variant", [
    ("apdt", {}), ("dt", {}), ("apdt-pointer", {}),
    ("apdt", {"prompt": False}), ("apdt", {"cost_token": False}), ("apdt", {"state_encoder": "flat"}),
    ("apdt", {"representation": "extension"}), ("dt", {"representation": "extension"}),
])
def test_same_seed_same_numbers_and_checkpoint_round_trip(name, variant, datasets, tmp_path):
    a, sa = trained(name, datasets, **variant)
    b, sb = trained(name, datasets, **variant)
    sa.pop("pretrain_wall_s"), sb.pop("pretrain_wall_s")
    assert sa == sb
    a.save(tmp_path / "a.npz")
    c = registry.make(name, {**tiny(name), **variant}, scenario=TARGET, seed=7)
    c.load(tmp_path / "a.npz")
    rows_a = run_episodes(TARGET, a, 3, seed=2)
    assert rows_a == run_episodes(TARGET, b, 3, seed=2)
    assert rows_a == run_episodes(TARGET, c, 3, seed=2)


def test_attention_export(datasets, tmp_path):
    algo, _ = trained("apdt", datasets)
    run_episodes(TARGET, algo, 1, seed=0)
    algo.export_attention(tmp_path / "att.npz")
    arrays, meta = load_arrays(tmp_path / "att.npz")
    assert arrays["weights"].shape == (20, TARGET.max_users)
    present = arrays["mask"]
    np.testing.assert_allclose(arrays["weights"].sum(1)[present.any(1)], 1.0, rtol=1e-5)
    assert (arrays["weights"][~present] == 0).all() and meta["algorithm"] == "apdt"


def test_pretraining_without_datasets_is_refused():
    with pytest.raises(ValueError, match="needs the expert datasets"):
        registry.make("apdt", TINY, scenario=TARGET).pretrain(PretrainSetup((), seed=0))


def test_apdt_variants_are_off_by_default_and_run_when_asked(datasets):
    algo, _ = trained("apdt", datasets)
    assert algo.config.prompt_selection == "uniform" and algo.config.online_finetune_steps == 0
    before = [p.detach().clone() for p in algo.model.parameters()]
    run_episodes(TARGET, algo, 2, seed=0)
    assert all(torch.equal(a, b) for a, b in zip(before, algo.model.parameters(), strict=True))
    buffer = [p.segment.rtg.copy() for p in algo.prompts]  # online it adapts P' only
    algo.learning = False  # evaluation: nothing changes, P' included
    run_episodes(TARGET, algo, 2, seed=0)
    assert len(buffer) == len(algo.prompts)
    assert all(np.array_equal(a, p.segment.rtg) for a, p in zip(buffer, algo.prompts, strict=True))
    tuned, _ = trained("apdt", datasets, online_finetune_steps=2, prompt_selection="return")
    rows = run_episodes(TARGET, tuned, 2, seed=0)
    assert tuned.learning and all(np.isfinite(r["loss"]) for r in rows)
    with pytest.raises(ValueError, match="prompt_selection='best'"):
        registry.make("apdt", {**TINY, "prompt_selection": "best"}, scenario=TARGET)


@pytest.fixture(scope="module")
def weak_expert(tmp_path_factory):
    """Evidence at small scale: datasets of a weak expert on fixed 5, 6, 7 users (40 slots, with
    `binding`'s budget rule for 40 slots, 18.7 kJ, so that flying at random breaks it about half the
    time), deployment at rho = 9. The expert is `hover-oldest` with action noise 1.2, which makes its
    user choice nearly random (its AoI is about the number of users, like the TD3-Lag expert at full
    scale) with the oldest user still its most likely choice."""
    root = tmp_path_factory.mktemp("weak")
    paths, train = {}, []
    budget = {"horizon": 40, "energy_budget_j": binding_budget_j(horizon=40)}
    for n in (5, 6, 7):
        scenario = Scenario.preset("binding", num_users=n, **budget)
        data = collect(registry.make("hover-oldest", scenario=scenario), scenario, 1600, seed=n,
                       noise_std=1.2, num_envs=8)
        paths[f"u{n}"] = root / f"u{n}.npz"
        data.save(paths[f"u{n}"])
        train.append(scenario)
    target = Scenario.preset("binding", density=9, **budget)
    random = run_episodes(target, registry.make("random", scenario=target), 20, seed=1)
    assert np.mean([r["violation"] for r in random]) > 0.2  # the budget binds: flying at random breaks it
    return paths, tuple(train), target, float(np.mean([r["aoi"] for r in random]))


def deployed(name, weak_expert, config):
    paths, train, target, _ = weak_expert
    algo = registry.make(name, {"pretrain_steps": 300, "context": 4, "d_model": 32, "layers": 1,
                                "batch_size": 16, **config}, scenario=target, seed=0)
    algo.pretrain(PretrainSetup(train, seed=0, datasets=paths, log=lambda _: None))
    rows = run_episodes(target, algo, 20, seed=1)
    return float(np.mean([r["aoi"] for r in rows])), 1 - float(np.mean([r["violation"] for r in rows]))


def test_small_scale_evidence_apdt_pointer_reaches_the_bar(weak_expert):
    """The pointer extension pre-trained on the fixed populations and deployed at a higher density:
    AoI at least 30 % below `random`, in budget in at least 90 % of episodes (a budget that `random`
    breaks). Acting on the pointer's expectation instead of its top row misses the bar."""
    random_aoi = weak_expert[3]
    aoi, in_budget = deployed("apdt-pointer", weak_expert, {})
    assert aoi <= 0.7 * random_aoi and in_budget >= 0.9, (aoi, in_budget, random_aoi)
    expectation, _ = deployed("apdt-pointer", weak_expert, {"pointer_act": "expectation"})
    assert expectation > 0.7 * random_aoi, (expectation, random_aoi)


def test_dt_resumed_mid_online_phase_continues_exactly(datasets, tmp_path):
    """A DT checkpoint after online episode 2 holds its helper and its fine-tuning pool: the resumed run's
    third episode is the uninterrupted run's."""
    uninterrupted, _ = trained("dt", datasets)
    reference = run_episodes(TARGET, uninterrupted, 3, seed=0)
    first, _ = trained("dt", datasets)
    run_episodes(TARGET, first, 2, seed=0)
    first.save(tmp_path / "dt.npz")
    resumed = registry.make("dt", TINY_DT, scenario=TARGET, seed=0)
    resumed.load(tmp_path / "dt.npz")
    assert len(resumed.helper_episodes) == 2
    assert run_episodes(TARGET, resumed, 3, seed=0, first_episode=2) == reference[2:]


def test_the_context_at_each_slot_holds_the_episodes_last_slots_as_recorded(datasets):
    """What DT reads when it acts at slot t: the recorded episode's states, masks and actions at slots
    t-K+1 .. t (the slot being decided with a zero action), padding before slot 0, as `windows` cuts
    them from the recording; checked at every slot of an episode, past the point where the context
    first fills and shifts."""
    algo, _ = trained("dt", datasets)
    seen = []
    predict = algo.predict

    def watching(obs):
        output = predict(obs)
        seen.append(copy.deepcopy(algo.context.arrays()))
        return output

    algo.predict = watching
    (episode,), _ = record(algo, TARGET, 1, seed=3)
    k = algo.config.context
    for t, context in enumerate(seen):
        cut = windows(episode, np.array([0]), np.array([t]), k, TARGET)
        keep = ~cut.padding[0]
        np.testing.assert_array_equal(context["padding"][0], cut.padding[0])
        np.testing.assert_array_equal(context["timesteps"][0][keep], cut.timesteps[0][keep])
        np.testing.assert_array_equal(context["mask"][0][keep], cut.mask[0][keep])
        np.testing.assert_allclose(context["uav"][0][keep], cut.uav[0][keep], rtol=1e-6)
        np.testing.assert_allclose(context["users"][0][keep], cut.users[0][keep], rtol=1e-6)
        np.testing.assert_allclose(context["actions"][0][keep][:-1], cut.actions[0][keep][:-1], rtol=1e-6)
        assert not context["actions"][0][-1].any()  # not yet chosen
    assert len(seen) == TARGET.horizon > k


def test_pointer_modes_counts_the_argmax_rows_against_the_expert_by_hand():
    """scripts/pointer_modes.py: one window of 4 slots, the first padding; 3 users with AoI (1, 5, 3) in
    every slot, so row 0 is the just-served user and row 1 the oldest. Expert rows (real slots) 1, 2, 0:
    just served 1/3, oldest 1/3. Argmax rows 1, 1, 0 (weight 0.75 each): just served 1/3, oldest 2/3, the
    expert's 2/3."""
    from types import SimpleNamespace

    from apdt.env.actions import row_centre
    from apdt.windows import Window
    from scripts.pointer_modes import shares

    users = torch.zeros(1, 4, 3, 3)
    users[..., 2] = torch.tensor([1.0, 5.0, 3.0])
    expert = torch.tensor([[0, 1, 2, 0]])
    actions = torch.zeros(1, 4, 3)
    actions[..., 2] = row_centre(expert.float(), 3)
    window = Window(rtg=torch.zeros(1, 4), ctg=torch.zeros(1, 4), uav=torch.zeros(1, 4, 2), users=users,
                    mask=torch.ones(1, 4, 3, dtype=torch.bool), actions=actions,
                    timesteps=torch.arange(4)[None], padding=torch.tensor([[True, False, False, False]]))
    picked = torch.tensor([[2, 1, 1, 0]])
    logp = torch.log(torch.nn.functional.one_hot(picked, 3) * 0.5 + 0.25)  # the picked row 0.75, others 0.25
    algo = SimpleNamespace(sample_batch=lambda data, scenario, size: (window, None),
                           model=lambda w, p: SimpleNamespace(row_logp=logp))
    got = shares(algo, SimpleNamespace(scenario=lambda: None))
    assert got == pytest.approx({"expert just served": 1 / 3, "expert oldest": 1 / 3,
                                 "argmax just served": 1 / 3, "argmax oldest": 2 / 3,
                                 "argmax = expert": 2 / 3, "top row's weight": 0.75})


@pytest.mark.parametrize("name", ["dt", "apdt"])
def test_interrupted_pretraining_resumes_exactly_and_counts_both_legs(name, datasets, tmp_path):
    """Stopped at its last log line (step 30; progress saved at step 20), the pre-training resumed from
    its checkpoint ends with the uninterrupted model's weights, and its wall clock counts both legs (the
    first leg's seconds ride beside the checkpoint, here set to 1000 s)."""
    whole, _ = trained(name, datasets)
    ckpt = tmp_path / f"{name}.partial.npz"
    models = {b: td3_model(0) for b in whole.builds_on}

    def stop_at_the_end(line: str) -> None:
        if "step     30/30" in line:
            raise KeyboardInterrupt

    first = registry.make(name, {**tiny(name), "checkpoint_every": 10}, scenario=TARGET, seed=0)
    with pytest.raises(KeyboardInterrupt):
        first.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, models=models, checkpoint=ckpt,
                                     log=stop_at_the_end))
    assert 0 < json.loads(registry.clock_path(ckpt).read_text())["wall_s"] < 1000  # the first leg's
    registry.clock_path(ckpt).write_text('{"wall_s": 1000.0}')
    lines: list[str] = []
    resumed = registry.make(name, tiny(name), scenario=TARGET, seed=0)
    start = time.perf_counter()
    summary = resumed.pretrain(PretrainSetup(TRAIN, seed=0, datasets=datasets, models=models, checkpoint=ckpt,
                                             log=lines.append))
    assert lines[0].startswith(f"{name}: resumed at step 20")
    assert 1000 < summary["pretrain_wall_s"] < 1000 + time.perf_counter() - start
    for (key, x), (_, y) in zip(whole.state()[0].items(), resumed.state()[0].items(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=key)


def test_the_pooled_state_is_the_value_map_of_a_weighted_mean_of_the_users():
    """APDT's pooled state carries three numbers of the users, whatever its weights: W_V applied to the
    weighted mean of their (x, y, AoI). By hand first: two present users (0, 0, 1) and (1, 0, 3) and a
    zero query weigh alike, so the state is W_V (0.5, 0, 2), and an absent third row changes nothing;
    then for random queries and users, W_V of the mean under the weights the pooling returns."""
    torch.manual_seed(0)
    pool = UserPooling(4)
    users = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 3.0], [9.0, 9.0, 9.0]]])
    mask = torch.tensor([[True, True, False]])
    pooled, weights = pool(torch.zeros(1, 2), users, mask)
    torch.testing.assert_close(weights, torch.tensor([[0.5, 0.5, 0.0]]))
    torch.testing.assert_close(pooled, pool.w_v(torch.tensor([[0.5, 0.0, 2.0]])))
    users, mask = torch.randn(6, 5, 3), torch.rand(6, 5) < 0.7
    mask[:, :2] = True  # two users or more in every row
    pooled, weights = pool(torch.randn(6, 2), users, mask)
    assert (weights.max(-1).values < 0.999).all()  # not one user's row: the weights vary
    torch.testing.assert_close(pooled, pool.w_v((weights[..., None] * users).sum(-2)))


def test_the_pooling_diagnostic_reads_uniform_weights_as_one_and_one_user_as_zero():
    """scripts/pooling_diagnostic.py's entropy share, by hand: (0.5, 0.5) over 2 users and four quarters
    over 4 read 1; all weight on one of 3 reads 0; (0.5, 0.25, 0.25) reads (0.5 ln 2 + 0.5 ln 4) / ln 3 =
    1.0397 / 1.0986 = 0.9464."""
    from scripts.pooling_diagnostic import entropy_share

    weights = np.array([[0.5, 0.5, 0.0, 0.0], [0.25] * 4, [1.0, 0.0, 0.0, 0.0], [0.5, 0.25, 0.25, 0.0]])
    np.testing.assert_allclose(entropy_share(weights, np.array([2, 4, 3, 3])), [1.0, 1.0, 0.0, 0.9464],
                               atol=1e-4)
