"""TD3-Lag, SAC-Lag and IPO: their shared parts by hand, determinism, checkpoints and resume."""

import json
import time

import numpy as np
import pytest
import torch

from apdt import registry
from apdt.features import budget_units, cost_units, flatten, reward_units
from apdt.registry import PretrainSetup, clock_path
from apdt.rollout import run_episodes
from apdt.scenario import Scenario
from baselines.common.lagrange import Lagrange
from baselines.common.replay import ReplayBuffer
from baselines.ipo import Barrier, gae

LEARNERS = ("td3-lag", "sac-lag", "ipo")
# 8.5 kJ for 20 slots (hovering costs 8 kJ, and `binding`'s rule would give 9.35): an untrained actor
# (d near d_max / 2) and uniform exploration both exceed it, so the multipliers move; with the 100-slot
# budget a 20-slot episode could never exceed it and lambda would stay 0
SMALL = Scenario.preset("binding", num_users=4, horizon=20, energy_budget_j=8_500.0)
TINY = {"hidden": 16, "num_envs": 2, "pretrain_episodes": 8, "greedy_eval_every": 4}
OFF_POLICY_TINY = {**TINY, "warmup_steps": 40, "batch_size": 16, "buffer_size": 1000}


def tiny(name: str) -> dict:
    return TINY if name == "ipo" else OFF_POLICY_TINY


def quiet(_: str) -> None:
    pass


def test_features_by_hand():
    scenario = Scenario.preset("binding", num_users=2, max_users=3)
    users = np.array([[[125.0, -250.0, 20.0], [0.0, 50.0, 1.0], [99.0, 99.0, 99.0]]])  # row 3 absent
    obs = {"uav": np.array([[100.0, 100.0]]), "users": users, "mask": np.array([[True, True, False]])}
    np.testing.assert_allclose(flatten(obs, scenario),
                               [[0.4, 0.4, 0.5, -1.0, 2.0, 0.0, 0.2, 0.1, 0.0, 0.0, 0.0]], rtol=1e-6)
    assert budget_units(scenario) == pytest.approx(50.0)  # (46750 - 100 * 400) / 135
    np.testing.assert_allclose(cost_units(np.array([400.0, 535.0, 467.5]), scenario), [0, 1, 0.5])
    np.testing.assert_allclose(reward_units(np.array([-10.0])), [-1.0])


def test_lagrange_and_barrier_by_hand():
    lam = Lagrange(init=0.0, lr=0.5, budget=50.0, horizon=100)
    assert lam.update(60.0) == pytest.approx(0.5 * 10 / 100)
    assert lam.update(40.0) == 0.0  # projected back to lambda >= 0
    barrier = Barrier(t=1.0, floor=0.02, budget=50.0)
    assert barrier.update(40.0) == pytest.approx(1 / 10)
    assert barrier.update(60.0) == pytest.approx(1 / (0.02 * 50))  # infeasible: clipped slack


def test_gae_by_hand():
    rewards = np.array([[1.0], [2.0]])
    values = np.array([[0.5], [1.0]])
    adv, ret = gae(rewards, values, np.array([4.0]), gamma=0.5, lam=0.5)
    delta1 = 2.0 + 0.5 * 4.0 - 1.0           # 3.0
    delta0 = 1.0 + 0.5 * 1.0 - 0.5           # 1.0
    np.testing.assert_allclose(adv[:, 0], [delta0 + 0.25 * delta1, delta1])
    np.testing.assert_allclose(ret, adv + values)


def test_replay_buffer_wraps_and_round_trips():
    buf = ReplayBuffer(capacity=3, obs_dim=1, act_dim=1)
    for k in range(2):
        buf.add(np.full((2, 1), k), np.zeros((2, 1)), np.full(2, k), np.zeros(2), np.zeros((2, 1)),
                np.zeros(2))
    assert buf.size == 3 and buf.cursor == 1 and list(buf.reward) == [1.0, 0.0, 1.0]
    other = ReplayBuffer(capacity=3, obs_dim=1, act_dim=1)
    other.restore(buf.state())
    np.testing.assert_array_equal(other.obs, buf.obs)
    assert (other.size, other.cursor) == (3, 1)


def test_a_marked_buffer_checkpoints_only_what_was_added_and_restores_onto_its_base():
    """Capacity 4, a base of 3 transitions (rewards 0, 1, 2; cursor 3), marked; then 2 added (rewards 10,
    11) land at rows 3 and 0: the checkpoint holds just those 2, and a buffer holding the base (marked)
    becomes the original exactly. Without the base the checkpoint is refused; once the run has added a
    whole capacity the checkpoint is whole again."""
    def add(buf, *rewards):
        n = len(rewards)
        buf.add(np.array(rewards, float)[:, None], np.zeros((n, 1)), np.array(rewards, float), np.zeros(n),
                np.zeros((n, 1)), np.zeros(n))

    def based():
        buf = ReplayBuffer(capacity=4, obs_dim=1, act_dim=1)
        add(buf, 0, 1, 2)
        buf.mark()
        return buf
    buf = based()
    add(buf, 10, 11)
    assert list(buf.reward) == [11.0, 1.0, 2.0, 10.0] and (buf.size, buf.cursor) == (4, 1)
    state = buf.state()
    assert list(state["replay.reward"]) == [10.0, 11.0] and list(state["replay.base"]) == [3, 3, 2]
    other = based()
    other.restore(state)
    np.testing.assert_array_equal(other.reward, buf.reward)
    np.testing.assert_array_equal(other.obs, buf.obs)
    assert (other.size, other.cursor, other.added) == (4, 1, 2)
    add(other, 12)  # and it goes on as the original does
    add(buf, 12)
    np.testing.assert_array_equal(other.reward, buf.reward)
    with pytest.raises(RuntimeError, match="load the pre-trained model"):
        ReplayBuffer(capacity=4, obs_dim=1, act_dim=1).restore(state)
    add(buf, 13, 14)  # 5 added since the mark: more than the capacity
    assert len(buf.state()["replay.reward"]) == 4 and "replay.base" not in buf.state()


def _train(name: str, seed: int = 0, **overrides):
    algo = registry.make(name, {**tiny(name), **overrides}, scenario=SMALL, seed=seed)
    summary = algo.pretrain(PretrainSetup((SMALL, SMALL.replace(num_users=3)), seed=seed, log=quiet))
    return algo, summary


@pytest.mark.parametrize("name", LEARNERS)
def test_same_seed_same_updates_and_metrics(name):
    a, sa = _train(name)
    b, sb = _train(name)
    assert a.losses == b.losses and a.losses
    for (key, x), (_, y) in zip(a.state()[0].items(), b.state()[0].items(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=key)
    sa.pop("pretrain_wall_s"), sb.pop("pretrain_wall_s")
    assert sa == sb
    fresh = registry.make(name, tiny(name), scenario=SMALL).multiplier.value
    assert a.multiplier.value > fresh and a.multiplier.value == b.multiplier.value  # the budget bound
    rows_a = run_episodes(SMALL, a, 3, seed=5)
    rows_b = run_episodes(SMALL, b, 3, seed=5)
    assert rows_a == rows_b and all("lambda" in r for r in rows_a)
    c, _ = _train(name, seed=1)
    assert c.losses != a.losses


@pytest.mark.parametrize("name", LEARNERS)
def test_interrupted_pretraining_resumes_exactly(name, tmp_path):
    whole, _ = _train(name)
    ckpt = tmp_path / f"{name}.npz"
    first = registry.make(name, {**tiny(name), "pretrain_episodes": 4, "checkpoint_every": 2},
                          scenario=SMALL, seed=0)
    first.pretrain(PretrainSetup((SMALL, SMALL.replace(num_users=3)), seed=0, checkpoint=ckpt, log=quiet))
    clock = clock_path(ckpt)  # the first leg's seconds, beside its checkpoint; say it spent 1000 s
    assert 0 < json.loads(clock.read_text())["wall_s"] < 1000
    clock.write_text(json.dumps({"wall_s": 1000.0}))
    lines: list[str] = []
    resumed = registry.make(name, tiny(name), scenario=SMALL, seed=0)  # a new process, in effect
    start = time.perf_counter()
    summary = resumed.pretrain(PretrainSetup((SMALL, SMALL.replace(num_users=3)), seed=0, checkpoint=ckpt,
                                             log=lines.append))
    assert 1000 < summary["pretrain_wall_s"] < 1000 + time.perf_counter() - start  # both legs
    assert lines[0].startswith(f"{name}: resumed at episode 4")
    for (key, x), (_, y) in zip(whole.state()[0].items(), resumed.state()[0].items(), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=key)
    fresh = registry.make(name, tiny(name), scenario=SMALL).multiplier.value
    assert whole.multiplier.value > fresh and resumed.multiplier.value == whole.multiplier.value


@pytest.mark.parametrize("name", LEARNERS)
def test_checkpoint_round_trip_acts_the_same(name, tmp_path):
    algo, _ = _train(name)
    algo.learning = False
    algo.save(tmp_path / "a.npz")
    other = registry.make(name, tiny(name), scenario=SMALL, seed=9)
    other.load(tmp_path / "a.npz")
    other.learning = False
    assert run_episodes(SMALL, algo, 2, seed=3) == run_episodes(SMALL, other, 2, seed=3)


def test_lagrangian_actor_loss_is_the_scaled_form():
    algo = registry.make("td3-lag", OFF_POLICY_TINY, scenario=SMALL)
    algo.multiplier.value = 3.0
    loss = algo.lagrangian_actor_loss(torch.tensor([2.0, 4.0]), torch.tensor([1.0, 1.0]))
    assert float(loss) == pytest.approx(((-2 + 3) + (-4 + 3)) / 2 / 4)


def test_convergence_rule_by_hand():
    from baselines.common.learner import LearnerConfig, converged

    config = LearnerConfig(convergence_tolerance=0.03)

    def evaluations(ratios, violation=0.0):
        return [{"ratio": r, "violation": violation} for r in ratios]

    assert converged(evaluations([1.50, 1.53]), config)                      # 2 % apart
    assert not converged(evaluations([1.50, 1.65]), config)                  # 10 % apart
    assert not converged(evaluations([1.5, 1.5], violation=0.5), config)     # over budget too often
    assert not converged(evaluations([1.5]), config)                         # one evaluation only


@pytest.mark.parametrize("name", ["td3-lag", "sac-lag"])
def test_a_checkpoint_without_replay_deploys_the_same_policy_and_refuses_to_learn_on(name, tmp_path):
    trained, _ = _train(name)
    trained.save(tmp_path / "full.npz")
    trained.save(tmp_path / "slim.npz", replay=False)
    from apdt.checkpoint import load_arrays

    assert any(k.startswith("replay.") for k in load_arrays(tmp_path / "full.npz")[0])
    assert not any("replay." in k for k in load_arrays(tmp_path / "slim.npz")[0])
    deployed = registry.make(name, tiny(name), scenario=SMALL, seed=0)
    deployed.load(tmp_path / "slim.npz")
    trained.learning = deployed.learning = False
    assert run_episodes(SMALL, deployed, 2, seed=5) == run_episodes(SMALL, trained, 2, seed=5)
    deployed.learning = True
    with pytest.raises(RuntimeError, match="replay buffer is empty"):
        run_episodes(SMALL, deployed, 1, seed=5)


@pytest.mark.parametrize("name", ["td3-lag", "sac-lag"])
def test_holding_the_critics_out_of_the_actors_backward_changes_no_number(name, monkeypatch):
    """`critics_held` skips the critics' weight gradients in the actor's step; the same updates on the
    same batches without it (a no-op context) give every parameter bit for bit."""
    import contextlib

    from baselines.common.offpolicy import OffPolicyLearner

    def trained(hold: bool):
        if not hold:
            monkeypatch.setattr(OffPolicyLearner, "critics_held", lambda self: contextlib.nullcontext())
        algo = registry.make(name, OFF_POLICY_TINY, scenario=SMALL, seed=3)
        rng = np.random.default_rng(0)
        for _ in range(6):
            batch = {"obs": rng.standard_normal((16, algo.obs_dim)).astype(np.float32),
                     "action": rng.uniform(-1, 1, (16, 3)).astype(np.float32),
                     "reward": rng.standard_normal(16).astype(np.float32),
                     "cost": rng.standard_normal(16).astype(np.float32),
                     "next_obs": rng.standard_normal((16, algo.obs_dim)).astype(np.float32),
                     "done": np.zeros(16, np.float32)}
            algo.learn({k: torch.from_numpy(v) for k, v in batch.items()})
        monkeypatch.undo()
        return {f"{part}.{k}": v.detach().clone() for part, module in algo.module_parts().items()
                if isinstance(module, torch.nn.Module) for k, v in module.state_dict().items()}

    held, plain = trained(True), trained(False)
    assert held.keys() == plain.keys() and all(torch.equal(held[k], plain[k]) for k in held)
