"""Meta-World tasks and their shipped experts: the oracle wrapper's contract, the success metric, float64 states."""

import gymnasium as gym
import numpy as np
import pytest
import torch

pytest.importorskip("metaworld")

from torchrl.envs import GymEnv  # noqa: E402
from torchrl.envs.libs.gym import default_info_dict_reader  # noqa: E402

import mmdil_envs  # noqa: E402
from mmdil_envs.metaworld import make_metaworld  # noqa: E402
from torchrl_mmdil import MMDIL, DecisionTreeLearner, MLPLearner, evaluate  # noqa: E402


def test_oracle_contract_batched_rows_are_the_policys_answers():
    from metaworld.policies import ENV_POLICY_MAP

    env = make_metaworld("push-v3", seed=0)
    states = []
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        states.append(obs)
        obs, *_ = env.step(env.action_space.sample())
    states = np.stack(states)
    oracle = mmdil_envs.MetaWorldOracle("push-v3")
    out = oracle(torch.as_tensor(states))
    assert out.shape == (20, 4) and out.dtype == torch.float32 and out.abs().max() <= 1
    policy = ENV_POLICY_MAP["push-v3"]()
    want = np.stack([np.clip(policy.get_action(s), -1, 1) for s in states]).astype(np.float32)
    assert torch.equal(out, torch.from_numpy(want))  # each row is the policy's own answer, clipped to the bounds
    assert torch.equal(oracle(torch.as_tensor(states)), out)  # deterministic
    assert oracle(torch.as_tensor(states).reshape(4, 5, 39)).shape == (4, 5, 4)
    with pytest.raises(ValueError, match="task"):
        mmdil_envs.MetaWorldOracle("no-such-task-v3")


def test_seeded_resets_fix_the_episode_whatever_the_global_generator():
    """Meta-World 3.1 ignores reset(seed=) and draws positions from the global numpy generator; the wrapper
    makes reset(seed=s) decide the episode (two fresh envs, the global generator in different states)."""

    def first_obs(seed, global_state):
        env = make_metaworld("push-v3")
        np.random.seed(global_state)
        a, _ = env.reset(seed=seed)
        b, _ = env.reset()  # an unseeded reset continues the seeded stream
        return a, b

    a0, b0 = first_obs(0, 1)
    a0_again, b0_again = first_obs(0, 2)
    a1, _ = first_obs(1, 1)
    assert np.array_equal(a0, a0_again) and np.array_equal(b0, b0_again)
    assert not np.allclose(a0[-3:], a1[-3:])  # another seed: another goal
    assert not np.allclose(a0[-3:], b0[-3:])
    tr = [GymEnv("mmdil/MetaWorld-v0", task="push-v3") for _ in range(2)]
    np.random.seed(5)
    tr[0].set_seed(7)
    x = tr[0].reset()["observation"]
    np.random.seed(6)
    tr[1].set_seed(7)
    assert torch.equal(x, tr[1].reset()["observation"])  # torchrl's set_seed too


def test_success_metric_matches_a_gymnasium_loop():
    oracle = mmdil_envs.MetaWorldOracle("reach-v3")
    env = GymEnv("mmdil/MetaWorld-v0", task="reach-v3")
    env.set_info_dict_reader(default_info_dict_reader(["success"]))
    out = evaluate(oracle, env, episodes=3, max_steps=150, seed=10_000, details=True)
    plain = gym.make("Meta-World/MT1", env_name="reach-v3", seed=0, max_episode_steps=150)  # make_metaworld's seed
    plain.unwrapped.seeded_rand_vec = True  # Meta-World's own way to seed an episode (its reset ignores seed=)
    for j in range(3):
        plain.unwrapped.seed(10_000 + j)
        obs, _ = plain.reset(seed=10_000 + j)
        success, steps = False, 0
        while True:
            obs, _, term, trunc, info = plain.step(oracle(torch.as_tensor(obs)).numpy())
            steps += 1
            if info["success"] >= 1 or term or trunc:
                success = info["success"] >= 1
                break
        assert out["success"][j].item() == float(success) and out["length"][j].item() == steps


def test_float64_observations_train_with_both_learners():
    env = GymEnv("mmdil/MetaWorld-v0", task="reach-v3")
    assert env.observation_spec["observation"].dtype == torch.float64
    oracle = mmdil_envs.MetaWorldOracle("reach-v3")
    for learner in (DecisionTreeLearner(max_depth=6), MLPLearner(epochs=5)):
        records = MMDIL(
            env, oracle, learner, alpha=None, query_rate=0.2, gamma=0.8, frames_per_iteration=40, progress=False
        ).train(1)
        assert len(records) == 2 and records[1].steps == 40


def test_make_metaworld_integer_arguments():
    np = pytest.importorskip("numpy")
    pytest.importorskip("metaworld")
    from mmdil_envs import make_metaworld

    with pytest.raises(ValueError, match="seed"):
        make_metaworld(seed=1.5)  # was truncated to 1
    env = make_metaworld(horizon=np.int64(20))  # a numpy integer is an integer (was refused)
    env.close()
