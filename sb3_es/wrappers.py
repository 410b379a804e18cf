"""Gymnasium wrappers used by the paper's settings."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class RamScaleWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Scale the 128 Atari RAM bytes from [0, 255] to [-1, 1] (float32), as the paper does before normalization.

    Use with ``gym.make("ALE/Pong-v5", obs_type="ram", frameskip=4, repeat_action_probability=0.0)``. It records
    its (empty) constructor arguments in the env spec, so that workers and the evaluation callback can rebuild it.

    :param env: an environment with a uint8 Box observation space (Atari RAM)
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ObservationWrapper.__init__(self, env)
        space = env.observation_space
        if not (isinstance(space, spaces.Box) and space.dtype == np.uint8 and space.shape == (128,)):
            raise ValueError(
                f"RamScaleWrapper needs the Atari RAM observation space Box(0, 255, (128,), uint8) "
                f"(make the env with obs_type='ram'), got {space!r}"
            )
        self.observation_space = spaces.Box(-1.0, 1.0, space.shape, np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return (observation.astype(np.float32) / 127.5 - 1.0).astype(np.float32)
