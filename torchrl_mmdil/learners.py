"""Train(D): supervised learners that turn (observation, action) pairs into an expert module."""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np
import torch
from sklearn.tree import DecisionTreeRegressor
from tensordict import NestedKey
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP

from ._accel.trees import TreeBank, tree_predict  # TreeBank: importable from here, as before

__all__ = ["DecisionTreeLearner", "Learner", "MLPLearner", "SklearnRegressorModule", "TreeBank"]


class Learner(Protocol):
    """Train(D): what a loop needs of a learner. ``fit`` turns ``[n, d]`` observations and ``[n, k]`` actions into
    an expert: a TensorDictModule reading the loop's ``observation_key`` and writing its ``action_key`` (or a
    callable ``observation -> action``). A learner with ``observation_key`` / ``action_key`` attributes is given
    the loop's keys (a copy)."""

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> TensorDictModuleBase | Callable: ...


def _check_pairs(observations, actions) -> tuple[torch.Tensor, torch.Tensor]:
    obs, act = torch.as_tensor(observations, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
    if obs.ndim != 2 or act.ndim != 2:
        raise ValueError(
            f"observations and actions must be [n, d] and [n, k], got {tuple(obs.shape)} and {tuple(act.shape)}"
        )
    if obs.shape[0] != act.shape[0]:
        raise ValueError(f"observations ({obs.shape[0]}) and actions ({act.shape[0]}) differ in length")
    if obs.shape[0] == 0:
        raise ValueError("observations is empty: Train(D) needs at least one pair")
    if not (torch.isfinite(obs).all() and torch.isfinite(act).all()):
        raise ValueError("observations or actions contain NaN or infinite values")
    return obs, act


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
        if max_depth is not None and int(max_depth) < 1:
            raise ValueError(f"max_depth must be >= 1 or None, got {max_depth!r}")
        if int(min_samples_leaf) < 1:
            raise ValueError(f"min_samples_leaf must be >= 1, got {min_samples_leaf!r}")
        self.max_depth = None if max_depth is None else int(max_depth)
        self.min_samples_leaf = int(min_samples_leaf)
        self.random_state = random_state
        self.observation_key, self.action_key = observation_key, action_key

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> TensorDictModule:
        obs, act = _check_pairs(observations, actions)
        tree = DecisionTreeRegressor(
            max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf, random_state=self.random_state
        )
        tree.fit(obs.numpy(), act.numpy())
        return TensorDictModule(
            SklearnRegressorModule(tree, act.shape[1]), in_keys=[self.observation_key], out_keys=[self.action_key]
        )


class _Standardised(nn.Module):
    def __init__(self, net: nn.Module, x_mean, x_std, y_mean, y_std) -> None:
        super().__init__()
        self.net = net
        for name, v in (("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean), ("y_std", y_std)):
            self.register_buffer(name, v)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        observation = observation.to(self.x_mean.dtype)  # float64 observations (Meta-World) meet float32 weights
        return self.net((observation - self.x_mean) / self.x_std) * self.y_std + self.y_mean


class MLPLearner:
    """An MLP (``torchrl.modules.MLP``) fitted with MSE and Adam on standardised inputs and targets.

    Example:
        >>> import torch
        >>> expert = MLPLearner(epochs=5).fit(torch.randn(64, 4), torch.rand(64, 2))
        >>> expert.module(torch.zeros(3, 4)).shape
        torch.Size([3, 2])
    """

    def __init__(
        self,
        num_cells: tuple[int, ...] = (64, 64),
        epochs: int = 200,
        lr: float = 1e-3,
        batch_size: int = 256,
        weight_decay: float = 0.0,
        seed: int = 0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        for name, v in (("epochs", epochs), ("batch_size", batch_size)):
            if int(v) < 1:
                raise ValueError(f"{name} must be >= 1, got {v!r}")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr!r}")
        self.num_cells, self.epochs, self.lr = tuple(num_cells), int(epochs), float(lr)
        self.batch_size, self.weight_decay, self.seed = int(batch_size), float(weight_decay), int(seed)
        self.observation_key, self.action_key = observation_key, action_key

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> TensorDictModule:
        obs, act = _check_pairs(observations, actions)
        g = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng():
            torch.manual_seed(self.seed)
            net = MLP(
                in_features=obs.shape[1],
                out_features=act.shape[1],
                num_cells=list(self.num_cells),
                activation_class=nn.Tanh,
            )
        std = lambda x: (
            torch.where(x.std(0) > 1e-8, x.std(0), torch.ones(x.shape[1])) if x.shape[0] > 1 else torch.ones(x.shape[1])
        )  # noqa: E731
        model = _Standardised(net, obs.mean(0), std(obs), act.mean(0), std(act))
        opt = torch.optim.Adam(net.parameters(), lr=self.lr, weight_decay=self.weight_decay)
        xs, ys = (obs - model.x_mean) / model.x_std, (act - model.y_mean) / model.y_std
        n = obs.shape[0]
        for _ in range(self.epochs):
            perm = torch.randperm(n, generator=g)
            for s in range(0, n, self.batch_size):
                idx = perm[s : s + self.batch_size]
                loss = nn.functional.mse_loss(net(xs[idx]), ys[idx])
                opt.zero_grad()
                loss.backward()
                opt.step()
        model.eval().requires_grad_(False)
        return TensorDictModule(model, in_keys=[self.observation_key], out_keys=[self.action_key])
