"""The mixture options: self levels, calibrated and soft routing, pending datasets, expert support, queried labels."""

import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict import TensorDict
from test_policy import CountingExpert

from torchrl_mmdil import (
    EXPERT,
    INTERVENED,
    LABELLED,
    MMD,
    MMDIL,
    QUERIED,
    DecisionTreeLearner,
    MMDIndex,
    MMDMixturePolicy,
    OracleIntervention,
)


def brute_mmd(s, parts, sigma):
    """MMD(s, D) straight from its definition with dense float64 kernel matrices (no augmented rows, no
    segment sums): sqrt(1 - 2 mean_x k(s, x) + mean_{x,x'} k(x, x'))."""
    k = lambda a, b: torch.exp(-torch.cdist(a.double(), b.double()).pow(2) / (2 * sigma**2))  # noqa: E731
    cols = [(1 - 2 * k(s, D).mean(1) + k(D, D).mean()).clamp(min=0).sqrt() for D in parts]
    return torch.stack(cols, -1)


def brute_levels(parts, sigma):
    """mean over x in D_k of MMD(x, D_k)."""
    return torch.tensor([brute_mmd(p, [p], sigma)[:, 0].mean().item() for p in parts], dtype=torch.float64)


def spread_and_point(sigma=1.0):
    g = torch.Generator().manual_seed(0)
    d0 = torch.randn(200, 2, generator=g, dtype=torch.float64)
    point = torch.tensor([[0.5, 0.0]], dtype=torch.float64)  # one correction inside D_0's region
    index = MMDIndex(bandwidth=sigma, standardize=False)
    index.add_partition(d0.float())
    index.add_partition(point.float())
    return index, [d0, point]


def test_self_levels_match_the_double_loop_and_follow_growth():
    g = torch.Generator().manual_seed(1)
    parts = [
        torch.randn(30, 3, generator=g, dtype=torch.float64),
        torch.randn(1, 3, generator=g, dtype=torch.float64),
        torch.randn(12, 3, generator=g, dtype=torch.float64) * 0.2 + 3,
    ]
    index = MMDIndex(bandwidth=1.3, standardize=False)
    for p in parts:
        index.add_partition(p.float())
    assert torch.allclose(index.self_levels, brute_levels(parts, 1.3), atol=1e-5)
    assert index.self_levels[1] == 0.0  # a one-point dataset sits at MMD 0 on its point
    more = torch.randn(5, 3, generator=g, dtype=torch.float64)
    index.extend_partition(1, more.float())
    parts[1] = torch.cat([parts[1], more])
    assert torch.allclose(index.self_levels, brute_levels(parts, 1.3), atol=1e-5)
    assert torch.allclose(index.prefix(2).self_levels, brute_levels(parts[:2], 1.3), atol=1e-5)


def test_self_level_of_a_large_partition_uses_a_sample():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(3000, 2, generator=g)
    index = MMDIndex(bandwidth=1.0, standardize=False)
    index.add_partition(x)
    full = index.index(x)[:, 0].double().mean().item()  # every point's exact MMD to its own dataset
    assert abs(index.self_levels[0].item() - full) < 0.01


def test_one_point_dataset_captures_d0s_region_under_min_but_not_calibrated():
    index, parts = spread_and_point()
    g = torch.Generator().manual_seed(3)
    states = torch.randn(400, 2, generator=g, dtype=torch.float64)  # states from D_0's own distribution
    mmd = brute_mmd(states, parts, 1.0)
    experts = [CountingExpert(0), CountingExpert(1)]
    by_min = MMDMixturePolicy(experts, index, routing="min")(TensorDict(observation=states.float(), batch_size=[400]))
    by_cal = MMDMixturePolicy(experts, index, routing="calibrated")(
        TensorDict(observation=states.float(), batch_size=[400])
    )
    assert torch.equal(by_min[EXPERT], mmd.argmin(-1))
    assert torch.equal(by_cal[EXPERT], (mmd - brute_levels(parts, 1.0)).argmin(-1))
    # min routing hands a sizeable share of D_0's own region to the one-point expert; calibrated very little
    assert (by_min[EXPERT] == 1).float().mean() > 0.2
    assert (by_cal[EXPERT] == 1).float().mean() < 0.05
    # the MMD written for the gate is the familiarity min_k MMD either way
    assert torch.allclose(by_cal[MMD].double(), mmd.min(-1).values, atol=1e-5)


def test_soft_routing_blends_as_documented():
    index, parts = spread_and_point()
    states = torch.tensor([[0.5, 0.0], [0.0, 0.0], [2.0, -1.0], [8.0, 8.0]], dtype=torch.float64)
    tau = 0.1
    policy = MMDMixturePolicy([CountingExpert(0.0), CountingExpert(1.0)], index, routing="soft", temperature=tau)
    td = policy(TensorDict(observation=states.float(), batch_size=[4]))
    scores = brute_mmd(states, parts, 1.0) - brute_levels(parts, 1.0)
    w = torch.softmax(-scores / tau, -1)
    w = torch.where(w >= 1e-4, w, 0.0)
    w = w / w.sum(-1, keepdim=True)
    expected = w[:, 1]  # expert k answers k in every action dimension
    assert torch.allclose(td["action"][:, 0].double(), expected, atol=1e-4)
    assert torch.allclose(td["action"][:, 1].double(), expected, atol=1e-4)
    assert torch.equal(td[EXPERT], scores.argmin(-1))
    assert ((td["action"] > 0) & (td["action"] < 1)).any()  # a real blend somewhere


def test_pending_partition_counts_for_the_gate_but_routes_nothing():
    index, parts = spread_and_point()
    extra = torch.tensor([[6.0, 6.0], [6.2, 6.0]], dtype=torch.float64)
    index.add_partition(extra.float())  # a pending dataset: three partitions, two experts
    policy = MMDMixturePolicy([CountingExpert(0), CountingExpert(1)], index)
    states = torch.tensor([[6.1, 6.0], [0.0, 0.0]], dtype=torch.float64)
    td = policy(TensorDict(observation=states.float(), batch_size=[2]))
    mmd = brute_mmd(states, parts + [extra], 1.0)
    assert torch.allclose(td[MMD].double(), mmd.min(-1).values, atol=1e-5)  # familiar thanks to the pending data
    assert torch.equal(td[EXPERT], mmd[:, :2].argmin(-1))  # but routed among the experts only
    with pytest.raises(ValueError, match="experts"):
        MMDMixturePolicy([CountingExpert(0)], index)  # two partitions more than experts


def mmdil(**kwargs):
    args = dict(alpha=0.0, gamma=0.2, frames_per_iteration=60, progress=False)
    args.update(kwargs)
    return MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(max_depth=4), **args)


def test_min_expert_size_pends_corrections_until_enough():
    algo = mmdil(variant="paper", min_expert_size=10_000)
    records = algo.train(3)
    labels = sum(r.labels for r in records[1:])
    assert labels > 0
    assert [r.num_experts for r in records] == [1, 1, 1, 1]  # no correction set reached the minimum
    assert algo.buffer.sizes == [60, labels] and algo.buffer.index.num_partitions == 2  # labelled, in the index
    assert algo.pending == labels
    # with a reachable minimum, every expert's dataset holds at least that many pairs
    algo = mmdil(variant="paper", min_expert_size=15)
    algo.train(5)
    k = algo.policy.num_experts
    assert k >= 2 and all(n >= 15 for n in algo.buffer.sizes[1:k])
    assert len(algo.buffer) - k in (0, 1) and algo.pending == (algo.buffer.sizes[-1] if len(algo.buffer) > k else 0)


@pytest.mark.parametrize("expert_data", ["cumulative", "with_d0"])
def test_expert_support_from_earlier_data(expert_data):
    algo = mmdil(variant="paper", expert_data=expert_data)
    algo.train(3)
    assert algo.policy.num_experts >= 2
    for k in range(algo.policy.num_experts):
        parts = list(range(k + 1)) if expert_data == "cumulative" else sorted({0, k})
        data = torch.cat([algo.buffer[j] for j in parts])
        ref = DecisionTreeLearner(max_depth=4).fit(data["observation"], data["action"])
        probe = torch.cat([algo.buffer[j]["observation"] for j in range(len(algo.buffer))])
        assert torch.equal(algo.policy.experts[k].module(probe), ref.module(probe))


def test_queried_labels_keep_every_answer_and_execute_by_the_gamma_rule():
    obs = torch.zeros(4, 2)
    learner = torch.tensor([[1.0, 1.0], [0.8, 0.9], [0.5, 0.5], [0.0, 0.0]])
    td = TensorDict(observation=obs, action=learner.clone(), batch_size=[4])
    td[MMD] = torch.tensor([0.05, 0.5, 0.2, 0.9])
    out = OracleIntervention(lambda o: torch.ones(o.shape[0], 2), alpha=0.3, gamma=0.5, labels="queried")(td)
    assert out[QUERIED].tolist() == [False, True, False, True]
    assert out[LABELLED].tolist() == [False, True, False, True]  # both answers kept as data
    assert out[INTERVENED].tolist() == [False, False, False, True]  # only the mistake is taken over
    assert torch.equal(out["action"][1], learner[1])
    algo = mmdil(variant="paper", labels="queried", alpha=0.0)
    records = algo.train(2)
    assert all(r.labels == r.queries == 60 for r in records[1:])  # alpha = 0: every step asked and kept


def test_default_variant_options_and_bad_input():
    algo = mmdil()
    assert algo.options == dict(MMDIL.VARIANTS["default"])
    assert mmdil(variant="paper").options == {
        "routing": "min",
        "min_expert_size": 1,
        "expert_data": "own",
        "labels": "intervened",
    }
    assert mmdil(variant="paper", routing="soft").options["routing"] == "soft"
    for kwargs, name in [
        ({"min_expert_size": 0}, "min_expert_size"),
        ({"routing": "nearest"}, "routing"),
        ({"variant": "best"}, "variant"),
        ({"expert_data": "all"}, "expert_data"),
        ({"labels": "all"}, "labels"),
        ({"temperature": 0.0}, "temperature"),
    ]:
        with pytest.raises(ValueError, match=name):
            mmdil(**kwargs).train(0)
    index, _ = spread_and_point()
    with pytest.raises(ValueError, match="routing"):
        MMDMixturePolicy([CountingExpert(0), CountingExpert(1)], index, routing="nearest")
    with pytest.raises(ValueError, match="temperature"):
        MMDMixturePolicy([CountingExpert(0), CountingExpert(1)], index, routing="soft", temperature=-1)
    with pytest.raises(ValueError, match="labels"):
        OracleIntervention(point_oracle, labels="every")


def test_default_variant_runs_and_is_deterministic():
    a = [r.as_dict() for r in mmdil(seed=2).train(3)]
    b = [r.as_dict() for r in mmdil(seed=2).train(3)]
    assert a == b
    assert all(r["labels"] == r["interventions"] for r in a[1:])
