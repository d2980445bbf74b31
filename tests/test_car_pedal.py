import numpy as np
import pytest
import torch

from mmdil_envs import CarPedalEnv, car_oracle

G, HZ = 9.81, 10.0


def accel(v, thr, brk):
    # the spec's equation, written out term by term
    return 0.01 * G + 0.01 * 3.1**2 + G * thr - G * brk - 0.01 * G - 0.01 * v**2


def test_one_step_by_hand_and_one_step_delay():
    env = CarPedalEnv()
    obs, _ = env.reset(seed=3)
    thr0 = round(float(obs[2]), 6)  # float32 observation of 0.1 * U{0..4}
    assert obs[0] == 7.0 and obs[1] == 2.0 and obs[3] == 0.0 and thr0 in (0.0, 0.1, 0.2, 0.3, 0.4)
    obs1, r, term, trunc, _ = env.step(np.array([0.3, 0.0]))
    assert r == pytest.approx(-10 * abs(2.0 - 7.0))  # scored on the velocity before the update
    v1 = 2.0 + accel(2.0, thr0, 0.0) / HZ  # moved by the *previous* targets
    assert obs1[1] == pytest.approx(v1, abs=1e-6)
    assert np.allclose(obs1[2:], [0.3, 0.0]) and not term and not trunc
    # a different action at step 0 leaves v_1 unchanged (one-step delay), changes v_2
    other = CarPedalEnv()
    other.reset(seed=3)
    o1b = other.step(np.array([0.0, 1.0]))[0]
    assert o1b[1] == pytest.approx(v1, abs=1e-6)
    o2 = env.step(np.zeros(2))[0]
    o2b = other.step(np.zeros(2))[0]
    assert o2[1] == pytest.approx(v1 + accel(v1, 0.3, 0.0) / HZ, abs=1e-5)
    assert o2b[1] == pytest.approx(max(v1 + accel(v1, 0.0, 1.0) / HZ, 0.0), abs=1e-5)


@pytest.mark.parametrize(
    "action,expected",
    [
        ((0.2, 0.3), (0.2, 0.0)),
        ((0.1, 0.5), (0.0, 0.5)),
        ((0.4, 1.0), (0.4, 0.0)),
        ((0.0, 0.7), (0.0, 0.7)),
        ((0.9, -1.0), (0.4, 0.0)),
    ],
)
def test_never_both_pedals(action, expected):
    env = CarPedalEnv()
    env.reset(seed=0)
    obs = env.step(np.array(action))[0]
    assert np.allclose(obs[2:], expected)


def test_brake_lag_branch_by_hand():
    env = CarPedalEnv(lag=True)
    obs, _ = env.reset(seed=0)
    thr0 = round(float(obs[2]), 6)  # float32 observation of 0.1 * U{0..4}
    v = 2.0 + accel(2.0, thr0, 0.0) / HZ
    assert env.step(np.array([0.0, 1.0]))[0][1] == pytest.approx(v, abs=1e-5)
    # step 1: change = 0 -> true brake 0; brake_vel = 3 * (1 - 0) * 3 / HZ = 0.9
    v = v + accel(v, 0.0, 0.0) / HZ
    assert env.step(np.array([0.0, 1.0]))[0][1] == pytest.approx(v, abs=1e-5)
    # step 2: change = 0.09 -> true brake 0.09; brake_vel = 0.9 + (3 - 0.9) * 0.3 = 1.53
    v = max(v + accel(v, 0.0, 0.09) / HZ, 0.0)
    assert env.step(np.array([0.0, 1.0]))[0][1] == pytest.approx(v, abs=1e-5)
    # step 3: change = 0.153 -> true brake 0.243
    v = max(v + accel(v, 0.0, 0.243) / HZ, 0.0)
    assert env.step(np.array([0.0, 1.0]))[0][1] == pytest.approx(v, abs=1e-5)
    no_lag = CarPedalEnv()
    no_lag.reset(seed=0)
    vs = [no_lag.step(np.array([0.0, 1.0]))[0][1] for _ in range(4)]
    assert vs[2] < v  # without lag the full brake acts at once


def rollout(env, policy, seed, steps=100):
    obs, _ = env.reset(seed=seed)
    total, vs = 0.0, []
    for _ in range(steps):
        obs, r, _, trunc, _ = env.step(policy(obs))
        total += r
        vs.append(obs[1])
    assert trunc  # T = 100
    return total, np.array(vs)


def test_oracle_reaches_and_holds_target_within_reference_range():
    returns = []
    for seed in range(20):
        ret, vs = rollout(CarPedalEnv(), car_oracle, seed)
        assert np.allclose(vs[20:], 7.0, atol=1e-3)
        assert -400 <= ret <= -340  # spec: -347 (initial throttle 0.4) ... -396 (0.0)
        returns.append(ret)
    assert -377 <= np.mean(returns) <= -347  # spec: -362 +- 15


def test_oracle_is_batched_and_type_preserving():
    obs = np.array([[7.0, v, t, 0.0] for v in (2.0, 6.9, 7.5, 11.0) for t in (0.0, 0.2)], np.float32)
    batched = car_oracle(obs)
    assert batched.shape == (8, 2) and batched.dtype == np.float32
    assert np.allclose(batched, np.stack([car_oracle(o) for o in obs]))
    assert ((batched[:, 0] == 0) | (batched[:, 1] == 0)).all()
    t = car_oracle(torch.as_tensor(obs).reshape(2, 4, 4))
    assert isinstance(t, torch.Tensor) and t.shape == (2, 4, 2)
    assert np.allclose(t.reshape(8, 2).numpy(), batched, atol=1e-6)


def test_noise_is_off_by_default_and_changes_outcomes():
    base = rollout(CarPedalEnv(), car_oracle, 5)[0]
    assert rollout(CarPedalEnv(), car_oracle, 5)[0] == base
    noisy_v = rollout(CarPedalEnv(velocity_noise_std=0.1), car_oracle, 5)[0]
    noisy_g = rollout(CarPedalEnv(gain_noise=0.1), car_oracle, 5)[0]
    assert noisy_v < base and noisy_g != base  # gains +-10% can help or hurt; wind only hurts a dead-beat oracle
    assert rollout(CarPedalEnv(velocity_noise_std=0.1), car_oracle, 5)[0] == noisy_v  # the env's own generator


def test_alternative_order_scores_new_velocity():
    env = CarPedalEnv(source_order=False)
    obs, _ = env.reset(seed=0)
    obs1, r, *_ = env.step(np.array([0.4, 0.0]))
    v1 = 2.0 + accel(2.0, 0.4, 0.0) / HZ  # the action acts at once
    assert obs1[1] == pytest.approx(v1, abs=1e-5) and r == pytest.approx(-10 * abs(v1 - 7.0), abs=1e-4)


def test_bad_input():
    with pytest.raises(ValueError, match="velocity_noise_std"):
        CarPedalEnv(velocity_noise_std=-1)
    with pytest.raises(ValueError, match="gain_noise"):
        CarPedalEnv(gain_noise=1.5)
    env = CarPedalEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(np.array([np.nan, 0.0]))


def test_gymnasium_and_torchrl_checks():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    check_env(gym.make("mmdil/CarPedal-v0").unwrapped, skip_render_check=True)
    env = GymEnv("mmdil/CarPedal-v0")
    check_env_specs(env)
    td = env.rollout(100, break_when_any_done=False)
    assert td["next", "truncated"][-1].item() and not td["next", "done"][:-1].any()
