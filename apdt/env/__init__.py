"""The UAV/AoI simulator: batched core, gymnasium env, population process and physics."""

import gymnasium

from apdt.env.batched import INFO_KEYS, BatchedUavAoi
from apdt.env.gym_env import UavAoiEnv, make_env

ENV_ID = "apdt/UavAoI-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="apdt.env.gym_env:make_env",
                       max_episode_steps=None, disable_env_checker=False)

__all__ = ["ENV_ID", "INFO_KEYS", "BatchedUavAoi", "UavAoiEnv", "make_env"]
