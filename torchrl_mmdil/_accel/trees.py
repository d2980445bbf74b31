"""Fast paths for tree experts: a fitted tree's own predict, and many trees evaluated together.

- :func:`tree_predict`: a fitted scikit-learn tree's Cython ``tree_.predict`` directly, skipping sklearn's
  per-call input validation (a third of a policy step on the car); the same numbers as ``estimator.predict``
  (the reference, taken with the switch off).
- :class:`TreeBank`: all the mixture's tree experts in one call, leaf by sklearn's own rule, so every row
  equals that tree's ``predict`` exactly; :func:`bank_actions` is what ``MMDMixturePolicy.act`` does with it,
  the same numbers as its per-expert loop (``MMDMixturePolicy._loop``, the reference).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from .. import _accel as switch

__all__ = ["TreeBank", "bank_actions", "blend", "tree_predict"]


def tree_predict(estimator: object, x: np.ndarray) -> np.ndarray | None:
    """``estimator``'s prediction for float32 ``x [N, d]`` through its fitted tree's own predict; None where the
    reference (``estimator.predict``) answers: the switch off, not a fitted tree, or another input width."""
    tree = getattr(estimator, "tree_", None)
    if tree is None or not switch._ENABLED or getattr(estimator, "n_features_in_", None) != x.shape[1]:
        return None
    return tree.predict(np.ascontiguousarray(x)).astype(np.float32)


def blend(actions: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """``[N, C, k]`` float32 expert actions and their ``[N, C]`` weights -> the soft-routed action, with the very
    float operations of the per-expert loop: a float32 running sum over experts in index order, each term
    ``float32(weight * action)`` in float64."""
    terms = (weights[:, :, None] * actions.astype(np.float64)).astype(actions.dtype)
    # the loop's sum starts at +0.0: starting at the first term instead changes at most the sign of an
    # all-zero sum, which the final + 0.0 restores
    return np.add.accumulate(terms, axis=1)[:, -1] + actions.dtype.type(0.0)


def bank_actions(bank: "TreeBank", x: np.ndarray, k: np.ndarray, weights: np.ndarray | None) -> np.ndarray:
    """The mixture's ``[N, k]`` actions for states ``x [N, d]`` (N >= 1): each row's routed tree ``k[n]``
    (``weights`` None), or the soft blend over the trees with weight on some row."""
    if weights is None:  # each row's routed tree only
        return bank.predict(x, k[:, None])[:, 0]
    used = np.flatnonzero(weights.sum(0))  # weights >= 0: a column sums to 0 only if all are 0
    if used.size == weights.shape[1]:
        return blend(bank.predict(x), weights)
    return blend(bank.predict(x, used), weights[:, used])  # a zero-weight term adds nothing to the blend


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
    def of(estimators: Sequence, action_dims: Sequence[int]) -> "TreeBank | None":
        """A bank of these fitted estimators (each of ``action_dims[i]`` outputs) if every one is a fitted tree of
        one input and output width; None otherwise."""
        if not estimators or not all(getattr(e, "tree_", None) is not None for e in estimators):
            return None
        if len({e.n_features_in_ for e in estimators}) != 1 or len(set(action_dims)) != 1:
            return None
        if any(e.tree_.n_outputs != action_dims[0] for e in estimators):
            return None
        return TreeBank(estimators, action_dims[0])
