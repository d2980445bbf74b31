import numpy as np
import pytest
import torch
from tensordict import TensorDict
from test_mmd import brute_mmd

from torchrl_mmdil import EXPERT, LEARNER_ACTION, MMD, MMDIndex, MMDMixturePolicy


class CountingExpert:
    """Returns a constant action, records the batch sizes it was called with."""

    def __init__(self, value):
        self.value, self.calls = value, []

    def __call__(self, obs):
        self.calls.append(obs.shape[0])
        return torch.full((obs.shape[0], 2), float(self.value))


def test_routes_to_argmin_and_runs_each_expert_once():
    g = torch.Generator().manual_seed(0)
    parts = [torch.randn(30, 3, generator=g, dtype=torch.float64) + 3.0 * k for k in range(3)]
    index = MMDIndex(bandwidth=1.0, standardize=False)
    for p in parts:
        index.add_partition(p.float())
    experts = [CountingExpert(k) for k in range(3)]
    policy = MMDMixturePolicy(experts, index)
    obs = torch.randn(40, 3, generator=g, dtype=torch.float64) * 2 + 3.0
    td = policy(TensorDict(observation=obs.float(), batch_size=[40]))
    mmd = brute_mmd(obs, parts, 1.0)
    k_star = mmd.argmin(-1)
    assert torch.equal(td[EXPERT], k_star)
    assert torch.allclose(td[MMD].double(), mmd.min(-1).values, atol=1e-5)
    assert torch.equal(td["action"][:, 0], k_star.float())
    assert torch.equal(td[LEARNER_ACTION], td["action"])
    for k, e in enumerate(experts):
        n = int((k_star == k).sum())
        assert e.calls == ([n] if n else [])


def test_batch_dims_and_prefix():
    index = MMDIndex(bandwidth=1.0, standardize=False)
    index.add_partition(torch.zeros(5, 2))
    index.add_partition(torch.full((5, 2), 10.0))
    policy = MMDMixturePolicy([CountingExpert(0), CountingExpert(1)], index)
    obs = torch.tensor([[[0.0, 0.0], [10.0, 10.0]], [[9.0, 9.0], [0.5, 0.0]]])
    td = policy(TensorDict(observation=obs, batch_size=[2, 2]))
    assert td["action"].shape == (2, 2, 2)
    assert td[EXPERT].tolist() == [[0, 1], [1, 0]]
    only_first = policy.prefix(1)
    assert only_first(TensorDict(observation=obs, batch_size=[2, 2]))[EXPERT].eq(0).all()


def test_mismatched_experts_raise():
    import pytest

    index = MMDIndex()
    index.add_partition(torch.randn(4, 2))
    with pytest.raises(ValueError, match="experts"):
        MMDMixturePolicy([], index)
    with pytest.raises(ValueError, match="experts"):
        MMDMixturePolicy([CountingExpert(0), CountingExpert(1)], index)
    policy = MMDMixturePolicy([CountingExpert(0)], index)
    with pytest.raises(ValueError, match="partition"):
        policy.add_expert(CountingExpert(1))


@pytest.mark.parametrize("routing", ["soft", "min", "calibrated"])
@pytest.mark.parametrize("max_depth", [3, None])
@pytest.mark.parametrize("search", ["boxes", "walk"])
def test_tree_bank_gives_the_per_expert_loop_bit_for_bit(routing, max_depth, search, monkeypatch):
    """All-tree mixtures run their experts in one TreeBank call (leaf boxes or a level walk); actions equal
    the per-expert loop's (each tree's own predict, blended in expert order) exactly, on states near and
    far from the data."""
    from torchrl_mmdil import DecisionTreeLearner, MMDIndex, MMDMixturePolicy
    from torchrl_mmdil._accel.trees import TreeBank

    monkeypatch.setattr(TreeBank, "box_elems", 1 << 40 if search == "boxes" else 0)

    g = torch.Generator().manual_seed(0)
    index, experts = MMDIndex(), []
    learner = DecisionTreeLearner(max_depth=max_depth)
    for k in range(12):
        x = torch.randn(30 if k == 0 else 4, 3, generator=g) * (1 + k / 4) + 0.3 * k
        y = torch.stack([torch.sin(x).sum(-1), x[:, 0] * x[:, 1]], -1)
        index.add_partition(x)
        experts.append(learner.fit(x, y))
    obs = torch.cat([torch.randn(200, 3, generator=g) * 2, torch.randn(5, 3, generator=g) * 50])
    policy = MMDMixturePolicy(experts, index, routing=routing, temperature=0.5)
    assert policy._tree_bank() is not None
    fast, k_fast, _ = policy.act(obs)
    policy._bank = None  # the per-expert loop
    slow, k_slow, _ = policy.act(obs)
    assert torch.equal(k_fast, k_slow)
    assert fast.dtype == slow.dtype and torch.equal(fast, slow)
    # each tree of the bank is that tree's own predict
    few = torch.cat([obs[:20], obs[-5:]])  # a batch small enough for the index's few-states path
    few_a, few_k, _ = policy.act(few)
    assert torch.allclose(few_a, torch.cat([fast[:20], fast[-5:]]), atol=1e-5)  # the batched MMD rounds apart
    for i in range(0, len(few), 4):  # one state at a time, as a policy step: the same bits as in its batch
        one, k_one, _ = policy.act(few[i])
        assert torch.equal(one, few_a[i]) and int(k_one) == int(few_k[i])
    bank = TreeBank([e.module.estimator for e in experts], 2)
    per_tree = torch.stack(
        [torch.as_tensor(e.module.estimator.predict(obs.numpy()), dtype=torch.float32) for e in experts], 1
    )
    assert torch.equal(bank(obs), per_tree)
    x = obs.numpy()
    routed = np.arange(len(obs)) % len(experts)  # one tree per row
    assert np.array_equal(bank.predict(x, routed[:, None])[:, 0], per_tree.numpy()[np.arange(len(obs)), routed])
    some = np.array([1, 4, 11])  # the same trees for every row
    assert np.array_equal(bank.predict(x, some), per_tree.numpy()[:, some])


def test_tree_bank_is_not_used_for_other_experts():
    from torchrl_mmdil import DecisionTreeLearner, MMDIndex, MMDMixturePolicy

    index = MMDIndex()
    x = torch.randn(20, 2)
    index.add_partition(x)
    index.add_partition(x + 3)
    tree = DecisionTreeLearner(max_depth=2).fit(x, x[:, :1])
    policy = MMDMixturePolicy([tree, lambda o: o[..., :1] * 0], index, routing="soft")
    assert policy._tree_bank() is None
    assert policy.act(torch.randn(7, 2))[0].shape == (7, 1)


class _TwoOutputs(torch.nn.Module):
    def forward(self, observation):
        return observation[..., :1] * 2, observation.sum(-1, keepdim=True)


def test_a_used_mixture_pickles_without_its_caches():
    """A mixture keeps per-expert call paths and a tree bank once used; pickling (to collector workers,
    torch.save) leaves them out, and the copy rebuilds them and acts the same."""
    import pickle

    from tensordict.nn import TensorDictModule

    from torchrl_mmdil import DecisionTreeLearner

    index = MMDIndex()
    x = torch.randn(30, 2)
    index.add_partition(x)
    index.add_partition(x + 3)
    odd = TensorDictModule(
        _TwoOutputs(), in_keys=["observation"], out_keys=["action", "extra"]
    )  # not obs -> action only
    policy = MMDMixturePolicy(
        [DecisionTreeLearner(max_depth=2).fit(x, x[:, :1]), odd], index, routing="soft", temperature=1.0
    )
    obs = torch.randn(5, 2) + 1.5
    before = policy.act(obs)
    copy = pickle.loads(pickle.dumps(policy))
    assert policy._fns and copy._fns == {} and copy._levels_of is None  # used caches stay behind, empty ones come
    after = copy.act(obs)
    assert all(torch.equal(a, b) for a, b in zip(before, after))


def test_overhead_benchmark_floor_writes_exactly_the_chains_keys():
    """benchmarks/collector_overhead.py's "keys only" floor must carry what the chain carries, or its
    ratio is not the chain's floor."""
    import importlib.util
    import pathlib

    from tensordict.nn import TensorDictSequential
    from torchrl.envs import GymEnv

    import mmdil_envs
    from torchrl_mmdil import OracleIntervention

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "collector_overhead.py"
    spec = importlib.util.spec_from_file_location("collector_overhead", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    experts, index = bench.build(3)
    chain = TensorDictSequential(
        MMDMixturePolicy(experts, index, routing="soft"),
        OracleIntervention(mmdil_envs.car_oracle, alpha=0.3, gamma=0.1),
    )
    keys = TensorDictSequential(experts[0], bench._ContractKeys())
    env = GymEnv("mmdil/CarPedal-v0")
    a, b = env.rollout(5, chain), env.rollout(5, keys)
    env.close()
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    assert all(a.get(k).dtype == b.get(k).dtype and a.get(k).shape == b.get(k).shape for k in a.keys(True, True))


@pytest.mark.parametrize("experts", ["one tree", "trees", "callables"])
@pytest.mark.parametrize("batch", [(), (3,), (2, 2), (2, 0)])
@pytest.mark.parametrize("routing", ["min", "soft"])
def test_every_path_keeps_the_batch_shape_and_the_rows_of_a_flat_call(experts, batch, routing):
    """A policy step of one state (batch ``()``), a batched env's row of states, nested batches and an empty
    batch: each key has the batch's shape and each row the answer the same state gets in a flat batch."""
    from torchrl_mmdil import DecisionTreeLearner

    g = torch.Generator().manual_seed(1)
    parts = [torch.randn(30, 3, generator=g), torch.randn(12, 3, generator=g) + 1.5]
    index = MMDIndex()
    for p in parts:
        index.add_partition(p)
    if experts == "callables":
        modules = [CountingExpert(0), CountingExpert(1)]
    else:
        learner = DecisionTreeLearner(max_depth=3)
        modules = [learner.fit(p, torch.randn(len(p), 2, generator=g)) for p in parts]
    if experts == "one tree":
        modules, index = modules[:1], index.prefix(1)
    policy = MMDMixturePolicy(modules, index, routing=routing)
    obs = torch.randn(*batch, 3, generator=g) + 0.7
    td = policy(TensorDict(observation=obs, batch_size=list(batch)))
    flat = policy(TensorDict(observation=obs.reshape(-1, 3), batch_size=[obs.reshape(-1, 3).shape[0]]))
    for key, width in (("action", (2,)), (LEARNER_ACTION, (2,)), (EXPERT, ()), (MMD, ())):
        assert td[key].shape == (*batch, *width), key
        assert torch.equal(td[key].reshape(-1, *width), flat[key]), key
