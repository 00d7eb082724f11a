"""Torch modules, optimizers and RNG as plain arrays and JSON values, for pickle-free checkpoints."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


def module_arrays(prefix: str, module: torch.nn.Module) -> dict[str, np.ndarray]:
    return {f"{prefix}.{k}": v.detach().cpu().numpy().copy() for k, v in module.state_dict().items()}


def load_module(prefix: str, module: torch.nn.Module, arrays: dict[str, np.ndarray]) -> None:
    start = len(prefix) + 1
    state = {k[start:]: torch.from_numpy(np.array(v)) for k, v in arrays.items()
             if k.startswith(prefix + ".")}
    module.load_state_dict(state)


def optimizer_state(prefix: str, optimizer: torch.optim.Optimizer
                    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Tensors of the optimizer state as arrays; its param groups and other values as JSON."""
    state = optimizer.state_dict()
    arrays, scalars = {}, {}
    for pid, entries in state["state"].items():
        for name, value in entries.items():
            if torch.is_tensor(value):
                arrays[f"{prefix}.{pid}.{name}"] = value.detach().cpu().numpy().copy()
            else:
                scalars[f"{pid}.{name}"] = value
    return arrays, {"param_groups": state["param_groups"], "scalars": scalars}


def load_optimizer(prefix: str, optimizer: torch.optim.Optimizer, arrays: dict[str, np.ndarray],
                   values: dict[str, Any]) -> None:
    entries: dict[int, dict[str, Any]] = {}
    start = len(prefix) + 1
    for key, value in arrays.items():
        if key.startswith(prefix + "."):
            pid, name = key[start:].split(".", 1)
            entries.setdefault(int(pid), {})[name] = torch.from_numpy(np.array(value))
    for key, value in values["scalars"].items():
        pid, name = key.split(".", 1)
        entries.setdefault(int(pid), {})[name] = value
    optimizer.load_state_dict({"state": entries, "param_groups": values["param_groups"]})


def generator_state(generator: torch.Generator) -> np.ndarray:
    return generator.get_state().numpy().copy()


def load_generator_state(generator: torch.Generator, state: np.ndarray) -> None:
    generator.set_state(torch.from_numpy(np.array(state, dtype=np.uint8)))


Part = torch.nn.Module | torch.optim.Optimizer


def parts_state(parts: dict[str, Part], generator: torch.Generator
                ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Named modules and optimizers and the torch generator as arrays (`torch_rng` and one prefix per
    part), and the optimizers' JSON values by name: what an agent's checkpoint holds of torch."""
    arrays: dict[str, np.ndarray] = {"torch_rng": generator_state(generator)}
    optimizers: dict[str, Any] = {}
    for name, part in parts.items():
        if isinstance(part, torch.optim.Optimizer):
            opt_arrays, optimizers[name] = optimizer_state(name, part)
            arrays.update(opt_arrays)
        else:
            arrays.update(module_arrays(name, part))
    return arrays, optimizers


def load_parts_state(parts: dict[str, Part], generator: torch.Generator, arrays: dict[str, np.ndarray],
                     optimizers: dict[str, Any]) -> None:
    """Inverse of `parts_state`."""
    for name, part in parts.items():
        if isinstance(part, torch.optim.Optimizer):
            load_optimizer(name, part, arrays, optimizers[name])
        else:
            load_module(name, part, arrays)
    load_generator_state(generator, arrays["torch_rng"])
