"""What an APDT-family model reads of the users, teacher-forced on windows of its own training data: the
attention pooling's weights (how far from uniform, and how much on the user the expert chose) and the
action errors, by the UAV's distance from the area's centre (the pooling's query is the UAV position);
for DT, which has no pooling, its action errors alone.

    python scripts/pooling_diagnostic.py --model R/models/apdt-KEY.npz --dataset R/datasets/NAME.npz

R: a results folder, e.g. that of `apdt sweep scripts/apdt_check.toml` (docs/sequence_models.md).

A model whose pooled state weighs every user alike carries the users' mean (x, y, AoI) and nothing that
names a row, which the scalar user head needs to choose a user (docs/sequence_models.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from apdt import registry
from apdt.checkpoint import read_meta
from apdt.datasets import Dataset
from apdt.env.actions import user_row

RADII = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5)
"""Bins of |q| / 250 m (the area's half-width is 1 in these units)."""


def entropy_share(weights: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Each row's entropy over log K: 1 for uniform weights over the K present users, 0 for one user."""
    logs = np.log(np.clip(weights, 1e-12, 1.0))
    return -(np.where(weights > 0, weights * logs, 0.0)).sum(1) / np.log(present)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="a pre-trained APDT-family model (.npz)")
    parser.add_argument("--dataset", type=Path, required=True, help="one of the datasets it learnt from")
    parser.add_argument("--windows", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=12345, help="of the windows drawn")
    args = parser.parse_args()
    torch.set_num_threads(1)
    meta = read_meta(args.model)
    data = Dataset.load(args.dataset)
    scenario = data.scenario()
    agent = registry.make(meta["algorithm"], meta["config"], scenario=scenario, seed=0)
    agent.load(args.model)
    agent.model.eval()
    agent.rng = np.random.default_rng(args.seed)
    window, prompt = agent.sample_batch(data, scenario, args.windows)
    with torch.no_grad():
        out = agent.model(window, prompt)
    mask = window.mask[:, -1].numpy()                    # the slot decided: the window's last
    present = mask.sum(1)
    keep = present > 1
    radius = np.linalg.norm(window.uav[:, -1].numpy(), axis=1)[keep]
    predicted, expert = out.actions[:, -1].numpy()[keep], window.actions[:, -1].numpy()[keep]
    present = present[keep]
    pooled = out.pooling is not None  # DT's flat state has none: its errors alone, beside APDT's
    weights = out.pooling[:, -1].numpy()[keep] if pooled else np.full(mask.shape, np.nan)[keep]
    chosen = np.array([user_row(a, n) for a, n in zip(expert[:, 2], present, strict=True)])
    if out.row_logp is not None:  # the pointer head names its row; the scalar head's a3 decodes to one
        picked = out.row_logp[:, -1].argmax(-1).numpy()[keep]
    else:
        picked = np.array([user_row(a, n) for a, n in zip(predicted[:, 2], present, strict=True)])
    squared = (predicted - expert) ** 2
    share = entropy_share(weights, present)
    on_chosen = weights[np.arange(len(chosen)), chosen]
    encoder = meta["config"].get("state_encoder", "flat")  # DT's config has no such field
    print(f"{meta['algorithm']} ({meta['config']['user_head']} user head, {encoder} state), {keep.sum()} "
          f"windows with 2 or more users of {args.dataset.name}")
    print(f"{'|q| / 250 m':<12}{'windows':>8}{'SE dist':>9}{'SE head':>9}{'SE user':>9}{'row right':>10}"
          f"{'chance':>8}{'entropy/logK':>13}{'w on chosen':>12}")
    rows = [(lo, hi, (radius >= lo) & (radius < hi)) for lo, hi in zip(RADII[:-1], RADII[1:], strict=True)]
    for lo, hi, s in [*rows, (None, None, np.ones(len(radius), bool))]:
        if s.sum() < 10:
            continue
        name = "all" if lo is None else f"{lo:.2f}-{hi:.2f}"
        print(f"{name:<12}{s.sum():>8}" + "".join(f"{v:9.4f}" for v in squared[s].mean(0))
              + f"{(picked[s] == chosen[s]).mean():10.2f}{(1 / present[s]).mean():8.3f}"
              + (f"{share[s].mean():13.3f}{on_chosen[s].mean():12.3f}" if pooled else f"{'-':>13}{'-':>12}"))


if __name__ == "__main__":
    main()
