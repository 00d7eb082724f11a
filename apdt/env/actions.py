"""The linear action mapping, both ways: [-1, 1]^3 <-> (distance, angle, user row) (docs/protocol.md §2).

This is the one home of the a3 <-> row mapping: the env decodes with `user_row`, the datasets snap a
noisy a3 to its row's bin centre with `user_row` then `row_centre`, and the sequence models' pointer
head averages `row_centre` over the rows.
"""

from __future__ import annotations

import math

import numpy as np
from numba import float64, int64, njit, vectorize

from apdt.env.physics import DMAX


@vectorize([int64(float64, int64)], cache=True)
def user_row(a3, num_present):
    """Row i = min(floor((a3 + 1)/2 K), K - 1) of the K present users that a3 selects (a3 clipped to
    [-1, 1]); -1 with nobody present. A numpy ufunc, also callable from numba code."""
    if num_present <= 0:
        return -1
    a3 = min(1.0, max(-1.0, a3))
    return min(int(math.floor((a3 + 1.0) / 2.0 * num_present)), num_present - 1)


def row_centre(row, num_present):
    """a3 at the centre of row i's bin, 2(i + 1/2)/K - 1: the value that selects it with the most margin.
    Plain arithmetic, so it takes numbers, numpy arrays or torch tensors (K > 0)."""
    return 2.0 * (row + 0.5) / num_present - 1.0


@njit(cache=True)
def decode_action(action, num_present, phys):
    """[-1, 1]^3 -> (distance m, angle rad, row of the selected user or -1); actions are clipped."""
    a1 = min(1.0, max(-1.0, action[0]))
    a2 = min(1.0, max(-1.0, action[1]))
    distance = phys[DMAX] * (a1 + 1.0) / 2.0
    angle = math.pi * (a2 + 1.0)
    return distance, angle, user_row(action[2], num_present)


def encode_action(distance_m: np.ndarray, angle_rad: np.ndarray, row: np.ndarray,
                  num_present: np.ndarray, d_max_m: float) -> np.ndarray:
    """Inverse of `decode_action`; a user row is encoded at its bin centre (a3 = 0 with nobody present)."""
    distance_m, angle_rad = np.asarray(distance_m, float), np.asarray(angle_rad, float)
    row, num_present = np.asarray(row, float), np.asarray(num_present, float)
    a1 = 2.0 * np.clip(distance_m / d_max_m, 0.0, 1.0) - 1.0
    a2 = np.mod(angle_rad, 2.0 * math.pi) / math.pi - 1.0
    a3 = np.where(num_present > 0, row_centre(row, np.maximum(num_present, 1.0)), 0.0)
    return np.stack([a1, a2, a3], axis=-1)


def snap_user_component(a3: np.ndarray, num_present: np.ndarray) -> np.ndarray:
    """a3 moved to the centre of the row it selects (unchanged with nobody present): what a dataset
    stores, so that the label says which user was chosen and not the noise around it."""
    num_present = np.asarray(num_present, np.int64)
    rows = user_row(np.asarray(a3, np.float64), num_present)
    return np.where(num_present > 0, row_centre(rows, np.maximum(num_present, 1)), a3)
