"""Gymnasium wrappers for third-party envs: seed every reset, and info values torchrl can read.

``SeedEveryReset``: for envs whose unseeded ``reset()`` is not reproducible.

Gymnasium's contract is that ``reset(seed=s)`` seeds the env once and later ``reset()`` calls continue its
random stream, so a seeded run replays exactly. TorchRL relies on it: ``env.set_seed(s)`` calls
``reset(seed=s)`` once, and every later reset (a collector's auto-reset when an episode ends) passes no seed.
Some envs break the contract: panda-gym 3's ``reset()`` re-creates its task's generator from fresh OS
entropy whenever no seed is given, so two identical runs see different goals from their second episode on.

``SeedEveryReset(env)`` gives every reset a seed: ``reset(seed=s)`` passes ``s`` and restarts a stream
``numpy.random.default_rng(s)``; each ``reset()`` without a seed passes the stream's next draw (an int in
[0, 2**31)). Before the first seeded reset nothing is passed (the run was not seeded). Wrap such an env
before TorchRL's ``GymWrapper``::

    env = GymWrapper(SeedEveryReset(FlattenObservation(gym.make("PandaReach-v3"))))
    env.set_seed(0)   # every episode's start is now fixed by this seed

Well-behaved envs need no wrapper (their episodes are already fixed by the first seed); wrapping one changes
which initial states it draws, not whether they repeat.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

__all__ = ["NumpyInfo", "SeedEveryReset", "numpy_info"]

SEED_HIGH = 2**31


class SeedEveryReset(gym.Wrapper):
    """Pass a seed to every ``reset``: the given one, or the next draw of a stream restarted by it."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._stream: np.random.Generator | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._stream = np.random.default_rng(seed)
        elif self._stream is not None:
            seed = int(self._stream.integers(SEED_HIGH))
        return self.env.reset(seed=seed, options=options)


def numpy_info(info: dict) -> dict:
    """Python bools and numbers of an info dict as numpy scalars (torchrl's ``default_info_dict_reader``
    reads ``.dtype``; panda-gym and Meta-World give Python values); other values unchanged."""
    return {k: np.asarray(v) if isinstance(v, (bool, int, float)) else v for k, v in info.items()}


class NumpyInfo(gym.Wrapper):
    """Give the info of ``reset`` and ``step`` through :func:`numpy_info`."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        return obs, numpy_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, numpy_info(info)
