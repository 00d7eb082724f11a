"""An algorithm of your own, in a file of its own: hover and serve the present user closest to the UAV.
`examples/nearest.toml` registers it under `[plugins]` and runs it beside two built-in rules
(docs/extending.md walks through both files)."""

from __future__ import annotations

import numpy as np

from apdt.env.actions import encode_action
from apdt.registry import Algorithm, NoConfig, Observation


class HoverNearest(Algorithm):
    """Never fly, serve the present user closest to the UAV."""

    name = "hover-nearest"
    config_cls = NoConfig

    def act(self, obs: Observation) -> np.ndarray:
        gap = np.linalg.norm(obs["users"][..., :2] - obs["uav"][:, None, :], axis=-1)
        row = np.where(obs["mask"], gap, np.inf).argmin(axis=1)
        zeros = np.zeros(len(row))
        return encode_action(zeros, zeros, row, obs["mask"].sum(axis=1), self.scenario.d_max_m)
