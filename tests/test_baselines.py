"""HG-DAgger, BC and the label budget of every loop."""

import pytest
import torch
from conftest import CountingOracle, make_point_env, point_oracle
from tensordict import TensorDict

from torchrl_mmdil import (
    BC,
    INTERVENED,
    LABELLED,
    MMD,
    MMDIL,
    QUERIED,
    DAgger,
    DAggerMixture,
    DecisionTreeLearner,
    HGDAgger,
    OracleIntervention,
)


def tree():
    return DecisionTreeLearner(max_depth=4)


def test_hgdagger_keeps_one_learner_and_labels_the_takeovers():
    algo = HGDAgger(make_point_env(), point_oracle, tree(), gamma=0.2, frames_per_iteration=60, progress=False)
    records = algo.train(4)
    assert all(r.num_experts == 1 for r in records)
    assert all(r.labels == r.interventions <= r.queries == r.steps == 60 for r in records[1:])  # alpha = 0
    assert sum(r.labels for r in records[1:]) > 0
    data = algo.buffer.all()
    assert data.shape[0] == records[-1].cumulative_labels
    assert torch.equal(data["action"], point_oracle(data["observation"]))
    ref = tree().fit(data["observation"], data["action"])  # ONE policy on every pair so far
    assert torch.equal(algo.policy.module(data["observation"]), ref.module(data["observation"]))
    # the take-overs are exactly the steps where the learner was off by more than gamma (L1)
    batch = records[1].rollout
    err = (batch["mmdil", "oracle_action"] - batch["mmdil", "learner_action"]).abs().sum(-1)
    assert torch.equal(batch[INTERVENED], err > 0.2)


def test_bc_trains_on_oracle_driven_steps_only():
    algo = BC(make_point_env(), point_oracle, tree(), frames_per_iteration=40, progress=False)
    records = algo.train(3)
    assert [r.labels for r in records] == [40, 40, 40, 40] and records[-1].cumulative_labels == 160
    data = algo.buffer.all()
    assert torch.equal(data["action"], point_oracle(data["observation"]))
    ref = tree().fit(data["observation"], data["action"])
    assert torch.equal(algo.policy.module(data["observation"]), ref.module(data["observation"]))
    # the demonstrations of later iterations come from other env seeds: new states
    assert not torch.equal(algo.buffer[1]["observation"], algo.buffer[2]["observation"])


def test_dagger_budget_of_300_runs_iterations_0_1_2():
    algo = DAgger(make_point_env(), point_oracle, tree(), frames_per_iteration=100, progress=False)
    records = algo.train(10, label_budget=300)
    assert [r.iteration for r in records] == [0, 1, 2]
    assert records[-1].cumulative_labels == 300


@pytest.mark.parametrize(
    "make",
    [
        lambda o: MMDIL(make_point_env(), o, tree(), alpha=0.0, gamma=0.05, frames_per_iteration=60, progress=False),
        lambda o: MMDIL(
            make_point_env(),
            o,
            tree(),
            alpha=0.0,
            gamma=0.0,
            frames_per_iteration=60,
            progress=False,
            variant="paper",
            labels="queried",
        ),
        lambda o: HGDAgger(make_point_env(), o, tree(), gamma=0.05, frames_per_iteration=60, progress=False),
        lambda o: DAgger(make_point_env(), o, tree(), frames_per_iteration=60, progress=False),
        lambda o: BC(make_point_env(), o, tree(), frames_per_iteration=60, progress=False),
    ],
    ids=["mmdil", "mmdil-queried", "hgdagger", "dagger", "bc"],
)
def test_every_loop_respects_the_label_budget(make):
    budget = 95  # D_0 (60) + 35: spent inside iteration 1 or a later one
    records = make(point_oracle).train(20, label_budget=budget)
    assert all(r.cumulative_labels <= budget for r in records)
    assert records[-1].cumulative_labels == budget  # every loop here spends it within 20 iterations
    spent_at = next(r.iteration for r in records if r.cumulative_labels == budget)
    assert records[-1].iteration == spent_at  # the loop ends after the iteration that spent it
    # the stored data is exactly what was counted
    algo = make(point_oracle)
    records = algo.train(20, label_budget=budget)
    assert sum(algo.buffer.sizes) == budget


def test_gate_budget_hand_worked_and_oracle_not_asked_when_spent():
    ones = lambda o: torch.ones(o.shape[0], 2)  # noqa: E731
    learner = torch.tensor([[1.0, 1.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])

    def td():
        t = TensorDict(observation=torch.zeros(4, 2), action=learner.clone(), batch_size=[4])
        t[MMD] = torch.tensor([0.9, 0.9, 0.9, 0.9])
        return t

    gate = OracleIntervention(ones, alpha=0.3, gamma=0.5, label_budget=2)
    out = gate(td())
    # rows 1, 2, 3 are mistakes; only the first two become labels (and take-overs); row 3 keeps the learner's action
    assert out[LABELLED].tolist() == [False, True, True, False]
    assert out[INTERVENED].tolist() == [False, True, True, False]
    assert torch.equal(out["action"][3], learner[3]) and gate.label_budget == 0
    oracle = CountingOracle()
    spent = OracleIntervention(oracle, alpha=0.0, gamma=0.5, label_budget=0)
    out = spent(td())
    assert oracle.rows == 0 and not out[QUERIED].any() and torch.equal(out["action"], learner)
    # DAgger labels every query, so it asks for no more answers than it may keep
    oracle = CountingOracle()
    dagger = DAggerMixture(oracle, label_budget=3)
    out = dagger(td())
    assert oracle.rows == 3 and out[LABELLED].tolist() == [True, True, True, False]


def test_budget_bad_input():
    algo = DAgger(make_point_env(), point_oracle, tree(), frames_per_iteration=50, progress=False)
    for bad in (-1, 0, 2.5, True):
        with pytest.raises(ValueError, match="label_budget"):
            algo.train(2, label_budget=bad)
    with pytest.raises(ValueError, match="label_budget"):
        OracleIntervention(point_oracle, label_budget=-3)
    with pytest.raises(ValueError, match="label_budget"):  # the demonstration alone is over it
        DAgger(make_point_env(), point_oracle, tree(), frames_per_iteration=50, progress=False).train(
            2, demonstrations=algo_demo(), label_budget=10
        )
    with pytest.raises(ValueError, match="gamma"):
        HGDAgger(make_point_env(), point_oracle, tree(), gamma=-0.1, frames_per_iteration=10)


def algo_demo():
    from torchrl_mmdil import oracle_demonstrations

    return oracle_demonstrations(make_point_env(), point_oracle, 30, seed=0)


@pytest.mark.parametrize(
    "make",
    [
        lambda o: MMDIL(make_point_env(), o, tree(), alpha=0.0, gamma=0.05, frames_per_iteration=40, progress=False),
        lambda o: HGDAgger(make_point_env(), o, tree(), gamma=0.05, frames_per_iteration=40, progress=False),
        lambda o: DAgger(make_point_env(), o, tree(), frames_per_iteration=40, progress=False),
        lambda o: BC(make_point_env(), o, tree(), frames_per_iteration=40, progress=False),
    ],
    ids=["mmdil", "hgdagger", "dagger", "bc"],
)
def test_the_oracle_is_asked_exactly_the_counted_queries(make):
    # a torchrl Collector calls its policy once when built; that call must not reach the oracle
    oracle = CountingOracle()
    records = make(oracle).train(3)
    assert oracle.rows == sum(r.queries for r in records)


def test_numpy_scalars_are_numbers_everywhere():
    import numpy as np

    from torchrl_mmdil import MMDIndex

    algo = MMDIL(
        make_point_env(),
        point_oracle,
        tree(),
        alpha=np.float32(0.1),
        gamma=np.float64(0.2),
        frames_per_iteration=np.int64(30),
        seed=np.int64(1),
        min_expert_size=np.int64(5),
        progress=False,
        index=MMDIndex(bandwidth=np.float32(1.0), bandwidth_scale=np.float64(1.0)),
    )
    records = algo.train(np.int64(1), label_budget=np.int64(45))
    assert records[-1].cumulative_labels <= 45
    dagger = DAgger(
        make_point_env(), point_oracle, tree(), frames_per_iteration=20, beta_schedule=np.float32(0.5), progress=False
    )
    assert len(dagger.train(1)) == 2
    OracleIntervention(point_oracle, alpha=np.int64(0), gamma=np.float16(0.5), norm=np.int32(2))
    assert DAggerMixture(point_oracle, schedule=np.float32(0.3)).beta == pytest.approx(0.3)
    with pytest.raises(ValueError, match="alpha"):
        OracleIntervention(point_oracle, alpha=np.bool_(True))
