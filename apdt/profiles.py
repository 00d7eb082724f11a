"""Experiment budgets of the three profiles (SPEC §5). One place, read by the CLI, sweeps and benchmarks.

The paper gives the dataset size (100 000 steps per training scenario), the densities (15-25) and
nothing else; the online length and the seed count are the suite's choices.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Profile:
    name: str
    expert_steps: int
    """Slots of expert data per training scenario."""
    online_episodes: int
    """Online episodes per (algorithm, density, seed) run."""
    densities: tuple[float, ...]
    """Target densities rho of the sweep."""
    seeds: int
    """Seeds per (algorithm, density)."""
    pretrain_episodes: int | None
    """Cap on each learner's pre-training episodes (None: the algorithm's default)."""


PROFILES: dict[str, Profile] = {
    "smoke": Profile("smoke", expert_steps=1_000, online_episodes=4, densities=(20.0,), seeds=1,
                     pretrain_episodes=16),
    "quick": Profile("quick", expert_steps=20_000, online_episodes=60, densities=(15.0, 20.0, 25.0),
                     seeds=2, pretrain_episodes=480),
    "paper": Profile("paper", expert_steps=100_000, online_episodes=200,
                     densities=(15.0, 17.0, 19.0, 21.0, 23.0, 25.0), seeds=5, pretrain_episodes=None),
}
