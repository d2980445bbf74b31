"""``DecisionTreeLearner``: the paper's learner, a scikit-learn regression tree as a torch module."""

from __future__ import annotations

import numpy as np
import torch
from sklearn.tree import DecisionTreeRegressor
from tensordict import NestedKey
from tensordict.nn import TensorDictModule
from torch import nn

from .._accel.trees import tree_predict
from .._checks import check_int
from .data import check_data, fit_data

__all__ = ["DecisionTreeLearner", "SklearnRegressorModule"]


class SklearnRegressorModule(nn.Module):
    """Wraps a fitted scikit-learn regressor as a batched ``[*B, d] -> [*B, k]`` torch module."""

    def __init__(self, estimator, action_dim: int) -> None:
        super().__init__()
        self.estimator = estimator
        self.action_dim = int(action_dim)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        if batch.numel() == 0:
            return observation.new_zeros(*batch, self.action_dim)
        x = observation.detach().reshape(-1, observation.shape[-1]).cpu().numpy().astype(np.float32, copy=False)
        y = tree_predict(self.estimator, x)  # the fast path for a fitted tree; None: the reference below
        if y is None:
            y = self.estimator.predict(x)
        y = np.asarray(y, dtype=np.float32).reshape(-1, self.action_dim)
        return torch.from_numpy(y).to(observation.device).reshape(*batch, self.action_dim)


class DecisionTreeLearner:
    """The paper's learner: a mean-squared-error ``DecisionTreeRegressor`` (multi-output).

    Example:
        >>> import torch
        >>> expert = DecisionTreeLearner(max_depth=3).fit(torch.randn(50, 4), torch.rand(50, 2))
        >>> expert.module(torch.zeros(7, 4)).shape
        torch.Size([7, 2])
    """

    def __init__(
        self,
        max_depth: int | None = None,
        min_samples_leaf: int = 1,
        random_state: int = 0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        check_int("max_depth", max_depth, 1, allow_none=True)  # 2.5 was truncated to 2
        if int(min_samples_leaf) < 1:
            raise ValueError(f"min_samples_leaf must be >= 1, got {min_samples_leaf!r}")
        self.max_depth = None if max_depth is None else int(max_depth)
        self.min_samples_leaf = int(min_samples_leaf)
        self.random_state = random_state
        self.observation_key, self.action_key = observation_key, action_key

    def fit(self, data, actions=None) -> TensorDictModule:
        """Fit on the loop's TensorDict of labelled pairs, or on ``observations [n, d]`` and ``actions [n, k]``."""
        data = fit_data(data, actions, None, self.observation_key, self.action_key)
        data = check_data(data, self.observation_key, self.action_key, flat=True)
        obs, act = data.get(self.observation_key), data.get(self.action_key)
        tree = DecisionTreeRegressor(
            max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf, random_state=self.random_state
        )
        tree.fit(obs.cpu().numpy(), act.cpu().numpy())
        return TensorDictModule(
            SklearnRegressorModule(tree, act.shape[1]), in_keys=[self.observation_key], out_keys=[self.action_key]
        )
