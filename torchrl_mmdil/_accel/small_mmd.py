"""Fast path: the exact MMD of a few CPU states (a policy step) in float64 numpy.

A query of at most ``SMALL_BATCH`` CPU states (one state per env) against an index where states x stored
rows x width is at most ``SMALL_ELEMS`` is answered state by state in float64 numpy: a few vector ops instead
of the ~30 torch dispatches of the batched path (``MMDIndex._batched_index``, the reference), which cost more
than the arithmetic at that size (past it the batched GEMM wins). Rows of the store are visited in blocks of
``SMALL_BLOCK``. The answer is the same formula as the reference (``torchrl_mmdil.mmd.mmd_from_terms``), in
float64 throughout, so it is the closer of the two to a float64 brute force.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from .. import _accel as switch

if TYPE_CHECKING:  # annotations only: mmd.py imports this module
    from ..mmd import MMDIndex

__all__ = ["SMALL_BATCH", "SMALL_BLOCK", "SMALL_ELEMS", "SmallQuery", "small_states", "small_kernel"]

SMALL_BATCH = 64
SMALL_ELEMS = 1 << 16
SMALL_BLOCK = 16384
_RSQRT2 = 1.0 / math.sqrt(2.0)


def small_states(index: MMDIndex, states: torch.Tensor) -> np.ndarray | None:
    """A few CPU states (a policy step) as a float64 ``[B, d]`` array for :class:`SmallQuery`, checked finite;
    None where the batched path answers (the switch off, other methods or devices, larger problems)."""
    d, size = states.shape[-1], states.numel()
    if not (
        switch._ENABLED
        and 0 < size <= SMALL_BATCH * d
        and size * index._bounds[-1] <= SMALL_ELEMS
        and index.method == "exact"
        and states.device.type == "cpu"
        and index.device.type == "cpu"
        and not states.requires_grad
    ):
        return None
    q = states.numpy().astype(np.float64).reshape(-1, d)  # no grad (checked): numpy() needs no detach
    if not (math.isfinite(q.sum()) or np.isfinite(q).all()):  # a finite sum: every entry finite
        raise ValueError("states contains NaN or infinite values")
    return q


def small_kernel(x: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``exp(-|x - q|^2)`` for feature columns ``x [d, n]`` and states ``q [B, d]`` -> ``[B, n]``.

    The squared differences ``[B, d, n]`` (at most ``SMALL_ELEMS`` entries) are summed over the features by
    one reduction along a non-contiguous axis, which numpy accumulates feature by feature in order (no
    pairwise split): the bits of ``sum_j (x_j - q_j)^2`` added left to right, for any B."""
    if x.shape[1] == 1:  # one stored point: numpy drops the length-1 axis and would sum the features pairwise
        return small_kernel(np.repeat(x, 2, axis=1), q)[:, :1]
    sq = np.subtract(x, q[:, :, None])
    sq *= sq
    s = np.add.reduce(sq, axis=1)
    np.negative(s, out=s)
    return np.exp(s, out=s)


class SmallQuery:
    """An index's stored points as float64 feature columns, built once per change of its data, and the
    exact ``mean_kernel`` / MMD of a few unscaled float64 states against them."""

    def __init__(self, index: MMDIndex) -> None:
        n = index._bounds[-1]
        a, b = index._affine()
        # points and queries carry a factor 1/sqrt(2), so the kernel is exp(-|x - q|^2) of them
        self.x = (index._store[:n, : index.dim].double().T * _RSQRT2).contiguous().numpy()
        self.a = (a * _RSQRT2).cpu().numpy()
        self.b = (b * _RSQRT2).cpu().numpy()
        self.bounds = np.asarray(index._bounds)
        self.sizes = np.asarray(index.sizes, dtype=np.float64)
        # a copy, not a view: pickling the index to spawned workers moves the cached tensor's storage into
        # shared memory, which would leave a view pointing at freed memory (garbage self terms)
        self.self_terms = index.self_terms.cpu().numpy().copy()
        self.num_partitions = index.num_partitions

    def mean_kernel(self, q: np.ndarray) -> np.ndarray:
        """``mean_kernel`` of at most ``SMALL_BATCH`` states ``[B, d]`` (float64, unscaled) -> ``[B, K]``.

        The states scaled as the stored points were, ``|x - q|^2`` summed feature by feature, the kernel, and
        a sum per partition (``np.add.reduceat`` over its contiguous rows). Each state's row is computed alone,
        so its answer does not depend on the other states of the batch.
        """
        q = q * self.a - self.b
        x, bounds = self.x, self.bounds
        n = bounds[-1]
        if n <= SMALL_BLOCK:  # the usual case: one block, every partition in it
            return np.add.reduceat(small_kernel(x, q), bounds[:-1], axis=1) / self.sizes
        sums = np.zeros((q.shape[0], self.num_partitions))
        for s in range(0, n, SMALL_BLOCK):
            e = min(s + SMALL_BLOCK, n)
            k0 = int(np.searchsorted(bounds, s, side="right")) - 1  # the partitions this block overlaps
            k1 = int(np.searchsorted(bounds, e, side="left"))
            starts = np.maximum(bounds[k0:k1], s) - s
            sums[:, k0:k1] += np.add.reduceat(small_kernel(x[:, s:e], q), starts, axis=1)
        return sums / self.sizes

    def index(self, q: np.ndarray) -> np.ndarray:
        """MMD of each state to each partition, ``[B, K]`` float32: ``sqrt(max(1 - 2 mk + self term, 0))``
        (``mmd_from_terms``), computed in place."""
        sq = self.mean_kernel(q)
        sq *= 2.0
        np.subtract(1.0, sq, out=sq)
        sq += self.self_terms
        np.maximum(sq, 0.0, out=sq)
        return np.sqrt(sq, out=sq).astype(np.float32)
