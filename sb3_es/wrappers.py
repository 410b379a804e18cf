"""Gymnasium wrappers used by the paper's settings."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class RamScaleWrapper(gym.ObservationWrapper, gym.utils.RecordConstructorArgs):
    """Scale the 128 Atari RAM bytes from [0, 255] to [-1, 1] (float32), as the paper does before normalization.

    Use with ``gym.make("ALE/Pong-v5", obs_type="ram", frameskip=4, repeat_action_probability=0.0)``. It records
    its (empty) constructor arguments in the env spec, so that workers and the evaluation callback can rebuild it.

    Seeded resets: ale-py reloads the ROM on every ``reset(seed=...)`` (0.26-0.43 s per reset with ale-py 0.12,
    about 3% of a Boxing episode's time, 2 hours over the paper's 20 000 Boxing episodes), and the ES seed every
    episode. Without sticky actions (``repeat_action_probability=0``) and with a fixed integer frameskip, ALE uses
    no randomness, so an episode depends on neither the seed nor the episodes before it (``tests/test_zoo.py``
    checks this on five games). In that setting only the first seeded reset is passed on to the ALE; later seeds
    are dropped. With sticky actions or a random frameskip every seed is passed on.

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
        #: the episodes of this ALE env do not depend on the seed: seed it once (see the class docstring)
        self.seed_once = _episodes_ignore_seed(env)
        self._seeded = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env (a seed reaches the ALE only once when its episodes ignore it, see the class docstring).

        :param seed: the reset seed (None: not reseeded)
        :param options: passed on to the env's ``reset``
        :return: the scaled first observation and the info dict
        """
        if seed is not None and self.seed_once:
            seed, self._seeded = (None if self._seeded else seed), True
        return super().reset(seed=seed, options=options)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """Scale a RAM observation from [0, 255] to [-1, 1] (float32).

        :param observation: the 128 RAM bytes (uint8)
        """
        return observation.astype(np.float32) / np.float32(127.5) - np.float32(1.0)


def _episodes_ignore_seed(env: gym.Env) -> bool:
    """Whether ``env`` is an ALE env without randomness: no sticky actions and a fixed integer frameskip."""
    unwrapped = env.unwrapped
    ale = getattr(unwrapped, "ale", None)
    if ale is None or not hasattr(ale, "getFloat"):
        return False
    frameskip = getattr(unwrapped, "_frameskip", None)  # ale-py's AtariEnv: an int, or a (low, high) range drawn per step
    return ale.getFloat("repeat_action_probability") == 0.0 and isinstance(frameskip, int)


class FreshBox2DWorld(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Give a Box2D environment a new physics world at every reset, so that a seeded episode is the same whichever
    episodes the env played before.

    gymnasium's BipedalWalker-v3 keeps one ``Box2D.b2World`` for its lifetime and only removes its bodies at a reset;
    the world's internal state (contact and broad-phase bookkeeping, the order in which it solves bodies) then depends
    on the earlier episodes, and the same ``reset(seed=s)`` with the same actions gives another episode (measured with
    gymnasium 1.4 and box2d 2.3.10: 20 of 20 episodes of a fixed linear policy changed after two other episodes in the
    same env). The ES play every episode from its own seed on whichever slot is free, so without this wrapper their
    returns on BipedalWalker depend on the slot schedule: on the number of envs and workers, and on anything that
    changes which slot runs which episode. With it, ``reset(seed=s)`` gives the same episode every time (test in
    ``tests/test_wrappers.py``). Environments that build their world in ``reset`` (LunarLander-v3) do not need it.

    :param env: a gymnasium Box2D environment whose unwrapped env has ``world`` and ``_destroy()`` (BipedalWalker)
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        unwrapped = env.unwrapped
        if not (hasattr(unwrapped, "world") and callable(getattr(unwrapped, "_destroy", None))):
            raise ValueError(
                f"FreshBox2DWorld needs a Box2D env with a `world` and a `_destroy()` method (e.g. BipedalWalker-v3), "
                f"got {type(unwrapped).__name__}"
            )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Remove the bodies, put a new ``Box2D.b2World`` in place of the old one, then reset as the env does.

        :param seed: the reset seed, passed on
        :param options: the reset options, passed on
        :return: the env's first observation and info
        """
        import Box2D

        unwrapped: Any = self.env.unwrapped
        unwrapped._destroy()  # the bodies leave the old world; the env's own reset then finds nothing to remove
        unwrapped.world = Box2D.b2World()
        return self.env.reset(seed=seed, options=options)
