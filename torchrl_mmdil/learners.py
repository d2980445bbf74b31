"""Train(D): supervised learners that turn (observation, action) pairs into an expert module."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from sklearn.tree import DecisionTreeRegressor
from tensordict import NestedKey
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP

from . import _accel

__all__ = ["DecisionTreeLearner", "MLPLearner", "SklearnRegressorModule", "TreeBank"]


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
        tree = getattr(self.estimator, "tree_", None)
        if tree is not None and _accel._ENABLED and getattr(self.estimator, "n_features_in_", None) == x.shape[1]:
            # a fitted tree: its Cython predict directly, skipping sklearn's per-call input validation
            # (a third of a policy step on the car); same numbers as estimator.predict
            y = tree.predict(np.ascontiguousarray(x)).astype(np.float32).reshape(-1, self.action_dim)
        else:
            y = np.asarray(self.estimator.predict(x), dtype=np.float32).reshape(-1, self.action_dim)
        return torch.from_numpy(y).to(observation.device).reshape(*batch, self.action_dim)


class TreeBank:
    """Many fitted scikit-learn regression trees evaluated together: ``[N, d] -> [N, K, k]`` in a handful of
    numpy ops instead of K predict calls. Each tree's leaf is found by sklearn's own rule (``x[feature] <=
    threshold``, the float32 input compared in float64), so every row equals that tree's ``predict`` exactly.

    Two ways to find the leaves, chosen per call by size: for a few states of few features (a policy step)
    every leaf of every tree is a box ``lo < x <= hi`` (the thresholds on its path) and a comparison per
    feature against all boxes finds each tree's leaf; otherwise a level-by-level walk down all K trees at once.
    """

    #: the box test runs when N * (leaves of all trees) * d is at most this many comparisons
    box_elems = 1 << 16

    def __init__(self, estimators: Sequence, action_dim: int) -> None:
        trees = [e.tree_ for e in estimators]
        k, m = len(trees), max(t.node_count for t in trees)
        # tree i's node j is flat node i * m + j; its children are flat entries 2 * (i * m + j) + (0 left, 1 right)
        feature = np.zeros((k, m), dtype=np.int64)
        threshold = np.zeros((k, m), dtype=np.float64)
        child = np.zeros((k, m, 2), dtype=np.int64)  # a leaf (and padding) points to itself
        value = np.zeros((k, m, int(action_dim)), dtype=np.float32)
        own = np.arange(m)
        for i, t in enumerate(trees):
            n = t.node_count
            leaf = t.children_left == -1
            feature[i, :n] = np.where(leaf, 0, t.feature)
            threshold[i, :n] = t.threshold
            child[i, :, 0] = child[i, :, 1] = own
            child[i, :n, 0] = np.where(leaf, own[:n], t.children_left)
            child[i, :n, 1] = np.where(leaf, own[:n], t.children_right)
            value[i, :n] = t.value[:, :, 0].reshape(n, -1)  # float32: each tree's predict, as SklearnRegressorModule
        offset = (np.arange(k) * m)[:, None, None]
        self.feature, self.threshold = feature.ravel(), threshold.ravel()
        self.child = (child + offset).ravel()  # flat node ids
        self.value = value.reshape(k * m, -1)
        self.roots = np.arange(k) * m
        self.depth = max(t.max_depth for t in trees)
        self._leaf_boxes(trees, m, estimators[0].n_features_in_)

    def _leaf_boxes(self, trees, m: int, d: int) -> None:
        """Every leaf's box: x reaches leaf j iff ``lo[j] < x <= hi[j]`` in every feature (left is ``<=``)."""
        real_leaf = np.zeros(self.feature.size, dtype=bool)
        for i, t in enumerate(trees):
            real_leaf[i * m : i * m + t.node_count] = t.children_left == -1
        lo = np.full((self.feature.size, d), -np.inf)
        hi = np.full((self.feature.size, d), np.inf)
        frontier = self.roots
        while frontier.size:  # one tree level per pass, all trees at once
            node = frontier[~real_leaf[frontier]]
            f, t = self.feature[node], self.threshold[node]
            left, right = self.child[2 * node], self.child[2 * node + 1]
            lo[left], hi[left], lo[right], hi[right] = lo[node], hi[node], lo[node], hi[node]
            hi[left, f] = np.minimum(hi[node, f], t)
            lo[right, f] = np.maximum(lo[node, f], t)
            frontier = np.concatenate([left, right])
        self.leaves = np.flatnonzero(real_leaf)  # flat node ids, tree by tree
        self.leaf_lo, self.leaf_hi = lo[self.leaves].T.copy(), hi[self.leaves].T.copy()  # [d, L]: a row per feature

    def predict(self, x: np.ndarray, trees: np.ndarray | None = None) -> np.ndarray:
        """``[N, d]`` numpy -> ``[N, C, k]`` float32: entry ``(n, c)`` is tree ``trees[n, c]``'s ``predict(x[n])``.

        ``trees``: an int array broadcastable to ``[N, C]`` (``[C]``: the same trees for every row; ``[N, 1]``:
        one tree per row, e.g. the routed expert); None for all K trees."""
        x = np.asarray(x, dtype=np.float32).astype(np.float64)
        n, d = x.shape
        k = self.roots.size
        if d <= self.depth and n * self.leaves.size * d <= self.box_elems:  # 3 d box ops beat ~5 per level
            inside = (x[:, :1] > self.leaf_lo[0]) & (x[:, :1] <= self.leaf_hi[0])  # [N, L]
            for j in range(1, d):
                inside &= x[:, j : j + 1] > self.leaf_lo[j]
                inside &= x[:, j : j + 1] <= self.leaf_hi[j]
            rows, cols = np.nonzero(inside)
            if rows.size == n * k:  # one leaf per tree and row, in tree order (always, for finite x)
                node = self.leaves[cols].reshape(n, k)
                if trees is not None:  # entry (n, c) of node[n, trees[n, c]], as one take from the flat array
                    node = node.ravel().take((np.arange(n) * k)[:, None] + np.asarray(trees))
                return self.value[node]
        roots = self.roots if trees is None else self.roots[np.asarray(trees)]
        node = np.broadcast_to(roots, (n, roots.shape[-1]))
        xf = x.ravel()
        base = (np.arange(n) * d)[:, None] if n > 1 else 0  # row n's features start at n * d of xf
        for _ in range(self.depth):
            right = xf.take(self.feature.take(node) + base) > self.threshold.take(node)
            node = self.child.take(node + node + right)
        return self.value[node]

    def __call__(self, observation: torch.Tensor) -> torch.Tensor:
        x = observation.detach().reshape(-1, observation.shape[-1]).cpu().numpy()
        return torch.from_numpy(self.predict(x)).to(observation.device)

    @staticmethod
    def of(modules: Sequence) -> "TreeBank | None":
        """A bank of these expert modules if every one is a fitted tree of one input and output width."""
        est = [getattr(m, "estimator", None) for m in modules]
        if not est or not all(
            isinstance(m, SklearnRegressorModule) and getattr(e, "tree_", None) is not None
            for m, e in zip(modules, est)
        ):
            return None
        if len({e.n_features_in_ for e in est}) != 1 or len({m.action_dim for m in modules}) != 1:
            return None
        if any(e.tree_.n_outputs != modules[0].action_dim for e in est):
            return None
        return TreeBank(est, modules[0].action_dim)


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

    def fit(self, observations, actions) -> TensorDictModule:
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

    def fit(self, observations, actions) -> TensorDictModule:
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
