import torch
from tensordict import TensorDict

from torchrl_mmdil import EXPERT, LEARNER_ACTION, MMD, MMDIndex, MMDMixturePolicy
from test_mmd import brute_mmd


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
