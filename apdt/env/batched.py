"""BatchedUavAoi: many independent episodes of the UAV/AoI CMDP stepped as arrays
(docs/protocol.md §3.2, §3.6)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from apdt.env.actions import decode_action
from apdt.env.physics import HALF, PACKET, SLOT, achievable_rate, flight_time, physics_vector, slot_energy
from apdt.env.population import PopulationBuffers, carry_aoi, generate
from apdt.scenario import Scenario

INFO_KEYS = ("cost", "energy_j", "energy_used_j", "energy_left_j", "flight_s", "hover_s", "target",
             "target_oldest", "served", "rate_bps", "required_bps", "mean_aoi", "num_users", "arrivals",
             "departures", "dropped_arrivals", "oldest_first_aoi", "lower_bound_aoi")


@njit(cache=True)
def _step(t, actions, phys, uav, aoi, pos, count, uid, prev_row, out_f, out_i, users_next, mask_next):
    """One slot for every env; updates uav and aoi in place, writes per-env results and the next
    observation's users and mask (so the step reads the population buffers once).

    out_f columns: reward, energy, flight, hover, rate, required, mean_aoi
    out_i columns: target id, served, num_users, target was the oldest present user
    """
    half = phys[HALF]
    carried = np.empty(aoi.shape[1])
    for e in range(actions.shape[0]):
        n = count[e, t]
        distance, angle, row = decode_action(actions[e], n, phys)
        qx = min(half, max(-half, uav[e, 0] + distance * math.cos(angle)))
        qy = min(half, max(-half, uav[e, 1] + distance * math.sin(angle)))
        uav[e, 0], uav[e, 1] = qx, qy
        flight = flight_time(distance, phys)
        hover = phys[SLOT] - flight
        required = phys[PACKET] / hover
        rate, served, target, oldest = 0.0, False, -1, False
        if row >= 0:
            target = uid[e, t, row]
            oldest = True
            for k in range(n):
                if aoi[e, k] > aoi[e, row]:
                    oldest = False
            rate = achievable_rate(math.hypot(pos[e, t, row, 0] - qx, pos[e, t, row, 1] - qy), phys)
            served = required <= rate
        total = 0.0
        for k in range(n):
            aoi[e, k] = 1.0 if (served and k == row) else aoi[e, k] + 1.0
            total += aoi[e, k]
        mean_aoi = total / n if n > 0 else 0.0
        out_f[e, 0] = -mean_aoi
        out_f[e, 1] = slot_energy(distance, phys)
        out_f[e, 2] = flight
        out_f[e, 3] = hover
        out_f[e, 4] = rate
        out_f[e, 5] = required
        out_f[e, 6] = mean_aoi
        out_i[e, 0] = target
        out_i[e, 1] = served
        out_i[e, 2] = n
        out_i[e, 3] = oldest
        carry_aoi(aoi[e], count[e, t + 1], prev_row[e, t + 1], carried)
        n_next = count[e, t + 1]
        for k in range(aoi.shape[1]):
            aoi[e, k] = carried[k]
            users_next[e, k, 0] = pos[e, t + 1, k, 0]
            users_next[e, k, 1] = pos[e, t + 1, k, 1]
            users_next[e, k, 2] = carried[k]
            mask_next[e, k] = k < n_next


class BatchedUavAoi:
    """`num_envs` independent episodes; reset number r gives env i the seed `seed + r*num_envs + i`.

    So with one env, successive resets use seed, seed+1, ... exactly as `UavAoiEnv` does.
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1, seed: int = 0) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: must be an integer >= 1")
        self.scenario = scenario
        self.num_envs = num_envs
        self.seed = int(seed)
        self.phys = physics_vector(scenario)
        self.population = PopulationBuffers.allocate(num_envs, scenario.horizon, scenario.max_users)
        self.uav = np.zeros((num_envs, 2))
        self.aoi = np.zeros((num_envs, scenario.max_users))
        self.energy_used = np.zeros(num_envs)
        self.episode_seeds = np.zeros(num_envs, np.int64)
        self.t = 0
        self._resets = 0
        self._out_f = np.zeros((num_envs, 7))
        self._out_i = np.zeros((num_envs, 4), np.int64)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start a new episode in every env; `seed` restarts the seed sequence from that value."""
        if seed is not None:
            self.seed, self._resets = int(seed), 0
        first = self.seed + self._resets * self.num_envs
        self._resets += 1
        self.episode_seeds = np.arange(first, first + self.num_envs, dtype=np.int64)
        generate(self.scenario, self.episode_seeds, self.population)
        self.t = 0
        self.uav[:] = self.scenario.uav_start_m
        self.aoi[:] = 0.0
        present = np.arange(self.scenario.max_users) < self.population.count[:, :1]
        self.aoi[present] = 1.0
        self.energy_used[:] = 0.0
        return self.observation()

    def observation(self) -> dict[str, np.ndarray]:
        """Raw physical units: UAV (m), users (x m, y m, AoI) in arrival order, mask of present rows."""
        pop, t = self.population, self.t
        users = np.concatenate([pop.pos[:, t], self.aoi[:, :, None]], axis=2)
        mask = np.arange(self.scenario.max_users) < pop.count[:, t, None]
        return {"uav": self.uav.copy(), "users": users, "mask": mask}

    def step(self, actions: np.ndarray):
        """Advance every env one slot: (obs, reward, cost, truncated, info), arrays over envs."""
        if self.t >= self.scenario.horizon:
            raise RuntimeError("episode is over (truncated); call reset()")
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape != (self.num_envs, 3):
            raise ValueError(f"actions: expected shape ({self.num_envs}, 3), got {actions.shape}")
        if not np.all(np.isfinite(actions)):
            raise ValueError("actions: must be finite")
        pop, t = self.population, self.t
        users = np.empty((self.num_envs, self.scenario.max_users, 3))
        mask = np.empty((self.num_envs, self.scenario.max_users), bool)
        _step(t, actions, self.phys, self.uav, self.aoi, pop.pos, pop.count, pop.uid,
              pop.prev_row, self._out_f, self._out_i, users, mask)
        f, i = self._out_f, self._out_i
        energy = f[:, 1].copy()
        self.energy_used += energy
        self.t += 1
        info = {
            "cost": energy, "energy_j": energy.copy(), "energy_used_j": self.energy_used.copy(),
            "energy_left_j": self.scenario.energy_budget_j - self.energy_used,
            "flight_s": f[:, 2].copy(), "hover_s": f[:, 3].copy(), "target": i[:, 0].copy(),
            "target_oldest": i[:, 3].astype(bool), "served": i[:, 1].astype(bool), "rate_bps": f[:, 4].copy(),
            "required_bps": f[:, 5].copy(), "mean_aoi": f[:, 6].copy(), "num_users": i[:, 2].copy(),
            "arrivals": pop.arrivals[:, self.t].copy(), "departures": pop.departures[:, self.t].copy(),
            "dropped_arrivals": pop.dropped[:, self.t].copy(),
            "oldest_first_aoi": pop.oldest_first[:, t].copy(),
            "lower_bound_aoi": pop.lower_bound[:, t].copy(),
        }
        truncated = np.full(self.num_envs, self.t >= self.scenario.horizon)
        obs = {"uav": self.uav.copy(), "users": users, "mask": mask}
        return obs, f[:, 0].copy(), energy, truncated, info
