"""Scenario: every physical constant of one experiment, validated before any work starts.

Field names are part of the public contract (docs/protocol.md §3.1); sweeps, MLflow params and the report
read them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from apdt.checkpoint import config_hash

#: Al-Hourani et al. (2014) environment sets: (a, b, eta_LoS dB, eta_NLoS dB).
ALHOURANI_ENVIRONMENTS: dict[str, tuple[float, float, float, float]] = {
    "alhourani_suburban": (4.88, 0.43, 0.1, 21.0),
    "alhourani_urban": (9.61, 0.16, 1.0, 20.0),
    "alhourani_dense_urban": (12.08, 0.11, 1.6, 23.0),
    "alhourani_highrise": (27.23, 0.08, 2.3, 34.0),
}
CHANNELS: tuple[str, ...] = (*ALHOURANI_ENVIRONMENTS, "los")
MOBILITIES: tuple[str, ...] = ("gauss_markov", "static")


@dataclass(frozen=True)
class Scenario:
    """One UAV/AoI system model (docs/protocol.md §3, docs/model.md). Units are in the field names."""

    horizon: int = 100
    """T: slots per episode."""
    slot_s: float = 5.0
    """delta: slot length in seconds."""
    half_width_m: float = 250.0
    """The area is |x|, |y| <= half_width_m, centred on the origin."""
    altitude_m: float = 60.0
    """H: UAV flight altitude."""
    uav_start_m: tuple[float, float] = (100.0, 100.0)
    """q(1): UAV start position."""
    d_max_m: float = 90.0
    """Largest flight distance in one slot."""
    v_max_mps: float = 20.0
    """UAV speed; [decided] 20 m/s, the value of the power model's source."""
    p_fly_w: float = 110.0
    """P_f: propulsion power while flying."""
    p_hover_w: float = 80.0
    """P_h: power while hovering."""
    energy_budget_j: float = 90_000.0
    """E_max: the long-term (per-episode) energy budget, a CMDP constraint."""
    packet_bits: float = 30e6
    """N_u: bits one user uploads when served."""
    p_user_w: float = 0.5
    """P_u: user transmit power."""
    bandwidth_hz: float = 1e6
    """B: channel bandwidth."""
    noise_dbw: float = -140.0
    """sigma^2: total noise power in dBW ([decided] total, not per Hz)."""
    channel: str = "alhourani_urban"
    """Channel model: an Al-Hourani environment set (mean path loss) or 'los' (free space beta0/d^2)."""
    carrier_hz: float = 2e9
    """f_c for the Al-Hourani free-space term."""
    los_beta0_db: float = -50.0
    """beta0: reference gain at 1 m of the 'los' channel."""
    mobility: str = "gauss_markov"
    """'gauss_markov' or 'static' (users never move; for tests)."""
    gm_alpha_speed: float = 0.99
    """Gauss-Markov memory of the speed."""
    gm_alpha_heading: float = 0.95
    """Gauss-Markov memory of the heading."""
    mean_speed_mps: float = 2.0
    """Gauss-Markov mean speed."""
    sigma_speed_mps: float = 0.1
    """Gauss-Markov speed noise."""
    sigma_heading_rad: float = 0.2
    """Gauss-Markov heading noise."""
    arrival_spread_rad: float = math.pi / 3
    """Arrivals' mean heading is the inward normal of their border side +- this (uniform)."""
    num_users: int | None = None
    """Fixed population size (users reflect at the border); exclusive with density."""
    density: float | None = 20.0
    """rho: target mean number of present users of a dynamic population; exclusive with num_users."""
    max_users: int = 40
    """K_max: observation width and zero-padding width; arrivals beyond it are dropped."""
    extras: dict[str, Any] = field(default_factory=dict, compare=False, hash=False, repr=False)
    """Free-form provenance (never read by the simulator)."""

    def __post_init__(self) -> None:
        self.validate()

    # ------------------------------------------------------------------ validation
    def validate(self) -> None:
        """Raise ValueError naming the field and the rule it breaks."""

        def bad(name: str, rule: str) -> None:
            raise ValueError(f"scenario.{name}={getattr(self, name)!r}: {rule}")

        if not isinstance(self.horizon, int) or self.horizon < 1:
            bad("horizon", "must be an integer >= 1")
        for name in ("slot_s", "half_width_m", "altitude_m", "d_max_m", "v_max_mps", "p_fly_w",
                     "p_hover_w", "energy_budget_j", "packet_bits", "p_user_w", "bandwidth_hz",
                     "carrier_hz"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                bad(name, "must be a finite number > 0")
        for name in ("noise_dbw", "los_beta0_db"):
            if not math.isfinite(getattr(self, name)):
                bad(name, "must be finite")
        if self.d_max_m / self.v_max_mps >= self.slot_s:
            bad("d_max_m", f"flight time d_max_m/v_max_mps must be < slot_s={self.slot_s}")
        if len(self.uav_start_m) != 2 or any(abs(c) > self.half_width_m for c in self.uav_start_m):
            bad("uav_start_m", "must be (x, y) inside the area |x|,|y| <= half_width_m")
        if self.channel not in CHANNELS:
            bad("channel", f"must be one of {', '.join(CHANNELS)}")
        if self.mobility not in MOBILITIES:
            bad("mobility", f"must be one of {', '.join(MOBILITIES)}")
        for name in ("gm_alpha_speed", "gm_alpha_heading"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                bad(name, "must be in [0, 1]")
        for name in ("mean_speed_mps", "sigma_speed_mps", "sigma_heading_rad"):
            if getattr(self, name) < 0:
                bad(name, "must be >= 0")
        if not 0.0 <= self.arrival_spread_rad < math.pi / 2:
            bad("arrival_spread_rad", "must be in [0, pi/2) so that arrivals head inward")
        if not isinstance(self.max_users, int) or self.max_users < 1:
            bad("max_users", "must be an integer >= 1")
        if (self.num_users is None) == (self.density is None):
            bad("num_users", "exactly one of num_users / density must be set")
        if self.num_users is not None and (not isinstance(self.num_users, int)
                                           or not 1 <= self.num_users <= self.max_users):
            bad("num_users", f"must be an integer in [1, max_users={self.max_users}]")
        if self.density is not None and (not math.isfinite(self.density) or not 0 < self.density
                                         <= self.max_users):
            bad("density", f"must be in (0, max_users={self.max_users}]")

    # ------------------------------------------------------------------ derived quantities
    @property
    def dynamic(self) -> bool:
        """True when users arrive and depart (a density is set)."""
        return self.density is not None

    @property
    def noise_w(self) -> float:
        return 10.0 ** (self.noise_dbw / 10.0)

    @property
    def slot_energy_range_j(self) -> tuple[float, float]:
        """Cheapest (hover all slot) and dearest (fly d_max) slot energy."""
        flight = self.d_max_m / self.v_max_mps
        return (self.p_hover_w * self.slot_s,
                self.p_fly_w * flight + self.p_hover_w * (self.slot_s - flight))

    def replace(self, **overrides: Any) -> Scenario:
        """A copy with overrides; num_users and density switch the population kind (docs/protocol.md §3.1)."""
        unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"scenario.{unknown[0]}: unknown field")
        if overrides.get("num_users") is not None and overrides.get("density") is not None:
            raise ValueError("scenario.num_users: exactly one of num_users / density must be set")
        if overrides.get("num_users") is not None:
            overrides.setdefault("density", None)
        elif overrides.get("density") is not None:
            overrides.setdefault("num_users", None)
        if "uav_start_m" in overrides:
            overrides["uav_start_m"] = tuple(float(c) for c in overrides["uav_start_m"])
        return dataclasses.replace(self, **overrides)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> Scenario:
        """One of PRESETS with overrides applied."""
        if name not in PRESETS:
            raise ValueError(f"preset={name!r}: unknown, choose one of {', '.join(PRESETS)}")
        return cls().replace(**PRESETS[name]).replace(**overrides)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data.pop("extras")
        data["uav_start_m"] = list(self.uav_start_m)
        return data

    def config_hash(self) -> str:
        """Content hash of the physics (stable across runs and machines)."""
        return config_hash(self.to_dict())


POPULATION_FIELDS = ("num_users", "density", "max_users")
"""The fields a sweep or `simulate` varies within one preset."""


def preset_of(scenario: Scenario) -> str | None:
    """The preset whose physics `scenario` has (its population aside), None if it has none's: what a saved
    model was trained under, so that deploying it elsewhere can say so."""
    physics = {k: v for k, v in scenario.to_dict().items() if k not in POPULATION_FIELDS}
    for name in PRESETS:
        other = Scenario.preset(name).to_dict()
        if physics == {k: v for k, v in other.items() if k not in POPULATION_FIELDS}:
            return name
    return None


def binding_budget_j(horizon: int = 100, slot_s: float = 5.0, p_fly_w: float = 110.0,
                     p_hover_w: float = 80.0, d_max_m: float = 90.0, v_max_mps: float = 20.0) -> float:
    """T [P_h delta + (P_f - P_h) d_max / (2 v_max)]: on average at most half the maximum flight."""
    return horizon * (p_hover_w * slot_s + 0.5 * (p_fly_w - p_hover_w) * d_max_m / v_max_mps)


#: Field overrides of each preset over the dataclass defaults (the paper's Table, docs/protocol.md §3.1).
#: `contested` comes from scripts/calibrate_contested.py; its output is in docs/model.md.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {},
    "binding": {"energy_budget_j": binding_budget_j()},
    "contested": {"energy_budget_j": binding_budget_j(), "packet_bits": 90e6},
}
