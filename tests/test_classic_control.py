"""The scripted oracles of the gymnasium benchmark tasks: hand-worked control laws, and they solve their task."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from mmdil_envs import lunar_lander_oracle, mountain_car_oracle, pendulum_oracle


def test_pendulum_laws_hand_worked():
    # hanging down (th = pi), moving at +1 rad/s: E = 0.5 - 15 < E* = 15, pump along the velocity: 0.5 * 29.5 * 1 -> clip 2
    obs = np.array([[-1.0, 0.0, 1.0], [-1.0, 0.0, -0.1], [np.cos(0.1), np.sin(0.1), 0.5]])
    u = pendulum_oracle(obs)[:, 0]
    assert u[0] == pytest.approx(2.0)
    assert u[1] == pytest.approx(0.5 * (15 - (0.005 - 15)) * -0.1, rel=1e-5)
    assert u[2] == pytest.approx(-10 * 0.1 - 2 * 0.5, rel=1e-5)  # near upright: PD
    t = pendulum_oracle(torch.tensor(obs, dtype=torch.float32))
    assert (
        isinstance(t, torch.Tensor) and t.shape == (3, 1) and torch.allclose(t[:, 0].double(), torch.tensor(u).double())
    )


def run(env_id, oracle, seeds, steps):
    env = gym.make(env_id)
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        ret, done, t = 0.0, False, 0
        while not done and t < steps:
            obs, r, term, trunc, _ = env.step(oracle(obs))
            ret, done, t = ret + r, term or trunc, t + 1
        out.append((ret, term, obs))
    env.close()
    return out


def test_pendulum_oracle_swings_up_and_balances():
    for ret, _, obs in run("Pendulum-v1", pendulum_oracle, range(5), 200):
        assert abs(np.arctan2(obs[1], obs[0])) < 0.05 and abs(obs[2]) < 0.1  # upright and still at the end
        assert ret > -400


def test_mountain_car_oracle_reaches_the_flag():
    for ret, term, _ in run("MountainCarContinuous-v0", mountain_car_oracle, range(5), 300):
        assert term and ret > 85
    assert mountain_car_oracle(np.array([[-0.5, 0.0], [-0.5, -0.01]]))[:, 0].tolist() == [1.0, -1.0]


def test_lunar_lander_oracle_lands():
    pytest.importorskip("Box2D")  # the [recipes] extra (installed with [test])
    for ret, term, obs in run("LunarLanderContinuous-v3", lunar_lander_oracle, range(3), 600):
        assert term and ret > 200 and obs[6] > 0.5 and obs[7] > 0.5  # both legs down
    a = lunar_lander_oracle(np.zeros((1, 8)))
    assert a.shape == (1, 2) and np.all(np.abs(a) <= 1.0)
