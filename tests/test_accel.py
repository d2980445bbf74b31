"""The fast paths of a policy step against their reference paths (torchrl_mmdil.set_fast_paths)."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import torchrl_mmdil
from torchrl_mmdil import (
    DecisionTreeLearner,
    EnsembleLearner,
    MLPLearner,
    MMDIndex,
    MMDMixturePolicy,
    fast_paths,
    member_actions,
)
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


@pytest.mark.parametrize("activation", ["tanh", "relu", "elu", "gelu", "silu"])
def test_stacked_mlp_ensemble_equals_its_vmap_reference(activation):
    """The fast form of an MLP ensemble (one baddbmm per layer, autograd, torch's Adam) against the base's BCLoss
    under torch.vmap: the same members to float32 rounding, in training and in answering."""
    x, y = _pairs(120)
    learner = EnsembleLearner(
        MLPLearner(num_cells=(16, 8), steps=60, batch_size=32, activation=activation, weight_decay=1e-3), members=3
    )
    with fast_paths(True):
        fast = learner.fit(x, y)
    with fast_paths(False):
        slow = learner.fit(x, y)
        slow_answers = member_actions(slow, x)
        fast_by_vmap = member_actions(fast, x)  # the fast fit's members answered under vmap
    assert torch.allclose(member_actions(fast, x), slow_answers, atol=1e-5)
    assert torch.allclose(member_actions(fast, x), fast_by_vmap, atol=1e-6)


def test_no_private_torch_api_in_the_library():
    """The library uses torch's public API only: no ``torch.ops.aten`` kernels, no underscored torch functions."""
    import pathlib
    import re

    root = pathlib.Path(torchrl_mmdil.__file__).parent
    private = re.compile(r"\btorch\.ops\.|\btorch(\.\w+)*\._[A-Za-z]|_single_tensor_adam|from torch(\.\w+)* import _")
    found = [
        f"{path.relative_to(root)}:{i}: {line.strip()}"
        for path in sorted(root.rglob("*.py"))
        for i, line in enumerate(path.read_text().splitlines(), 1)
        if private.search(line.split("#")[0])
    ]
    assert found == [], found
