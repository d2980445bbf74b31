"""The oracle contract: every answer is exactly [n, action_dim], finite; demonstrations match the env."""

import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict import TensorDict

from torchrl_mmdil import BC, MMDIL, DAgger, DecisionTreeLearner, HGDAgger, OracleIntervention, oracle_demonstrations
from torchrl_mmdil.oracle import OracleError


def batch(n=3):
    return TensorDict(observation=torch.zeros(n, 2), action=torch.zeros(n, 2), batch_size=[n])


BAD = {
    "[n, 1] for a 2-D action": lambda o: torch.zeros(o.shape[0], 1),
    "a scalar": lambda o: torch.tensor(0.5),
    "an unbatched [k]": lambda o: torch.zeros(2),
    "NaN": lambda o: torch.full((o.shape[0], 2), float("nan")),
    "inf": lambda o: torch.full((o.shape[0], 2), float("inf")),
    "a string": lambda o: "left",
}


@pytest.mark.parametrize("what", list(BAD))
def test_the_gate_refuses_a_broken_answer(what):
    gate = OracleIntervention(BAD[what], alpha=0.0, gamma=0.1)
    with pytest.raises(OracleError, match="oracle"):
        gate(batch())
    assert issubclass(OracleError, ValueError)


def test_a_good_answer_passes_in_any_numeric_dtype():
    gate = OracleIntervention(lambda o: torch.ones(o.shape[0], 2, dtype=torch.float64), alpha=0.0, gamma=0.1)
    out = gate(batch())
    assert out["action"].dtype == torch.float32 and out["action"].eq(1).all()
    gate = OracleIntervention(lambda o: torch.ones(o.shape[0], 2, dtype=torch.int64), alpha=0.0, gamma=0.1)
    assert gate(batch())["mmdil", "oracle_action"].eq(1).all()


class FailsAt:
    def __init__(self, call, answer):
        self.call, self.answer, self.calls = call, answer, 0

    def __call__(self, obs):
        self.calls += 1
        if self.calls >= self.call:
            return self.answer(obs)
        return point_oracle(obs)


@pytest.mark.parametrize(
    "make",
    [
        lambda o: MMDIL(
            make_point_env(), o, DecisionTreeLearner(), alpha=0.0, gamma=0.05, frames_per_iteration=20, progress=False
        ),
        lambda o: HGDAgger(
            make_point_env(), o, DecisionTreeLearner(), gamma=0.05, frames_per_iteration=20, progress=False
        ),
        lambda o: DAgger(make_point_env(), o, DecisionTreeLearner(), frames_per_iteration=20, progress=False),
        lambda o: BC(make_point_env(), o, DecisionTreeLearner(), frames_per_iteration=20, progress=False),
    ],
    ids=["mmdil", "hgdagger", "dagger", "bc"],
)
def test_loops_name_the_iteration_of_a_broken_answer(make):
    oracle = FailsAt(45, BAD["[n, 1] for a 2-D action"])  # demonstration: calls 1..20; iteration 2 holds call 45
    with pytest.raises(OracleError, match=r"iteration 2 of .*shape \([12], 1\)"):
        make(oracle).train(3)


def test_demonstrations_broken_answer_and_width_mismatch():
    with pytest.raises(OracleError, match="shape"):
        oracle_demonstrations(make_point_env(), BAD["[n, 1] for a 2-D action"], 10, seed=0)
    wide = TensorDict(observation=torch.zeros(10, 3), action=torch.zeros(10, 2), batch_size=[10])
    algo = MMDIL(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(),
        alpha=0.1,
        gamma=0.1,
        frames_per_iteration=10,
        progress=False,
    )
    with pytest.raises(ValueError, match=r"observation .*width \(3,\).*\(2,\)"):
        algo.train(1, demonstrations=wide)
    ints = TensorDict(observation=torch.zeros(10, 2), action=torch.zeros(10, 2, dtype=torch.long), batch_size=[10])
    with pytest.raises(ValueError, match="dtype"):
        algo.train(1, demonstrations=ints)
    other = TensorDict(obs=torch.zeros(10, 2), action=torch.zeros(10, 2), batch_size=[10])
    with pytest.raises(ValueError, match="observation key"):
        algo.train(1, demonstrations=other)


def test_every_shipped_oracle_refuses_an_observation_of_another_width():
    # a wrong width would otherwise be answered with finite actions that pass the oracle check as labels
    import mmdil_envs
    from mmdil_envs.wheelchair import ORACLE_STATE_DIM

    oracles = {
        "car_oracle": (mmdil_envs.car_oracle, 4),
        "pendulum_oracle": (mmdil_envs.pendulum_oracle, 3),
        "mountain_car_oracle": (mmdil_envs.mountain_car_oracle, 2),
        "lunar_lander_oracle": (mmdil_envs.lunar_lander_oracle, 8),
        "panda_reach_oracle": (mmdil_envs.panda_reach_oracle, 12),
        "navigation_oracle": (mmdil_envs.navigation_oracle, ORACLE_STATE_DIM),
    }
    try:
        oracles["MetaWorldOracle"] = (mmdil_envs.MetaWorldOracle("reach-v3"), 39)
    except ImportError:  # the [metaworld] extra is not installed
        pass
    for name, (oracle, width) in oracles.items():
        assert oracle(torch.zeros(2, width)).isfinite().all(), name  # its own width: answered
        for bad in (width - 1, width + 1):
            if bad < 1:
                continue
            with pytest.raises(ValueError, match=str(width)):
                oracle(torch.zeros(2, bad))
