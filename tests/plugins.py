"""Fault-injecting algorithms for the harness tests, registered through a sweep file's [plugins]."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from baselines.heuristics import RandomPolicy


@dataclass(frozen=True)
class FaultConfig:
    marker: str = ""
    """A file: the first attempt crashes (and creates it); attempts that find it run normally."""
    crash_at: int = 3
    """Online episode (counted from 0 in this attempt) that crashes."""
    sleep_s: float = 0.0
    """Seconds per episode, so a sweep lasts long enough to be interrupted."""


class CrashOnce(RandomPolicy):
    """`random`, except that the first attempt raises at the end of episode `crash_at`."""

    name = "crash-once"
    config_cls = FaultConfig

    def __init__(self, config: FaultConfig, scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.episodes = 0

    def end_episode(self) -> dict[str, float]:
        self.episodes += 1
        marker = Path(self.config.marker)
        if self.episodes == self.config.crash_at + 1 and self.config.marker and not marker.exists():
            marker.write_text("crashed once")
            raise RuntimeError("injected crash")
        return {}


class NanLoss(RandomPolicy):
    """`random` whose second episode reports a NaN loss."""

    name = "nan-loss"
    config_cls = FaultConfig

    def __init__(self, config: FaultConfig, scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.episodes = 0

    def end_episode(self) -> dict[str, float]:
        self.episodes += 1
        return {"loss": float("nan") if self.episodes == 2 else 0.5}


class Slow(RandomPolicy):
    """`random` that takes `sleep_s` per episode."""

    name = "slow"
    config_cls = FaultConfig

    def end_episode(self) -> dict[str, float]:
        time.sleep(self.config.sleep_s)
        return {}
