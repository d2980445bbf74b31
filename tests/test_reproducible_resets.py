"""Every reset seeded: two identical runs on an env whose unseeded reset draws fresh entropy (panda-gym 3)
collect the same demonstration and labels once the env is wrapped in ``SeedEveryReset``."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from mmdil_envs import SeedEveryReset, panda_reach_oracle
from torchrl_mmdil import MMDIL, DecisionTreeLearner


class SeedLog(gym.Env):
    """A one-number env recording the seed each reset was given."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.seeds = []

    def reset(self, *, seed=None, options=None):
        self.seeds.append(seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 0.0, True, False, {}


def test_every_reset_gets_the_seed_or_the_next_draw_of_its_stream():
    env = SeedEveryReset(SeedLog())
    env.reset()  # not seeded yet: nothing to derive a seed from
    env.reset(seed=5)
    env.reset()
    env.reset()
    env.reset(seed=5)  # a seeded reset restarts the stream
    env.reset()
    draws = np.random.default_rng(5).integers(2**31, size=2)
    assert env.unwrapped.seeds == [None, 5, int(draws[0]), int(draws[1]), 5, int(draws[0])]


def _panda(wrap: bool):
    from gymnasium.wrappers import FlattenObservation
    from torchrl.envs import GymWrapper

    pytest.importorskip("panda_gym")
    base = FlattenObservation(gym.make("panda_gym:PandaReach-v3"))  # episodes of 1-4 steps: many auto-resets
    return GymWrapper(SeedEveryReset(base) if wrap else base)


def _run(wrap: bool):
    loop = MMDIL(
        _panda(wrap),
        panda_reach_oracle,
        DecisionTreeLearner(max_depth=3),
        alpha=0.0,
        gamma=0.1,
        frames_per_iteration=30,
        seed=7,
        progress=False,
    )
    loop.train(1, demonstration_frames=30)
    data = loop.buffer.all()
    return data["observation"], data["action"]


def test_panda_gym_runs_repeat_only_with_every_reset_seeded():
    # without the wrapper, the second episode's goal comes from OS entropy: the two runs differ
    a, b = _run(wrap=False), _run(wrap=False)
    assert not torch.equal(a[0], b[0])
    # with it, the demonstration and the labels of iteration 1 are the same bits
    a, b = _run(wrap=True), _run(wrap=True)
    assert a[0].shape[0] > 30 and torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
