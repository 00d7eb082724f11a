"""Per-episode metrics and run summaries with the fixed MLflow keys of docs/protocol.md §5.1."""

from __future__ import annotations

import numpy as np

EPISODE_KEYS = ("aoi", "energy_kj", "violation", "energy_excess_kj", "served_fraction",
                "lower_bound_aoi", "num_users_mean", "oldest_choice_fraction", "repeat_choice_fraction")
SUMMARY_KEYS = ("final_aoi", "final_violation_rate", "convergence_episode")
VIOLATION_RATE_OK = 0.10
"""The largest final violation rate that still counts as meeting the energy budget (claims, tuning)."""


def episode_metrics(mean_aoi: np.ndarray, energy_j: np.ndarray, served: np.ndarray,
                    num_users: np.ndarray, lower_bound_aoi: np.ndarray, budget_j: float,
                    target: np.ndarray, target_oldest: np.ndarray) -> list[dict[str, float]]:
    """Metrics of each env's episode from per-slot arrays of shape (num_envs, T).

    `served_fraction` counts served slots among the slots with at least one user present.
    Two keys say how a policy chooses whom to serve, the part of the action that the
    AoI depends on most (docs/model.md): `oldest_choice_fraction`, the share of occupied slots whose
    chosen user had the largest AoI present, and `repeat_choice_fraction`, the share of slots after a
    served slot that choose the user just served (whose AoI is then 1: a wasted slot).
    """
    total_j = energy_j.sum(axis=1)
    occupied = (num_users > 0).sum(axis=1)

    def share(hits: np.ndarray, slots: np.ndarray) -> np.ndarray:
        count = slots.sum(axis=1)
        return np.where(count > 0, (hits & slots).sum(axis=1) / np.maximum(count, 1), 0.0)

    served_fraction = np.where(occupied > 0, served.sum(axis=1) / np.maximum(occupied, 1), 0.0)
    served = served.astype(bool)
    after_served = np.zeros_like(served)
    after_served[:, 1:] = served[:, :-1]
    repeat = np.zeros_like(served)
    repeat[:, 1:] = (target[:, 1:] == target[:, :-1]) & (target[:, 1:] >= 0)
    rows = {
        "aoi": mean_aoi.mean(axis=1),
        "energy_kj": total_j / 1e3,
        "violation": (total_j > budget_j).astype(float),
        "energy_excess_kj": np.maximum(total_j - budget_j, 0.0) / 1e3,
        "served_fraction": served_fraction,
        "lower_bound_aoi": lower_bound_aoi.mean(axis=1),
        "num_users_mean": num_users.mean(axis=1),
        "oldest_choice_fraction": share(target_oldest.astype(bool), num_users > 0),
        "repeat_choice_fraction": share(repeat, after_served),
    }
    return [{k: float(v[i]) for k, v in rows.items()} for i in range(len(total_j))]


def final_window(num_episodes: int) -> int:
    """The last 10 % of a run's episodes (at least one)."""
    return max(1, int(round(0.1 * num_episodes)))


def final_aoi(aoi: np.ndarray) -> float:
    aoi = np.asarray(aoi, float)
    return float(aoi[-final_window(len(aoi)):].mean())


def final_violation_rate(violation: np.ndarray) -> float:
    violation = np.asarray(violation, float)
    return float(violation[-final_window(len(violation)):].mean())


def convergence_episode(aoi: np.ndarray, window: int = 10, tolerance: float = 0.05) -> int:
    """First episode index from which the trailing `window`-episode mean of `aoi` stays within
    `tolerance` of `final_aoi` (the index is where that window ends; windows shrink at the start)."""
    aoi = np.asarray(aoi, float)
    target = final_aoi(aoi)
    csum = np.concatenate([[0.0], np.cumsum(aoi)])
    ends = np.arange(1, len(aoi) + 1)
    starts = np.maximum(ends - window, 0)
    moving = (csum[ends] - csum[starts]) / (ends - starts)
    outside = np.nonzero(np.abs(moving - target) > tolerance * abs(target))[0]
    return 0 if len(outside) == 0 else int(outside[-1] + 1)


def run_summary(aoi: np.ndarray, violation: np.ndarray) -> dict[str, float]:
    return {"final_aoi": final_aoi(aoi), "final_violation_rate": final_violation_rate(violation),
            "convergence_episode": float(convergence_episode(aoi))}
