"""Which row a pointer head's argmax picks on its own training data (docs/sequence_models.md).

The pointer's action MSE constrains only the weighted mean of the rows' bin centres, so its weights can
stay spread out, and `argmax` then acts on their mode. This script reads a pre-trained pointer model
teacher-forced on windows of the expert datasets (every slot predicted from the recorded past) and prints,
per dataset, how often the expert chose the lowest-AoI user (the one just served) and the oldest, how often
the model's argmax row is each of them or the expert's own row, and that row's mean weight. "The oldest"
is any user of the largest AoI; slots where every present user has the same AoI (an episode's first) are
left out.

Usage: python scripts/pointer_modes.py --model RESULTS/models/apdt-pointer-KEY.npz --datasets RESULTS/datasets
       [--preset P] [--seed 0] [--retrain [--save PATH]]
--preset defaults to the model's own (its manifest); one dataset per user count must match.
--retrain pre-trains a fresh model with the given model's config and seed on --datasets first, through the
sweeps' own path (apdt.pretrained, in a throwaway folder; about 80 s on one core at the `quick` budget),
to read other data with the same settings; --save keeps it, to deploy with `apdt simulate --model PATH`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch

from apdt import registry
from apdt.checkpoint import manifest_path
from apdt.datasets import Dataset
from apdt.env.actions import user_row
from apdt.experts import dataset_digests
from apdt.pretrained import ModelSpec, pretrained_model

WINDOWS = 512
"""Windows drawn per dataset (each predicts every one of its slots)."""


def fail(message: str) -> None:
    print(message, file=sys.stderr)
    raise SystemExit(2)


def expert_datasets(folder: Path, preset: str, seed: int) -> dict[str, Path]:
    """Users -> the one dataset of `preset` and `seed` for that many users, in order of users."""
    found: dict[int, list[Path]] = {}
    for p in folder.glob(f"{preset}-u*-s{seed}-*.npz"):
        found.setdefault(int(p.name.split(f"-s{seed}-")[0].split("-u")[-1]), []).append(p)
    if not found:
        fail(f"--datasets: no {preset}-u*-s{seed}-*.npz in {folder} (apdt collect or a sweep makes them)")
    several = {users: sorted(p.name for p in paths) for users, paths in found.items() if len(paths) > 1}
    if several:
        fail(f"--datasets: more than one dataset per user count in {folder}: {several}")
    return {f"u{users}": found[users][0] for users in sorted(found)}


def model_meta(path: Path) -> dict:
    if not manifest_path(path).exists():
        fail(f"--model: {path} has no manifest {manifest_path(path).name} (not a saved model)")
    return json.loads(manifest_path(path).read_text())["meta"]


def load_model(path: Path, data: dict[str, Dataset], retrain_on: dict[str, Path] | None):
    """The model at `path`, or (with `retrain_on`, the files `data` was loaded from) one pre-trained anew
    on them with its config and seed; set up for the scenario of the most users in `data`."""
    scenario = list(data.values())[-1].scenario()
    meta = model_meta(path)
    if meta["config"].get("user_head") != "pointer":
        fail(f"--model: {path} is not a pointer-head model (user_head={meta['config'].get('user_head')!r})")
    name = f"{meta['algorithm']}-pointer"
    algo = registry.make(name, meta["config"], scenario=scenario, seed=meta["seed"])
    with tempfile.TemporaryDirectory() as tmp:
        if retrain_on is not None:  # pre-trained as a sweep pre-trains it, in a throwaway results folder
            spec = ModelSpec(name, meta["config"], meta["seed"],
                             tuple(d.scenario() for d in data.values()),
                             dataset_digests(retrain_on))
            path, _ = pretrained_model(spec, Path(tmp), scenario, datasets=retrain_on, log=lambda line: None)
        algo.load(path)
    return algo


def shares(algo, data: Dataset) -> dict[str, float]:
    """Teacher-forced shares over the real (not padding) slots whose present users differ in AoI."""
    window, prompt = algo.sample_batch(data, data.scenario(), WINDOWS)
    with torch.no_grad():
        logp = algo.model(window, prompt).row_logp                               # (B, W, K_max)
    picked = logp.argmax(-1)                                                     # (B, W)
    count = window.mask.sum(-1)
    expert = torch.from_numpy(user_row(window.actions[..., 2].double().numpy(), count.numpy()))
    aoi = window.users[..., 2]
    youngest = aoi.masked_fill(~window.mask, float("inf")).min(-1).values
    oldest = aoi.masked_fill(~window.mask, float("-inf")).max(-1).values
    real = ~window.padding & (count > 0) & (oldest > youngest)

    def aoi_of(rows: torch.Tensor) -> torch.Tensor:
        return aoi.gather(-1, rows.clamp(min=0)[..., None])[..., 0]

    def share(hit: torch.Tensor) -> float:
        return float(hit[real].float().mean())

    return {"expert just served": share(aoi_of(expert) == youngest),
            "expert oldest": share(aoi_of(expert) == oldest),
            "argmax just served": share(aoi_of(picked) == youngest),
            "argmax oldest": share(aoi_of(picked) == oldest),
            "argmax = expert": share(picked == expert),
            "top row's weight": float(logp.exp().max(-1).values[real].mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--datasets", type=Path, required=True)
    parser.add_argument("--preset", help="default: the model's own")
    parser.add_argument("--seed", type=int, default=0, help="the datasets' seed")
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument("--save", type=Path, help="with --retrain: save the retrained model here")
    args = parser.parse_args()
    if not args.model.exists():
        fail(f"--model: {args.model} does not exist")
    paths = expert_datasets(args.datasets, args.preset or model_meta(args.model)["preset"], args.seed)
    data = {name: Dataset.load(p) for name, p in paths.items()}
    if args.save and not args.retrain:
        fail("--save: only with --retrain (the model as saved is already a file)")
    algo = load_model(args.model, data, paths if args.retrain else None)
    if args.save:
        algo.save(args.save)
    rows = {name: shares(algo, d) for name, d in data.items()}
    columns = list(next(iter(rows.values())))
    print(f"{args.model.name} on {args.datasets} ({'retrained there' if args.retrain else 'as saved'})")
    print("| dataset | " + " | ".join(columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(f"{r[c]:.0%}" for c in columns) + " |")


if __name__ == "__main__":
    main()
