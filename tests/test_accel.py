"""The fast paths of a policy step against their reference paths (torchrl_mmdil.set_fast_paths)."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch import nn

import torchrl_mmdil
from torchrl_mmdil import (
    DecisionTreeLearner,
    EnsembleLearner,
    MLPLearner,
    MMDIndex,
    MMDMixturePolicy,
    fast_paths,
    learners,
    member_actions,
)
from torchrl_mmdil._accel.mlp_fit import fit_mlp
from torchrl_mmdil._accel.small_mmd import small_states


def _mixture(routing):
    g = torch.Generator().manual_seed(0)
    centres = torch.tensor([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0]])
    index, experts = MMDIndex(bandwidth=0.8), []
    for c in centres:
        x = c + 0.4 * torch.randn(60, 2, generator=g)
        index.add_partition(x)
        experts.append(DecisionTreeLearner(max_depth=4).fit(x, torch.tanh(x @ torch.tensor([[1.0, -0.5], [0.3, 0.8]]))))
    return MMDMixturePolicy(experts, index, routing=routing)


@pytest.mark.parametrize("routing", ["min", "soft"])
def test_tree_bank_equals_the_per_expert_loop_bit_for_bit(routing):
    policy = _mixture(routing)
    states = torch.randn(200, 2, generator=torch.Generator().manual_seed(1)) * 1.5  # > 64 states: batched MMD in both
    with fast_paths(True):
        assert policy._tree_bank() is not None  # the fast path is the one compared
        fast = policy.act(states)
    with fast_paths(False):
        assert policy._tree_bank() is None
        slow = policy.act(states)
    for a, b in zip(fast, slow):
        assert torch.equal(a, b)


def test_a_policy_step_agrees_to_float32_precision():
    # a few states: the float64 numpy MMD (fast) against the batched float32 GEMM (reference)
    policy = _mixture("soft")
    states = torch.tensor([[0.1, 0.2], [1.9, -0.1], [0.3, 1.7]])
    with fast_paths(True):
        assert small_states(policy.index, states) is not None  # the float64 few-states path answers
        fast = policy.act(states)
    with fast_paths(False):
        slow = policy.act(states)
        assert torch.equal(policy.index.index(states), policy.index._batched_index(states))
    torch.testing.assert_close(fast[2], slow[2], rtol=1e-5, atol=1e-6)  # familiarity
    assert torch.equal(fast[1], slow[1])  # the same routing
    torch.testing.assert_close(fast[0], slow[0], rtol=1e-5, atol=1e-6)


def test_sklearn_module_equals_estimator_predict_bit_for_bit():
    x = torch.randn(100, 3, generator=torch.Generator().manual_seed(2))
    module = DecisionTreeLearner(max_depth=5).fit(x, torch.sin(x[:, :2])).module
    with fast_paths(True):
        fast = module(x)
    with fast_paths(False):
        slow = module(x)
    want = np.asarray(module.estimator.predict(x.numpy()), dtype=np.float32)
    assert torch.equal(fast, slow) and np.array_equal(slow.numpy(), want)


@pytest.mark.processes
def test_the_switch_reaches_worker_processes_and_refuses_non_bools():
    code = "import torchrl_mmdil; print(torchrl_mmdil.fast_paths_enabled())"
    with fast_paths(False):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ))
        assert out.stdout.strip() == "False"
    with fast_paths(True):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ))
        assert out.stdout.strip() == "True"
    with pytest.raises(ValueError, match="enabled"):
        torchrl_mmdil.set_fast_paths("no")


# --- the MLP learners' fit: Adam with the backward pass written out (_accel.mlp_fit) against autograd ---


def _pairs(n, d=6, k=3, seed=3):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g)
    return x, torch.tanh(x[:, :k] - 0.5 * x[:, k : 2 * k])


def _weights(module):
    return [p.detach().clone() for p in module.parameters()]


def _fit_both(learner, x, y, monkeypatch, **kw):
    """The fit with the fast path and with the reference; fails unless the fast path trained the first."""
    answers = []
    for name in ("fit_mlp", "fit_stacked"):
        real = getattr(learners, name)

        def recorded(*a, _real=real, **k):
            answers.append(_real(*a, **k))
            return answers[-1]

        monkeypatch.setattr(learners, name, recorded)
    with fast_paths(True):
        fast = learner.fit(x, y, **kw)
    assert answers and all(answers), "the fast path did not run"
    answers.clear()
    with fast_paths(False):
        slow = learner.fit(x, y, **kw)
    assert answers and not any(answers)
    return fast, slow


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu", "gelu", "silu"])
@pytest.mark.parametrize("n", [40, 300])  # fewer rows than a minibatch (whole-data steps), and more
def test_mlp_fit_equals_autograd_adam_bit_for_bit(activation, n, monkeypatch):
    x, y = _pairs(n)
    learner = MLPLearner(num_cells=(16, 8), steps=60, batch_size=128, activation=activation, weight_decay=1e-3)
    fast, slow = _fit_both(learner, x, y, monkeypatch)
    assert all(torch.equal(a, b) for a, b in zip(_weights(fast), _weights(slow)))
    assert torch.equal(fast.module(x), slow.module(x))
    untrained = learner._net(x.shape[1], y.shape[1], learner.seed)  # and training moved the weights
    assert not torch.equal(_weights(untrained)[0], _weights(fast)[0])


def test_mlp_fit_modes_equal_their_reference_bit_for_bit(monkeypatch):
    x, y = _pairs(200)
    groups = torch.repeat_interleave(torch.arange(4), 50)
    cases = [
        (MLPLearner(epochs=3, batch_size=64), {}),  # epochs mode (a short last minibatch each epoch)
        (MLPLearner(steps=40, intervention_weight="balanced"), {"groups": groups}),  # drawn by weight
        (MLPLearner(num_cells=(), steps=30), {}),  # no hidden layer: one Linear
    ]
    warm = MLPLearner(steps=30, warm_start=True)
    cases.append((warm, {"init": warm.fit(x[:100], y[:100])}))
    for learner, kw in cases:
        fast, slow = _fit_both(learner, x, y, monkeypatch, **kw)
        assert all(torch.equal(a, b) for a, b in zip(_weights(fast), _weights(slow))), learner


def test_batched_ensemble_fit_equals_its_autograd_reference_bit_for_bit(monkeypatch):
    x, y = _pairs(150)
    for activation in ("tanh", "gelu"):
        ens = EnsembleLearner(MLPLearner(num_cells=(16, 16), steps=50, activation=activation), members=3)
        fast, slow = _fit_both(ens, x, y, monkeypatch)
        assert all(torch.equal(a, b) for a, b in zip(_weights(fast), _weights(slow)))
        assert torch.equal(member_actions(fast, x), member_actions(slow, x))


class _Subclass(nn.Sequential):
    def forward(self, x):
        return super().forward(x) * 2


def _frozen(net):
    net[0].weight.requires_grad_(False)
    return net


def _hooked(net):
    net[2].register_forward_hook(lambda module, args, out: out * 2)
    return net


def _strided(net):
    net[0].weight = nn.Parameter(torch.randn(6, 8).t())  # [8, 6], column-major
    return net


def test_mlp_fast_fit_declines_what_it_does_not_cover():
    x, y = _pairs(50)
    shared = nn.Linear(6, 6)
    y = torch.cat([y, y], 1)  # 6-D targets: the shared-layer net answers 6
    batches = [torch.arange(50)]
    with fast_paths(True):
        assert fit_mlp(nn.Sequential(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 6)), x, y, batches, 1e-3, 0.0)
        for net in (
            nn.Sequential(nn.Linear(6, 8), nn.LayerNorm(8), nn.Linear(8, 3)),  # not an activation
            nn.Sequential(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 8), nn.ReLU(), nn.Linear(8, 3)),  # mixed
            nn.Sequential(nn.Linear(6, 8), nn.Tanh()),  # an activated last layer
            nn.Sequential(nn.Linear(6, 8, bias=False), nn.Tanh(), nn.Linear(8, 3)),  # no bias
            nn.Linear(6, 3),  # not a sequential
            _Subclass(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 3)),  # a subclass may have its own forward
            _frozen(nn.Sequential(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 3))),  # a frozen layer
            nn.Sequential(shared, nn.Tanh(), shared),  # one layer twice
            _hooked(nn.Sequential(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 3))),  # a forward hook
            _strided(nn.Sequential(nn.Linear(6, 8), nn.Tanh(), nn.Linear(8, 3))),  # a non-contiguous weight
        ):
            before = _weights(net)
            assert not fit_mlp(net, x, y, batches, 1e-3, 0.0), net
            assert all(torch.equal(a, b) for a, b in zip(before, _weights(net)))  # nothing trained
    with fast_paths(False):
        assert not fit_mlp(nn.Sequential(nn.Linear(6, 3)), x, y, batches, 1e-3, 0.0)
