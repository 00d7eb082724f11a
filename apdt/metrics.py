"""Per-episode metrics and run summaries with the fixed MLflow keys of docs/protocol.md §5.1."""

from __future__ import annotations

import numpy as np
from scipy.stats import t as student_t

EPISODE_KEYS = ("aoi", "energy_kj", "violation", "energy_excess_kj", "served_fraction",
                "oldest_first_aoi", "lower_bound_aoi", "num_users_mean", "oldest_choice_fraction",
                "repeat_choice_fraction")
SUMMARY_KEYS = ("final_aoi", "final_violation_rate", "improved", "improvement", "improvement_low",
                "improvement_high", "convergence_episode", "eval_aoi", "eval_violation_rate",
                "eval_energy_kj")
VIOLATION_RATE_OK = 0.10
"""The largest final violation rate that still counts as meeting the energy budget (claims, tuning)."""


def episode_metrics(mean_aoi: np.ndarray, energy_j: np.ndarray, served: np.ndarray,
                    num_users: np.ndarray, oldest_first_aoi: np.ndarray, budget_j: float,
                    target: np.ndarray, target_oldest: np.ndarray, lower_bound_aoi: np.ndarray
                    ) -> list[dict[str, float]]:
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
        "oldest_first_aoi": oldest_first_aoi.mean(axis=1),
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


SETTLE_Z = 4.0
"""Width of the noise band of `convergence_episode`, in standard errors (measured: with 4, i.i.d. noise
around a constant settles within the first 10 % of a 200-episode run in 298 of 300 draws)."""
IMPROVE_LEVEL = 1e-4
"""One-sided level of `improved`: the early-minus-final gap must exceed the Student-t quantile of this
tail (the noise is estimated from the run, with about 2 (N - 1) / 3 degrees of freedom over N
episodes), so that the 630 stationary runs of two paper sweeps give no false positive in all
likelihood (docs/protocol.md §5.3)."""
MIN_IMPROVEMENT = 0.02
"""... and be at least this fraction of the final level (a gap too small to matter, or a run whose
episodes do not vary at all, is not learning)."""


def episode_noise(values: np.ndarray) -> float:
    """The per-episode noise of a run, from itself: the root mean square of successive differences over
    sqrt 2 (von Neumann). A step or a slow trend barely moves it; heavy tails widen it, as they should."""
    steps = np.diff(np.asarray(values, float))
    return float(np.sqrt(np.mean(steps ** 2) / 2.0)) if len(steps) else 0.0


def improvement(values: np.ndarray) -> dict[str, float]:
    """Whether a run learns: its first 10 % of episodes against its last 10 %, on `aoi / oldest_first_aoi`.
    `improvement` = early mean / final mean - 1 (> 0: the run ended better than it began), with a 95 %
    normal interval from the run's own noise; `improved` = 1 when the gap is more standard errors than the
    one-sided t quantile of IMPROVE_LEVEL and at least MIN_IMPROVEMENT of the final level (ending worse
    is never learning)."""
    values = np.asarray(values, float)
    n = final_window(len(values))
    early, final = float(values[:n].mean()), float(values[-n:].mean())
    se = episode_noise(values) * np.sqrt(2.0 / n)
    scale = max(abs(final), 1e-12)
    gap = early - final
    bar = float(student_t.isf(IMPROVE_LEVEL, max(2.0 * (len(values) - 1) / 3.0, 1.0)))
    improved = gap > bar * se and gap >= MIN_IMPROVEMENT * scale and len(values) >= 2 * n
    return {"improved": float(improved), "improvement": float(gap / scale),
            "improvement_low": float((gap - 1.96 * se) / scale),
            "improvement_high": float((gap + 1.96 * se) / scale)}


def convergence_episode(values: np.ndarray, window: int = 10, tolerance: float = 0.05,
                        z: float = SETTLE_Z, one_sided: bool = False) -> int:
    """First episode index from which the trailing `window`-episode mean of `values` stays within a
    band around their final mean (the last 10 % of episodes); the index is where that window ends, and
    windows are shorter in the first episodes. The band is the larger of `tolerance` of the final mean
    and `z` standard errors of the difference between a window's mean and the final mean, with the
    per-episode noise estimated from successive differences (their median absolute deviation, as a
    normal std, over sqrt 2: a slow trend or a sudden improvement barely moves it). `one_sided`: only a
    window above the band (worse, for AoI) is unsettled; being better than the final level is not.

    `run_summary` reads it on `aoi / oldest_first_aoi` of improving runs only: every method meets the
    same users at a seed, and the ratio removes most of the population's episode-to-episode variation."""
    values = np.asarray(values, float)
    tail = values[-final_window(len(values)):]
    target = float(tail.mean())
    steps = np.diff(values)
    mad = float(np.median(np.abs(steps - np.median(steps)))) if len(steps) else 0.0
    spread = 1.4826 * mad / np.sqrt(2.0)
    csum = np.concatenate([[0.0], np.cumsum(values)])
    ends = np.arange(1, len(values) + 1)
    lengths = ends - np.maximum(ends - window, 0)
    moving = (csum[ends] - csum[ends - lengths]) / lengths
    band = np.maximum(tolerance * abs(target), z * spread * np.sqrt(1.0 / lengths + 1.0 / len(tail)))
    gap = moving - target if one_sided else np.abs(moving - target)
    outside = np.nonzero(gap > band)[0]
    return 0 if len(outside) == 0 else int(outside[-1] + 1)


def run_summary(aoi: np.ndarray, violation: np.ndarray, oldest_first_aoi: np.ndarray) -> dict[str, float]:
    """Summaries of a run's online episodes. Learning and convergence are read on AoI over the episode's
    oldest-first reference (the same reference for every method); a run that does not improve has
    nothing to converge from (`convergence_episode` 0)."""
    ratio = np.asarray(aoi, float) / np.maximum(np.asarray(oldest_first_aoi, float), 1e-9)
    learnt = improvement(ratio)
    settled = convergence_episode(ratio, one_sided=True) if learnt["improved"] else 0
    return {"final_aoi": final_aoi(aoi), "final_violation_rate": final_violation_rate(violation),
            **learnt, "convergence_episode": float(settled)}


def evaluation_summary(rows: list[dict[str, float]]) -> dict[str, float]:
    """The evaluation episodes' means (learning off, deterministic actions, their own users)."""
    if not rows:
        return {}
    return {"eval_aoi": float(np.mean([r["aoi"] for r in rows])),
            "eval_violation_rate": float(np.mean([r["violation"] for r in rows])),
            "eval_energy_kj": float(np.mean([r["energy_kj"] for r in rows]))}
