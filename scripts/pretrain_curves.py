"""Pre-train DT or APDT on a sweep's datasets with a held-out share and print the curves a budget is chosen
from: the training and held-out action MSE every `--eval-every` steps, the held-out error per action
component (distance, heading, user), and the step where the held-out loss comes within 2 % of its plateau.

    python scripts/pretrain_curves.py --datasets R/datasets --match contested-mix --algorithm dt \\
        --set lr=3e-4 --set pretrain_steps=3000 --set warmup_steps=200 --set lr_decay=cosine

`--match` picks the training datasets by a part of their file name (one per training scenario, as a sweep
collects them); `--set field=value` sets a config field of the algorithm (as a sweep file's
`[config.<algorithm>]`). Nothing is written; the numbers are the same for the same seed on one machine.
"""

from __future__ import annotations

import argparse
import ast
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from apdt import registry  # noqa: E402
from apdt.datasets import Dataset  # noqa: E402
from apdt.registry import PretrainSetup  # noqa: E402
from reports.pretraining import steps_to_plateau  # noqa: E402

COMPONENTS = ("distance", "heading", "user")


def component_errors(algo, probe) -> list[float]:
    """The held-out MSE of each action component over the real slots."""
    batch, prompt, _ = probe
    algo.model.eval()
    with torch.no_grad():
        predicted = algo.model(batch, prompt).actions
    real = ~batch.padding
    return [float(((predicted[..., k] - batch.actions[..., k]) ** 2)[real].mean()) for k in range(3)]


def settings(items: list[str]) -> dict[str, Any]:
    """`--set field=value` items as config overrides: true / false as in a sweep file, else the value as a
    Python literal, else as a string."""
    config: dict[str, Any] = {}
    for item in items:
        field, _, value = item.partition("=")
        if value in ("true", "false"):
            config[field] = value == "true"
            continue
        try:
            config[field] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            config[field] = value
    return config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datasets", required=True, help="a results folder's datasets/ directory")
    parser.add_argument("--match", default="", help="a part of the training datasets' file names")
    parser.add_argument("--algorithm", default="dt", help="dt, apdt or one of their variants")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--holdout", type=float, default=0.1)
    parser.add_argument("--eval-every", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    files = sorted(p for p in Path(args.datasets).glob("*.npz") if args.match in p.name)
    if not files:
        parser.error(f"--datasets {args.datasets} --match {args.match!r}: no dataset file")
    config = {"holdout": args.holdout, "eval_every": args.eval_every, **settings(args.set)}
    paths = {p.stem: p for p in files}
    data = {name: Dataset.load(p) for name, p in paths.items()}
    target = next(iter(data.values())).scenario()
    algo = registry.make(args.algorithm, config, scenario=target, seed=args.seed)
    scenarios = tuple(d.scenario() for d in data.values())
    episodes = ", ".join(f"{name} {d.num_episodes}" for name, d in data.items())
    print(f"{args.algorithm} {config} on {episodes} episodes; seed {args.seed}")
    start = time.perf_counter()
    algo.pretrain(PretrainSetup(scenarios, seed=args.seed, datasets=paths, log=lambda _: None))
    seconds = time.perf_counter() - start
    curves = algo.pretrain_curves()
    train, held = (np.array(curves[k]) for k in ("pretrain_curve_train", "pretrain_curve_heldout"))
    print(f"{'step':>7} {'train':>9} {'held-out':>9}")
    print(f"{0:>7} {'':>9} {held[0, 1]:>9.5f}")  # the untrained model
    for (step, t), (_, h) in zip(train, held[1:], strict=True):
        print(f"{int(step):>7} {t:>9.5f} {h:>9.5f}")
    first, reached = steps_to_plateau(held)
    split = {n: (d, None) for n, d in data.items()}
    from apdt.decision import holdout_split

    for name, d in data.items():
        split[name] = holdout_split(d, args.holdout, algo.holdout_rng(name))
    probe = algo.heldout_probe({n: h for n, (_, h) in split.items()},
                               {n: d.scenario() for n, d in data.items()})
    errors = component_errors(algo, probe)
    print(f"held-out within 2 % of its plateau at step {first} of {int(held[-1, 0])}"
          f" ({'reached' if reached else 'NOT reached'}); held-out MSE per component: "
          + ", ".join(f"{c} {e:.4f}" for c, e in zip(COMPONENTS, errors, strict=True))
          + f"; {seconds:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
