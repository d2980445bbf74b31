"""Shared fixtures: a tiny 2-D point-mass task with a known oracle (written here, independent of the envs)."""

import functools
import logging
import os

import gymnasium as gym
import numpy as np
import pytest
import torch

logging.getLogger("torchrl").setLevel(logging.WARNING)
if os.environ.get("PYTEST_XDIST_WORKER"):  # -n 2 on 2 cores: one thread per worker, as the benchmarks run (two
    torch.set_num_threads(1)  # workers of two OpenMP threads each oversubscribe the cores, a small fit 3x slower)


class PointEnv(gym.Env):
    """Drive a point to the origin: s' = s + 0.2 a, a in [-1, 1]^2, start uniform in [-2, 2]^2, T steps."""

    def __init__(self, horizon: int = 20):
        self.observation_space = gym.spaces.Box(-5, 5, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.horizon = horizon

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-2, 2, 2).astype(np.float32)
        self.t = 0
        return self.s.copy(), {}

    def step(self, action):
        self.s = np.clip(self.s + 0.2 * np.clip(np.asarray(action, np.float32), -1, 1), -5, 5).astype(np.float32)
        self.t += 1
        return self.s.copy(), -float(np.abs(self.s).sum()), False, self.t >= self.horizon, {}


def point_oracle(obs):
    return torch.clamp(-2.0 * torch.as_tensor(obs), -1.0, 1.0)


class CountingOracle:
    """point_oracle that counts its calls and the rows (states) it answered."""

    def __init__(self):
        self.calls = self.rows = 0

    def __call__(self, obs):
        self.calls += 1
        self.rows += obs.reshape(-1, obs.shape[-1]).shape[0]  # one env: [d]; a batch: [n, d]
        return point_oracle(obs)


class InterruptingOracle:
    """point_oracle, raising KeyboardInterrupt at its ``fail_at``-th call."""

    def __init__(self, fail_at=None):
        self.calls, self.fail_at = 0, fail_at

    def __call__(self, obs):
        self.calls += 1
        if self.calls == self.fail_at:
            raise KeyboardInterrupt
        return point_oracle(obs)


def _session_loop(name: str, oracle):
    from torchrl_mmdil import MMDIL, DecisionTreeLearner, HGDAgger

    common = dict(gamma=0.1, frames_per_iteration=40, seed=3, progress=False)
    if name == "mmdil":
        return MMDIL(make_point_env(), oracle, DecisionTreeLearner(max_depth=4), alpha=0.2, **common)
    return HGDAgger(make_point_env(), oracle, DecisionTreeLearner(max_depth=4), **common)


#: the session-log tests' loops (test_session, test_lerobot): the point env, a depth-4 tree, 40 steps per iteration
SESSION_LOOPS = {name: functools.partial(_session_loop, name) for name in ("mmdil", "hgdagger")}


class GoalEnv(gym.Env):
    """Walk right to x >= 1 (success) or left to x <= -1 (failure, 'crash'): s' = s + 0.25 a; 30 steps at most."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-5, 5, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.t = float(self.np_random.uniform(-0.5, 0.5)), 0
        return np.array([self.x], np.float32), {"is_success": np.array(False), "crash": np.array(False)}

    def step(self, a):
        self.x += 0.25 * float(np.clip(a[0], -1, 1))
        self.t += 1
        ok, crash = self.x >= 1, self.x <= -1
        return (
            np.array([self.x], np.float32),
            1.0 - abs(self.x),
            bool(ok or crash),
            self.t >= 30,
            {"is_success": np.array(ok), "crash": np.array(crash)},
        )


def make_point_env(horizon: int = 20):
    from torchrl.envs import GymWrapper

    return GymWrapper(PointEnv(horizon))


@pytest.fixture
def point_env():
    return make_point_env()


#: test files whose every test starts processes (recipes, worker collectors, Ray, the benchmark script, kills)
PROCESS_FILES = {
    "test_recipes.py",
    "test_workers.py",
    "test_ray.py",
    "test_label_efficiency.py",
    "test_fault_injection.py",
}


def pytest_collection_modifyitems(config, items):
    """Tests marked ``slow`` (the longer duplicates of what the suite already covers, and the full sweeps) run
    only with ``MMDIL_SLOW=1``: the default suite stays well under 10 minutes on 2 cores. Tests that start
    processes (``PROCESS_FILES``, or marked ``processes``) are the ones that take seconds each; every other test
    is marked ``quick``: ``pytest -m quick`` is the inner loop."""
    for item in items:
        if item.path.name in PROCESS_FILES:
            item.add_marker(pytest.mark.processes)
        if "processes" not in item.keywords and "slow" not in item.keywords:
            item.add_marker(pytest.mark.quick)
    if os.environ.get("MMDIL_SLOW"):
        return
    skip = pytest.mark.skip(reason="slow: set MMDIL_SLOW=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
