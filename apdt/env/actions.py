"""The linear action mapping of SPEC §3.2, both ways: [-1, 1]^3 <-> (distance, angle, user row)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from apdt.env.physics import DMAX


@njit(cache=True)
def decode_action(action, num_present, phys):
    """[-1, 1]^3 -> (distance m, angle rad, row of the selected user or -1); actions are clipped."""
    a1 = min(1.0, max(-1.0, action[0]))
    a2 = min(1.0, max(-1.0, action[1]))
    a3 = min(1.0, max(-1.0, action[2]))
    distance = phys[DMAX] * (a1 + 1.0) / 2.0
    angle = math.pi * (a2 + 1.0)
    if num_present == 0:
        return distance, angle, -1
    row = min(int(math.floor((a3 + 1.0) / 2.0 * num_present)), num_present - 1)
    return distance, angle, row


def encode_action(distance_m: np.ndarray, angle_rad: np.ndarray, row: np.ndarray,
                  num_present: np.ndarray, d_max_m: float) -> np.ndarray:
    """Inverse of `decode_action`; a user row is encoded at its bin centre 2(i + 1/2)/K - 1."""
    distance_m, angle_rad = np.asarray(distance_m, float), np.asarray(angle_rad, float)
    row, num_present = np.asarray(row, float), np.asarray(num_present, float)
    a1 = 2.0 * np.clip(distance_m / d_max_m, 0.0, 1.0) - 1.0
    a2 = np.mod(angle_rad, 2.0 * math.pi) / math.pi - 1.0
    a3 = np.where(num_present > 0, 2.0 * (row + 0.5) / np.maximum(num_present, 1.0) - 1.0, 0.0)
    return np.stack([a1, a2, a3], axis=-1)
