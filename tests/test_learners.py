import pytest
import torch
from tensordict import TensorDict

from torchrl_mmdil import DecisionTreeLearner, MLPLearner


def test_tree_interpolates_distinct_points_and_respects_depth():
    x = torch.randn(64, 3)
    y = torch.stack([x[:, 0] ** 2, x[:, 1] - x[:, 2]], -1)
    full = DecisionTreeLearner().fit(x, y)
    assert torch.allclose(full.module(x), y, atol=1e-6)
    stump = DecisionTreeLearner(max_depth=1).fit(x, y)
    assert stump.module(x).unique(dim=0).shape[0] <= 2
    assert stump.module.estimator.get_depth() == 1
    td = full(TensorDict(observation=x[:5], batch_size=[5]))
    assert torch.allclose(td["action"], y[:5], atol=1e-6)
    assert full.module(torch.zeros(2, 7, 3)).shape == (2, 7, 2)


def test_mlp_fits_a_linear_map():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(512, 4, generator=g)
    w = torch.randn(4, 2, generator=g)
    y = x @ w + 3.0
    model = MLPLearner(epochs=150, lr=3e-3, seed=0).fit(x, y)
    mse = (model.module(x) - y).pow(2).mean().item()
    assert mse < 0.02 * y.var().item()
    again = MLPLearner(epochs=150, lr=3e-3, seed=0).fit(x, y)
    assert torch.equal(again.module(x), model.module(x))  # seeded


@pytest.mark.parametrize("learner", [DecisionTreeLearner(), MLPLearner(epochs=1)])
def test_bad_training_data_raises(learner):
    with pytest.raises(ValueError, match="empty"):
        learner.fit(torch.zeros(0, 3), torch.zeros(0, 2))
    with pytest.raises(ValueError, match="length"):
        learner.fit(torch.zeros(4, 3), torch.zeros(3, 2))
    with pytest.raises(ValueError, match="NaN"):
        learner.fit(torch.full((2, 3), float("nan")), torch.zeros(2, 2))


def test_bad_hyperparameters_raise():
    with pytest.raises(ValueError, match="max_depth"):
        DecisionTreeLearner(max_depth=0)
    with pytest.raises(ValueError, match="epochs"):
        MLPLearner(epochs=0)
    with pytest.raises(ValueError, match="lr"):
        MLPLearner(lr=0)


def test_fast_tree_path_equals_sklearn_predict():
    x = torch.randn(200, 4)
    y = torch.stack([x[:, 0].sin(), x[:, 1] * x[:, 2]], -1)
    for depth in (2, None):
        expert = DecisionTreeLearner(max_depth=depth).fit(x, y)
        q = torch.randn(50, 4)
        ref = expert.module.estimator.predict(q.numpy())
        assert torch.equal(expert.module(q), torch.as_tensor(ref, dtype=torch.float32))
    one_out = DecisionTreeLearner().fit(x, y[:, :1])
    assert torch.allclose(
        one_out.module(q)[:, 0], torch.as_tensor(one_out.module.estimator.predict(q.numpy()), dtype=torch.float32)
    )
