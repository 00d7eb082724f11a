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


class _Faulty(RandomPolicy):
    """`random` that counts its episodes in this attempt and asks `fault` what to report."""

    config_cls = FaultConfig

    def __init__(self, config: FaultConfig, scenario, seed: int) -> None:
        super().__init__(config, scenario, seed)
        self.episodes = 0
        self.learning = True  # stands in for a learner, whose episodes the harness plays one at a time

    def end_episode(self) -> dict[str, float]:
        self.episodes += 1
        return self.fault(self.episodes - 1)

    def fault(self, episode: int) -> dict[str, float]:
        return {}


class CrashOnce(_Faulty):
    """The first attempt raises at the end of episode `crash_at` (and leaves the marker file)."""

    name = "crash-once"

    def fault(self, episode: int) -> dict[str, float]:
        marker = Path(self.config.marker)
        if episode == self.config.crash_at and self.config.marker and not marker.exists():
            marker.write_text("crashed once")
            raise RuntimeError("injected crash")
        return {}


class NanLoss(_Faulty):
    """Its second episode reports a NaN loss."""

    name = "nan-loss"

    def fault(self, episode: int) -> dict[str, float]:
        return {"loss": float("nan") if episode == 1 else 0.5}


class Slow(RandomPolicy):
    """`random` that takes `sleep_s` per episode (played one at a time, as a learner's)."""

    name = "slow"
    config_cls = FaultConfig
    learning = True

    def end_episode(self) -> dict[str, float]:
        time.sleep(self.config.sleep_s)
        return {}
