"""Channel, rate and energy of one slot (the paper's system model, docs/model.md), as compiled scalar
functions.

The simulator kernels and model-based heuristics call the same functions, so there is one formula
for each quantity. Scenario constants travel as one float vector (`physics_vector`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from apdt.scenario import ALHOURANI_ENVIRONMENTS, Scenario

SPEED_OF_LIGHT = 299_792_458.0

# Indices into the physics vector.
HALF, ALT, DMAX, VMAX, SLOT, PFLY, PHOV, PACKET, PUSER, BW, NOISE = range(11)
CH_KIND, CH_A, CH_B, CH_ELOS, CH_ENLOS, FC, BETA0 = range(11, 18)
GM_AS, GM_AH, GM_MEAN, GM_SS, GM_SH, SPREAD = range(18, 24)
N_PHYS = 24
LOS, ALHOURANI = 0.0, 1.0


def physics_vector(scenario: Scenario) -> np.ndarray:
    """Scenario constants in the order of the index names above."""
    if scenario.channel == "los":
        kind, a, b, e_los, e_nlos = LOS, 0.0, 0.0, 0.0, 0.0
    else:
        kind = ALHOURANI
        a, b, e_los, e_nlos = ALHOURANI_ENVIRONMENTS[scenario.channel]
    s = scenario
    return np.array([
        s.half_width_m, s.altitude_m, s.d_max_m, s.v_max_mps, s.slot_s, s.p_fly_w, s.p_hover_w,
        s.packet_bits, s.p_user_w, s.bandwidth_hz, s.noise_w,
        kind, a, b, e_los, e_nlos, s.carrier_hz, 10.0 ** (s.los_beta0_db / 10.0),
        s.gm_alpha_speed, s.gm_alpha_heading, s.mean_speed_mps, s.sigma_speed_mps,
        s.sigma_heading_rad, s.arrival_spread_rad,
    ], dtype=np.float64)


@njit(cache=True)
def channel_gain(horizontal_m: float, phys: np.ndarray) -> float:
    """Mean channel power gain between a user and the UAV at altitude phys[ALT]."""
    height = phys[ALT]
    dist2 = horizontal_m * horizontal_m + height * height
    if phys[CH_KIND] == LOS:
        return phys[BETA0] / dist2
    elevation_deg = math.degrees(math.atan2(height, horizontal_m))
    a, b = phys[CH_A], phys[CH_B]
    p_los = 1.0 / (1.0 + a * math.exp(-b * (elevation_deg - a)))
    fspl_db = 20.0 * math.log10(4.0 * math.pi * phys[FC] * math.sqrt(dist2) / SPEED_OF_LIGHT)
    loss_db = fspl_db + p_los * phys[CH_ELOS] + (1.0 - p_los) * phys[CH_ENLOS]
    return 10.0 ** (-loss_db / 10.0)


@njit(cache=True)
def achievable_rate(horizontal_m: float, phys: np.ndarray) -> float:
    """R_u = B log2(1 + h P_u / sigma^2) in bit/s."""
    snr = channel_gain(horizontal_m, phys) * phys[PUSER] / phys[NOISE]
    return phys[BW] * math.log2(1.0 + snr)


@njit(cache=True)
def flight_time(distance_m: float, phys: np.ndarray) -> float:
    return distance_m / phys[VMAX]


@njit(cache=True)
def slot_energy(distance_m: float, phys: np.ndarray) -> float:
    """E(t) = P_f delta_f + P_h delta_h."""
    flight = flight_time(distance_m, phys)
    return phys[PFLY] * flight + phys[PHOV] * (phys[SLOT] - flight)


@njit(cache=True)
def serves(horizontal_m: float, distance_m: float, phys: np.ndarray) -> bool:
    """Whether a user at this horizontal range is served after flying distance_m (N_u/delta_h <= R_u)."""
    hover = phys[SLOT] - flight_time(distance_m, phys)
    return phys[PACKET] / hover <= achievable_rate(horizontal_m, phys)
