"""The loop's keys reach every part it builds; evaluate's seeds are the env's own reset seeds."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict.nn import TensorDictModule
from torchrl.envs import GymEnv, RenameTransform, SerialEnv, TransformedEnv

from mmdil_envs.classic_control import pendulum_oracle
from torchrl_mmdil import MMDIL, DAgger, DAggerMixture, DecisionTreeLearner, HGDAgger, OracleIntervention, evaluate


def renamed_point_env():
    # a dict-observation user's env: the state lives under "obs_goal", not "observation"
    return TransformedEnv(make_point_env(), RenameTransform(["observation"], ["obs_goal"], create_copy=False))


@pytest.mark.parametrize(
    "make",
    [
        lambda env, learner: MMDIL(
            env,
            point_oracle,
            learner,
            alpha=0.0,
            gamma=0.2,
            frames_per_iteration=20,
            observation_key="obs_goal",
            progress=False,
        ),
        lambda env, learner: DAgger(
            env, point_oracle, learner, frames_per_iteration=20, observation_key="obs_goal", progress=False
        ),
        lambda env, learner: HGDAgger(
            env, point_oracle, learner, gamma=0.2, frames_per_iteration=20, observation_key="obs_goal", progress=False
        ),
    ],
)
def test_loop_keys_reach_the_default_learner(make):
    learner = DecisionTreeLearner()  # default keys: "observation" / "action"
    algo = make(renamed_point_env(), learner)
    records = algo.train(2)
    assert len(records) == 3
    assert learner.observation_key == "observation"  # the user's learner is left alone; the loop used a copy
    assert algo.learner.observation_key == "obs_goal"
    expert = algo.policy.experts[0] if hasattr(algo.policy, "experts") else algo.policy
    assert list(expert.in_keys) == ["obs_goal"]


def test_key_mismatches_are_reported_when_train_starts():
    calls = []

    def oracle(obs):
        calls.append(obs.shape[0])
        return point_oracle(obs)

    algo = MMDIL(
        make_point_env(),
        oracle,
        DecisionTreeLearner(),
        alpha=0.0,
        gamma=0.2,
        frames_per_iteration=20,
        observation_key="obs_goal",
        progress=False,
    )
    with pytest.raises(ValueError, match="observation_key"):
        algo.train(1)
    assert not calls  # reported before the oracle was asked anything

    class WrongKeys:  # a user's learner whose modules read another key than the loop's
        def fit(self, obs, act):
            return TensorDictModule(torch.nn.Linear(2, 2), in_keys=["pixels"], out_keys=["action"])

    algo = DAgger(make_point_env(), point_oracle, WrongKeys(), frames_per_iteration=20, progress=False)
    with pytest.raises(ValueError, match="observation_key='observation'"):
        algo.train(1)


@pytest.mark.parametrize("gate", [OracleIntervention(point_oracle, alpha=0.0, gamma=0.1), DAggerMixture(point_oracle)])
def test_gate_appended_to_an_env_says_where_it_belongs(gate):
    env = TransformedEnv(make_point_env(), gate)
    with pytest.raises(RuntimeError, match="belongs in the policy chain"):
        env.reset()


def gym_returns(policy, env_id, seeds, max_steps):
    """The same episodes with gymnasium alone: reset(seed=s), at most max_steps steps, stop at the first done."""
    env = gym.make(env_id)
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        total = 0.0
        for _ in range(max_steps):
            obs, r, term, trunc, _ = env.step(np.asarray(policy(obs[None]))[0])
            total += r
            if term or trunc:
                break
        out.append(total)
    return np.array(out)


def test_evaluate_seed_j_is_the_envs_reset_seed_plus_j():
    got = evaluate(pendulum_oracle, GymEnv("Pendulum-v1"), 4, 60, seed=1000).numpy()
    want = gym_returns(pendulum_oracle, "Pendulum-v1", [1000, 1001, 1002, 1003], 60)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3)
    # the legacy single-stream protocol differs (it is what a batched env supports)
    legacy = evaluate(pendulum_oracle, GymEnv("Pendulum-v1"), 4, 60, seed=1000, seeding="set_seed").numpy()
    assert not np.allclose(legacy, want)


def test_evaluate_seeding_bad_input():
    env = SerialEnv(2, make_point_env)
    with pytest.raises(ValueError, match="seeding='set_seed'"):
        evaluate(point_oracle, env, 2, 5, seed=0)
    assert evaluate(point_oracle, env, 2, 5, seed=0, seeding="set_seed").shape == (2,)
    with pytest.raises(ValueError, match="seeding"):
        evaluate(point_oracle, make_point_env(), 2, 5, seed=0, seeding="gym")
    env.close()


class _Task:
    """The goal sampler, with its own generator (as panda-gym's task keeps one apart from the robot's)."""

    def __init__(self):
        self.np_random = np.random.default_rng()  # unseeded until the env's reset(seed=...) seeds it

    def sample_goal(self):
        return self.np_random.uniform(-1.5, 1.5, 2).astype(np.float32)


class GoalEnv(gym.Env):
    """Reach a goal: observation [position, goal], action a velocity; the goal comes from the task's RNG."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(-5, 5, (4,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.task = _Task()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.task.np_random = np.random.default_rng(seed + 1)
        self.pos = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.task.sample_goal()
        self.t = 0
        return np.concatenate([self.pos, self.goal]), {}

    def step(self, action):
        self.pos = np.clip(self.pos + 0.2 * np.clip(np.asarray(action, np.float32), -1, 1), -5, 5).astype(np.float32)
        self.t += 1
        return (
            np.concatenate([self.pos, self.goal]),
            -float(np.abs(self.pos - self.goal).sum()),
            False,
            self.t >= 15,
            {},
        )


def goal_oracle(obs):
    obs = torch.as_tensor(obs)
    return torch.clamp(2.0 * (obs[..., 2:] - obs[..., :2]), -1.0, 1.0)


@pytest.mark.parametrize("loop", ["mmdil", "dagger", "hgdagger"])
def test_same_seed_same_records_and_data_on_an_env_with_a_task_rng(loop):
    from torchrl.envs import GymWrapper

    def run(seed):
        env = GymWrapper(GoalEnv())
        kw = dict(frames_per_iteration=30, seed=seed, progress=False)
        algo = {
            "mmdil": lambda: MMDIL(env, goal_oracle, DecisionTreeLearner(), alpha=0.0, gamma=0.2, **kw),
            "dagger": lambda: DAgger(env, goal_oracle, DecisionTreeLearner(), beta_schedule=0.5, **kw),
            "hgdagger": lambda: HGDAgger(env, goal_oracle, DecisionTreeLearner(), gamma=0.2, **kw),
        }[loop]()
        records = algo.train(3)
        return [r.as_dict() for r in records], algo.buffer.all(), evaluate(records[-1].policy, env, 3, 15, seed=50)

    (ra, da, ea), (rb, db, eb), (_, dc, _) = run(7), run(7), run(8)
    assert ra == rb and torch.equal(da["observation"], db["observation"]) and torch.equal(da["action"], db["action"])
    assert torch.equal(ea, eb)
    # the goals (task RNG) and starts follow the seed: another seed sees other states
    assert not torch.equal(da["observation"][:30], dc["observation"][:30])


def test_integer_parameters_are_integers_everywhere():
    # a float, however whole, was truncated (2.7 landmarks -> 2), a negative capacity accepted, 'x' a raw int() error
    import numpy as np

    from torchrl_mmdil import DecisionTreeLearner, KNNNovelty, MLPLearner, MMDIndex, PartitionedReplayBuffer

    for make, kw in [
        (MMDIndex, dict(num_landmarks=2.7)),
        (MMDIndex, dict(num_features=0)),
        (PartitionedReplayBuffer, dict(min_capacity=2.5)),
        (PartitionedReplayBuffer, dict(min_capacity=-1)),
        (DecisionTreeLearner, dict(max_depth=2.5)),
        (MLPLearner, dict(epochs=2.5)),
        (KNNNovelty, dict(seed=1.5)),
        (KNNNovelty, dict(seed="x")),
    ]:
        (name,) = kw
        with pytest.raises(ValueError, match=name):
            make(**kw)
    with pytest.raises(ValueError, match="num_landmarks"):
        MMDIndex().with_method("nystrom", num_landmarks=2.5)
    assert MMDIndex(num_landmarks=np.int64(8)).num_landmarks == 8  # numpy integers are integers
