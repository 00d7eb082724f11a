"""DT and APDT: pre-training tokens/s and achieved FLOP/s beside a dense matmul peak measured in the same
run, and the per-slot inference latency at deployment, with APDT's prompt embedded once per episode
against at every slot (the gain of that lever, measured in the same run).

    python benchmarks/bench_sequence.py [--seconds 5]

FLOPs are counted for the transformer only (2 x multiply-adds of its weights and attention, x 3 for the
backward pass), not the embeddings or the pooling, so the fraction of peak is a lower bound.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from apdt import registry
from apdt.datasets import collect
from apdt.env import BatchedUavAoi
from apdt.scenario import Scenario

TARGET = Scenario.preset("binding", density=20)


def matmul_peak(size: int, seconds: float) -> float:
    a, b = torch.randn(size, size), torch.randn(size, size)
    a @ b
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        a @ b
        calls += 1
    return 2 * size**3 * calls / (time.perf_counter() - start)


def datasets(root: Path) -> dict[str, Path]:
    paths = {}
    for n in (11, 13, 15):
        scenario = Scenario.preset("binding", num_users=n)
        data = collect(registry.make("hover-oldest", scenario=scenario), scenario, 2000, seed=0, num_envs=10)
        paths[f"u{n}"] = root / f"u{n}.npz"
        data.save(paths[f"u{n}"])
    return paths


def training_rate(name: str, paths: dict[str, Path], seconds: float) -> tuple[float, float, int]:
    """(tokens/s, FLOP/s, tokens per step) of offline pre-training steps at the default sizes."""
    algo = registry.make(name, scenario=TARGET, seed=0)
    from apdt.datasets import Dataset
    data = {k: Dataset.load(p) for k, p in paths.items()}
    scen = {k: d.scenario() for k, d in data.items()}

    def step():
        algo.gradient_step(*algo.training_batch(data, scen), groups=len(data))
    step()
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        calls += 1
    elapsed = time.perf_counter() - start
    seq = algo.transformer_config.max_tokens
    tokens = seq * algo.config.batch_size * len(data)
    flops = 3 * algo.model.transformer.flops_per_token(seq) * tokens
    return tokens * calls / elapsed, flops * calls / elapsed, seq


def latency_ms(name: str, paths: dict[str, Path], slots: int = 200, prompt_every_slot: bool = False
               ) -> float:
    """Median milliseconds of one `act` (one env, full context). `prompt_every_slot` embeds APDT's
    prompt again at every slot, as before the lever that embeds it once per episode (same outputs)."""
    algo = registry.make(name, {"pretrain_steps": 1}, scenario=TARGET, seed=0)
    from apdt.registry import PretrainSetup
    algo.pretrain(PretrainSetup((), seed=0, datasets=paths, log=lambda _: None))
    env = BatchedUavAoi(TARGET, 1, seed=0)
    obs = env.reset()
    algo.begin_episode(obs)
    times = []
    for t in range(slots):
        if t % TARGET.horizon == 0:
            obs = env.reset()
            algo.begin_episode(obs)
        start = time.perf_counter()
        if prompt_every_slot and algo.prompt_tokens is not None:
            with torch.no_grad():
                algo.prompt_tokens = algo.model.prompt_tokens(algo.prompt_batch())
        action = algo.act(obs)
        times.append(time.perf_counter() - start)
        obs, reward, cost, _, _ = env.step(action)
        algo.to_go[:, 0] -= reward
        algo.to_go[:, 1] -= cost
        algo.slot = (algo.slot + 1) % TARGET.horizon
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        paths = datasets(Path(tmp))
        peak = matmul_peak(1024, args.seconds)
        print(f"dense matmul peak (1024 x 1024, one thread): {peak / 1e9:.1f} GFLOP/s")
        print(f"{'model':<6}{'tokens/seq':>12}{'tokens/s':>12}{'GFLOP/s':>10}{'of peak':>9}{'act ms':>9}")
        for name in ("dt", "apdt"):
            tokens_s, flops_s, seq = training_rate(name, paths, args.seconds)
            print(f"{name:<6}{seq:>12}{tokens_s:>12,.0f}{flops_s / 1e9:>10.2f}{flops_s / peak:>9.1%}"
                  f"{latency_ms(name, paths):>9.2f}")
        once, every = latency_ms("apdt", paths), latency_ms("apdt", paths, prompt_every_slot=True)
        print(f"apdt act: the episode's prompt embedded once {once:.2f} ms, at every slot {every:.2f} ms: "
              f"gain {every / once:.2f}x (the same actions: tests/test_sequence_models.py)")


if __name__ == "__main__":
    main()
