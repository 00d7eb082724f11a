"""Which row a pointer head's argmax picks on its own training data (docs/sequence_models.md).

The pointer's action MSE constrains only the weighted mean of the rows' bin centres, so its weights can
stay spread out, and `argmax` then acts on their mode. This script reads a pre-trained pointer model
teacher-forced on windows of the expert datasets (every slot predicted from the recorded past) and prints,
per dataset, how often the expert chose the lowest-AoI user (the one just served) and the oldest, and how
often the model's argmax row is each of them or the expert's own row.

Usage: python scripts/pointer_modes.py --model RESULTS/models/apdt-pointer-KEY.npz --datasets RESULTS/datasets
       [--preset binding] [--seed 0] [--retrain]
--retrain pre-trains a fresh model with the given model's config and seed on --datasets first (about
80 s on one core at the `quick` budget), to read other data with the same settings.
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
from apdt.registry import PretrainSetup

WINDOWS = 512
"""Windows drawn per dataset (each predicts every one of its slots)."""


def expert_datasets(folder: Path, preset: str, seed: int) -> dict[str, Path]:
    found = {p.name.split(f"-s{seed}-")[0].split("-")[-1]: p
             for p in sorted(folder.glob(f"{preset}-u*-s{seed}-*.npz"))}
    if not found:
        print(f"--datasets: no {preset}-u*-s{seed}-*.npz in {folder} (apdt collect or a sweep makes them)",
              file=sys.stderr)
        raise SystemExit(2)
    return found


def load_model(path: Path, scenario, retrain_on: dict[str, Path] | None):
    meta = json.loads(manifest_path(path).read_text())["meta"]
    if meta["config"].get("user_head") != "pointer":
        print(f"--model: {path} is not a pointer-head model (user_head={meta['config'].get('user_head')!r})",
              file=sys.stderr)
        raise SystemExit(2)
    algo = registry.make(f"{meta['algorithm']}-pointer", meta["config"], scenario=scenario, seed=meta["seed"])
    if retrain_on is None:
        algo.load(path)
        return algo
    scenarios = tuple(Dataset.load(p).scenario() for p in retrain_on.values())
    with tempfile.TemporaryDirectory() as tmp:
        algo.pretrain(PretrainSetup(scenarios, seed=meta["seed"], datasets=retrain_on,
                                    checkpoint=Path(tmp) / "partial.npz", log=lambda line: None))
    return algo


def shares(algo, data: Dataset) -> dict[str, float]:
    """Teacher-forced shares over the real slots after the first of each window, where users are present."""
    window, prompt = algo.sample_batch(data, data.scenario(), WINDOWS)
    with torch.no_grad():
        picked = algo.model(window, prompt).row_logp.argmax(-1)                  # (B, W)
    count = window.mask.sum(-1)
    expert = torch.from_numpy(user_row(window.actions[..., 2].double().numpy(), count.numpy()))
    aoi = window.users[..., 2]
    youngest = aoi.masked_fill(~window.mask, float("inf")).min(-1).values
    oldest = aoi.masked_fill(~window.mask, float("-inf")).max(-1).values
    real = ~window.padding & (count > 0)

    def aoi_of(rows: torch.Tensor) -> torch.Tensor:
        return aoi.gather(-1, rows.clamp(min=0)[..., None])[..., 0]

    def share(hit: torch.Tensor) -> float:
        return float(hit[real].float().mean())

    return {"expert just served": share(aoi_of(expert) == youngest),
            "expert oldest": share(aoi_of(expert) == oldest),
            "argmax just served": share(aoi_of(picked) == youngest),
            "argmax oldest": share(aoi_of(picked) == oldest),
            "argmax = expert": share(picked == expert)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--datasets", type=Path, required=True)
    parser.add_argument("--preset", default="binding")
    parser.add_argument("--seed", type=int, default=0, help="the datasets' seed")
    parser.add_argument("--retrain", action="store_true")
    args = parser.parse_args()
    if not args.model.exists():
        print(f"--model: {args.model} does not exist", file=sys.stderr)
        raise SystemExit(2)
    paths = expert_datasets(args.datasets, args.preset, args.seed)
    data = {name: Dataset.load(p) for name, p in paths.items()}
    algo = load_model(args.model, list(data.values())[-1].scenario(), paths if args.retrain else None)
    rows = {name: shares(algo, d) for name, d in data.items()}
    columns = list(next(iter(rows.values())))
    print(f"{args.model.name} on {args.datasets} ({'retrained there' if args.retrain else 'as saved'})")
    print("| dataset | " + " | ".join(columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(f"{r[c]:.0%}" for c in columns) + " |")


if __name__ == "__main__":
    main()
