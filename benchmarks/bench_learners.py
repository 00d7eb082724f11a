"""Throughput of the learned safe-RL baselines, each beside a plain reference, measured in one run.

    python benchmarks/bench_learners.py [--seconds 5]

1. Gradient updates per second of TD3-Lag, SAC-Lag and IPO at their default sizes, against a plain
   reference TD3-Lag update written the textbook way (one optimizer and one backward pass per network,
   per-tensor Adam, a Python loop over the target parameters), one thread for both.
2. IPO's rollout: env-steps/s through the batched simulator with one batched policy call per slot,
   against a loop over gymnasium envs with one policy call per env.
3. TD3-Lag's update with the 5 seeds of a profile stacked into one batched model, against the real
   update: its math alone (an upper bound), and 5, 2 and 1 real learners' networks, optimizers and random
   streams stacked with each seed's loss kept apart, against the seeds' own updates, with how far apart
   their weights end: the gain the seed-batching lever could bring, and whether it keeps the numbers
   (benchmarks/README.md: for two seeds or more it does not, so it is not in the harness).
4. From the measured rates: the time of one pre-training and one online run at the budgets of
   `sweeps/paper.toml` (the whole profile: `benchmarks/estimate_profile.py`).
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from apdt import registry
from apdt.env import BatchedUavAoi, UavAoiEnv
from apdt.features import flatten
from apdt.rollout import rollout, run_episodes
from apdt.scenario import Scenario
from baselines.common.nets import DeterministicActor, TwinQ, mlp
from baselines.common.offpolicy import OffPolicyLearner
from sweeps.spec import load as load_sweep

TRAIN = tuple(Scenario.preset("binding", num_users=n) for n in (11, 13, 15))
TARGET = Scenario.preset("binding", density=20)


def rate(fn, seconds: float) -> float:
    """Calls per second of fn over about `seconds` (after a warm-up call)."""
    fn()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        fn()
        calls += 1
    return calls / (time.perf_counter() - start)


def warmed(name: str, seed: int = 0):
    """A learner after one learning episode in a training scenario: the replay buffer holds a
    batched episode (off-policy), or one PPO update has run (IPO)."""
    algo = registry.make(name, scenario=TRAIN[1], seed=seed)
    env = BatchedUavAoi(TRAIN[1], algo.config.num_envs, seed=0)
    rollout(env, algo)
    return algo, env


def update_rate(name: str, seconds: float) -> float:
    algo, env = warmed(name)
    if name == "ipo":  # time the PPO epochs over one stored batched episode, in gradient steps
        algo.finish_episode = lambda: None  # keep the rollout's slots instead of learning from them
        rollout(env, algo)
        del algo.finish_episode
        stored = list(algo.steps)
        c = algo.config
        steps = c.epochs * max(1, (c.num_envs * TRAIN[1].horizon) // c.minibatch_size)

        def one():
            algo.steps = list(stored)
            algo.finish_episode()
        return rate(one, seconds) * steps
    batch = {k: torch.from_numpy(v) for k, v in algo.buffer.sample(algo.config.batch_size, algo.rng).items()}
    return rate(lambda: algo.learn(batch), seconds)


def reference_td3_update(seconds: float) -> float:
    """TD3-Lag's update written plainly (three optimizers and backward passes, per-tensor Adam, a
    Python loop for the target networks), same sizes and thread count."""
    dim, hidden, batch = 2 + 3 * 40, 128, 128
    actor, q, qc = DeterministicActor(dim, 3, hidden), TwinQ(dim, 3, hidden), mlp(dim + 3, hidden, 1)
    actor_t, q_t, qc_t = copy.deepcopy(actor), copy.deepcopy(q), copy.deepcopy(qc)
    opts = [torch.optim.Adam(m.parameters(), lr=1e-3, foreach=False) for m in (actor, q, qc)]
    obs, act = torch.randn(batch, dim), torch.rand(batch, 3) * 2 - 1
    rew, cost, nxt = torch.randn(batch), torch.rand(batch), torch.randn(batch, dim)
    step = [0]

    def one():
        with torch.no_grad():
            na = (actor_t(nxt) + (0.2 * torch.randn(batch, 3)).clamp(-0.5, 0.5)).clamp(-1, 1)
            tr = rew + 0.9 * torch.min(*q_t(nxt, na))
            tc = cost + 0.9 * qc_t(torch.cat([nxt, na], 1)).squeeze(1)
        q1, q2 = q(obs, act)
        loss_q = F.mse_loss(q1, tr) + F.mse_loss(q2, tr)
        opts[1].zero_grad()
        loss_q.backward()
        opts[1].step()
        loss_c = F.mse_loss(qc(torch.cat([obs, act], 1)).squeeze(1), tc)
        opts[2].zero_grad()
        loss_c.backward()
        opts[2].step()
        step[0] += 1
        if step[0] % 2 == 0:
            pi = actor(obs)
            loss_a = (-q(obs, pi)[0] + qc(torch.cat([obs, pi], 1)).squeeze(1)).mean()
            opts[0].zero_grad()
            loss_a.backward()
            opts[0].step()
            for t, s in ((actor_t, actor), (q_t, q), (qc_t, qc)):
                for pt, ps in zip(t.parameters(), s.parameters(), strict=True):
                    pt.data = 0.995 * pt.data + 0.005 * ps.data
    return rate(one, seconds)


class StackedMLP(torch.nn.Module):
    """`seeds` independent MLPs as one: weights (S, in, out), inputs (S, B, in), one batched matrix
    product per layer (`torch.baddbmm`) for all the seeds."""

    def __init__(self, seeds: int, sizes: list[int]) -> None:
        super().__init__()
        pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
        self.weights = torch.nn.ParameterList(torch.nn.Parameter(torch.randn(seeds, a, b) / a**0.5)
                                              for a, b in pairs)
        self.biases = torch.nn.ParameterList(torch.nn.Parameter(torch.zeros(seeds, 1, b)) for _, b in pairs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b, x, w)
            x = torch.relu(x) if i < len(self.weights) - 1 else x
        return x


def stacked_td3_update(seeds: int, seconds: float) -> float:
    """Seed-updates per second of TD3-Lag's update math with `seeds` parameter sets stacked (twin
    reward critic and cost critic in one optimizer and one backward pass, the actor every second update,
    one fused call for the targets), at td3-lag's default sizes: what training the seeds of one
    (algorithm, density) side by side could gain. Not the numbers of separate runs to the bit: batched
    and single matrix products round differently on this CPU (benchmarks/README.md)."""
    dim, hidden, batch, s = 2 + 3 * 40, 128, 128, seeds
    actor, q1, q2, qc = (StackedMLP(s, [d, hidden, hidden, out])
                         for d, out in ((dim, 3), (dim + 3, 1), (dim + 3, 1), (dim + 3, 1)))
    targets = [copy.deepcopy(m) for m in (actor, q1, q2, qc)]
    critic_params = [*q1.parameters(), *q2.parameters(), *qc.parameters()]
    critic_opt = torch.optim.Adam(critic_params, lr=1e-3, foreach=True)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4, foreach=True)
    obs, act = torch.randn(s, batch, dim), torch.rand(s, batch, 3) * 2 - 1
    rew, cost, nxt = torch.randn(s, batch, 1), torch.rand(s, batch, 1), torch.randn(s, batch, dim)
    step = [0]
    online = [p for m in (actor, q1, q2, qc) for p in m.parameters()]
    target = [p for m in targets for p in m.parameters()]

    def one():
        at, q1t, q2t, qct = targets
        with torch.no_grad():
            na = (torch.tanh(at(nxt)) + (0.2 * torch.randn(s, batch, 3)).clamp(-0.5, 0.5)).clamp(-1, 1)
            x_next = torch.cat([nxt, na], 2)
            tr = rew + 0.9 * torch.min(q1t(x_next), q2t(x_next))
            tc = cost + 0.9 * qct(x_next)
        x = torch.cat([obs, act], 2)
        per_seed = (((q1(x) - tr) ** 2).mean((1, 2)) + ((q2(x) - tr) ** 2).mean((1, 2))
                    + ((qc(x) - tc) ** 2).mean((1, 2)))
        critic_opt.zero_grad()
        per_seed.sum().backward()  # seeds share no parameter: each gets its own loss's gradient
        critic_opt.step()
        step[0] += 1
        if step[0] % 2 == 0:
            xa = torch.cat([obs, torch.tanh(actor(obs))], 2)
            loss_a = (-q1(xa) + qc(xa)).mean((1, 2)).sum()
            actor_opt.zero_grad()
            loss_a.backward()
            actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(target, online, 0.005)
    return rate(one, seconds) * s


class _StackedLinear(torch.nn.Module):
    """The `nn.Linear` of several learners as one (S, out, in) weight, whose slices their own layers then
    read: a stacked step moves every learner's own weights."""

    def __init__(self, layers: list[torch.nn.Linear]) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.stack([layer.weight.detach() for layer in layers]))
        self.bias = torch.nn.Parameter(torch.stack([layer.bias.detach() for layer in layers]))
        for i, layer in enumerate(layers):
            layer.weight.data, layer.bias.data = self.weight.data[i], self.bias.data[i]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias.unsqueeze(1), x, self.weight.transpose(1, 2))


def _stacked(modules: list[torch.nn.Module]) -> torch.nn.Module:
    """One module of the same structure as each of `modules`, every `nn.Linear` stacked over them."""
    out = copy.deepcopy(modules[0])
    for name, layer in modules[0].named_modules():
        if isinstance(layer, torch.nn.Linear):
            parent, _, attr = name.rpartition(".")
            setattr(out.get_submodule(parent) if parent else out, attr,
                    _StackedLinear([m.get_submodule(name) for m in modules]))
    return out


def _stacked_adam(optimizers: list[torch.optim.Adam], stacked: list[torch.nn.Parameter]) -> torch.optim.Adam:
    """One Adam over the stacked parameters, with the learners' hyperparameters (their states are empty
    here: the learners have not stepped yet)."""
    group = optimizers[0].param_groups[0]
    return torch.optim.Adam(stacked, lr=group["lr"], betas=group["betas"], eps=group["eps"], foreach=True)


def stacked_learner_update(seeds: int, updates: int, block_size: int = 50) -> tuple[float, float]:
    """(stacked / seed-by-seed update rate, the median over interleaved blocks of `block_size` updates;
    the largest weight difference between the two sides at the end, 0.0 when bit for bit) of real
    TD3-Lag learners of seeds 0 .. seeds-1, each after one batched episode of its own (its buffer
    filled, no update yet: one episode is below the warm-up), fed the same batches and their own noise
    streams, once through each learner's own `learn` and once through one stacked step whose critic and
    actor losses stay one per seed (each seed's mean, its own multiplier: 0 here, since the multiplier
    moves once per episode), as a batched harness would have to run them."""
    fresh = [warmed("td3-lag", seed)[0] for seed in range(seeds)]
    batches = [[{k: torch.from_numpy(v) for k, v in a.buffer.sample(a.config.batch_size, a.rng).items()}
                for _ in range(updates)] for a in fresh]
    for algo in fresh:
        assert algo.updates == 0 and not algo.critic_opt.state  # the stacked Adam starts empty too
        algo.buffer = None  # sampled: no need to copy it twice
    alone, together = copy.deepcopy(fresh), copy.deepcopy(fresh)

    def seed_by_seed(k: int) -> None:
        for algo, own in zip(alone, batches, strict=True):
            algo.learn(own[k])
    names = ("actor", "actor_target", "q_reward", "q_cost", "q_reward_target", "q_cost_target")
    nets = {n: _stacked([getattr(a, n) for a in together]) for n in names}
    critic_opt = _stacked_adam([a.critic_opt for a in together],
                               [*nets["q_reward"].parameters(), *nets["q_cost"].parameters()])
    actor_opt = _stacked_adam([a.actor_opt for a in together], list(nets["actor"].parameters()))
    c, cost = together[0].config, OffPolicyLearner.cost_value  # the learners' own critics' forms

    def step(k: int) -> None:
        b = {key: torch.stack([own[k][key] for own in batches]) for key in batches[0][k]}
        obs, act, nxt = b["obs"], b["action"], b["next_obs"]
        with torch.no_grad():
            noise = torch.stack([torch.randn(act.shape[1:], generator=a.torch_rng) for a in together])
            noise = (noise * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_act = (nets["actor_target"](nxt) + noise).clamp(-1.0, 1.0)
            target_r = b["reward"] + c.gamma * torch.min(*nets["q_reward_target"](nxt, next_act))
            target_c = b["cost"] + c.gamma * cost(nets["q_cost_target"], nxt, next_act)
        q1, q2 = nets["q_reward"](obs, act)
        qc = cost(nets["q_cost"], obs, act)
        loss = torch.stack([F.mse_loss(q1[i], target_r[i]) + F.mse_loss(q2[i], target_r[i])
                            + F.mse_loss(qc[i], target_c[i]) for i in range(seeds)]).sum()
        critic_opt.zero_grad()
        loss.backward()
        critic_opt.step()
        if together[0].updates % c.policy_delay == 0:
            critics = [*nets["q_reward"].parameters(), *nets["q_cost"].parameters()]
            for p in critics:
                p.requires_grad_(False)
            pi = nets["actor"](obs)
            q_r, q_c = nets["q_reward"](obs, pi)[0], cost(nets["q_cost"], obs, pi)
            lams = [float(a.multiplier.value) for a in together]
            actor_loss = torch.stack([((-q_r[i] + lam * q_c[i]) / (1.0 + lam)).mean()
                                      for i, lam in enumerate(lams)]).sum()
            actor_opt.zero_grad()
            actor_loss.backward()
            for p in critics:
                p.requires_grad_(True)
            actor_opt.step()
            with torch.no_grad():
                for target, source in (("actor_target", "actor"), ("q_reward_target", "q_reward"),
                                       ("q_cost_target", "q_cost")):
                    torch._foreach_lerp_(list(nets[target].parameters()), list(nets[source].parameters()),
                                         c.tau)
        for a in together:
            a.updates += 1
    if updates < 2 * block_size:
        raise ValueError(f"updates={updates}: at least two blocks of {block_size} (the first warms up)")
    ratios = []
    for i, block in enumerate(range(0, updates, block_size)):  # the sides interleaved, in turn first
        seconds = {}
        for run in ((seed_by_seed, step) if i % 2 == 0 else (step, seed_by_seed)):
            start = time.perf_counter()
            for k in range(block, min(block + block_size, updates)):
                run(k)
            seconds[run] = time.perf_counter() - start
        ratios.append(seconds[seed_by_seed] / seconds[step])
    with torch.no_grad():
        apart = max(float((p - q).abs().max()) for a, t in zip(alone, together, strict=True) for n in names
                    for p, q in zip(getattr(a, n).parameters(), getattr(t, n).parameters(), strict=True))
    return float(np.median(ratios[1:])), apart  # the first block warms both sides up


def checkpoint_seconds(marked: bool, pretrained: int = 192_000, added: int = 18_000) -> tuple[float, int]:
    """(seconds, bytes) of one online checkpoint of TD3-Lag at the paper's sizes (a pre-trained buffer of
    1 920 episodes x 100 slots, then 180 online episodes), with the buffer marked at the start of the
    online phase (only the added transitions saved) or not (all of them)."""
    algo = registry.make("td3-lag", scenario=TARGET, seed=0)
    buf, rng = algo.buffer, np.random.default_rng(0)

    def add(n: int) -> None:
        for start in range(0, n, 10_000):
            k = min(10_000, n - start)
            obs = rng.random((k, buf.obs.shape[1]), dtype=np.float32)
            buf.add(obs, np.zeros((k, buf.action.shape[1])), np.zeros(k), np.zeros(k), obs, np.zeros(k))
    add(pretrained)
    if marked:
        algo.begin_online()
    add(added)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "checkpoint.npz"
        start = time.perf_counter()
        algo.save(path)
        return time.perf_counter() - start, path.stat().st_size


def ipo_rollout_rates(seconds: float) -> tuple[float, float]:
    algo = registry.make("ipo", scenario=TARGET, seed=0)
    algo.learning = False
    n = algo.config.num_envs
    batched = BatchedUavAoi(TARGET, n, seed=0)
    singles = [UavAoiEnv(TARGET, seed=i) for i in range(n)]

    def batched_episode():
        obs = batched.reset()
        for _ in range(TARGET.horizon):
            obs = batched.step(algo.act(obs))[0]

    def looped_episode():
        obs = [env.reset()[0] for env in singles]
        for _ in range(TARGET.horizon):
            for i, env in enumerate(singles):
                one = {k: v[None] for k, v in obs[i].items()}
                with torch.no_grad():
                    x = torch.from_numpy(flatten(one, TARGET))
                    action = algo.pi.distribution(x).mean.clamp(-1, 1).numpy()[0]
                obs[i] = env.step(action)[0]
    steps = n * TARGET.horizon
    return rate(batched_episode, seconds) * steps, rate(looped_episode, seconds) * steps


def episode_seconds(name: str, online: bool, seconds: float) -> float:
    """Wall time of one learning episode: a pre-training round (num_envs episodes) per episode, or one
    online episode (one env, learning after every slot as in deployment)."""
    algo, _ = warmed(name)
    algo.learning = True
    if online:
        episodes = [0]

        def one():
            run_episodes(TARGET, algo, 1, seed=episodes[0])
            episodes[0] += 1
        return 1.0 / rate(one, seconds)
    env = BatchedUavAoi(TRAIN[0], algo.config.num_envs, seed=1)
    return 1.0 / (rate(lambda: rollout(env, algo), seconds) * algo.config.num_envs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measuring time per row")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("gradient updates per second (default sizes, one thread)")
    updates = {name: update_rate(name, args.seconds) for name in ("td3-lag", "sac-lag", "ipo")}
    reference = reference_td3_update(args.seconds)
    for name, value in updates.items():
        print(f"  {name:<9}{value:>10,.0f} /s")
    print(f"  {'plain TD3-Lag reference':<24}{reference:>8,.0f} /s   td3-lag / reference = "
          f"{updates['td3-lag'] / reference:.2f}x")
    stacked = stacked_td3_update(5, args.seconds)
    print(f"  {'TD3-Lag, 5 seeds stacked':<24}{stacked:>8,.0f} seed-updates/s   stacked / td3-lag = "
          f"{stacked / updates['td3-lag']:.2f}x (its math alone: an upper bound)")
    for seeds in (5, 2, 1):
        gain, apart = stacked_learner_update(seeds, 500)
        same = "the same weights bit for bit" if apart == 0.0 else f"weights up to {apart:.1e} apart"
        print(f"  the real learners, {seeds} stacked, losses per seed: stacked / seed by seed = {gain:.2f}x, "
              f"{same} after 500 updates")
    (whole, whole_bytes), (added, added_bytes) = checkpoint_seconds(False), checkpoint_seconds(True)
    print(f"TD3-Lag online checkpoint at the paper's sizes: whole buffer {whole:.2f} s "
          f"({whole_bytes >> 20} MB), only the transitions added online {added:.2f} s "
          f"({added_bytes >> 20} MB): gain {whole / added:.1f}x")
    batched, looped = ipo_rollout_rates(args.seconds)
    print(f"IPO rollout: batched {batched:,.0f} env-steps/s, gymnasium loop {looped:,.0f} env-steps/s, "
          f"ratio {batched / looped:.1f}x")
    paper = load_sweep("paper")
    print(f"\nat the paper profile's budgets ({paper.online_episodes} online episodes per run, "
          f"{len(paper.densities)} densities x {len(paper.seeds)} seeds):")
    total = 0.0
    for name in ("td3-lag", "sac-lag", "ipo"):
        algo = registry.make(name, scenario=TRAIN[0])
        pre = episode_seconds(name, False, args.seconds) * algo.config.pretrain_episodes
        run = episode_seconds(name, True, args.seconds) * paper.online_episodes
        runs = run * len(paper.densities) * len(paper.seeds) + pre * len(paper.seeds)
        total += runs
        print(f"  {name:<9} pre-training {pre / 60:6.1f} min, one online run {run / 60:6.1f} min, "
              f"all its runs {runs / 3600:5.2f} h on one core")
    print(f"  the three together: {total / 3600:.2f} core-hours = {total / 7200:.2f} h on 2 cores")


if __name__ == "__main__":
    main()
