"""MMD between single states and a growing collection of datasets (the hot path of MMD-IL).

    MMD(s, D) = sqrt( k(s,s) - (2/n) sum_{x in D} k(s,x) + (1/n^2) sum_{x,x' in D} k(x,x') )

with the Gaussian kernel k(x, y) = exp(-||x - y||^2 / (2 sigma^2)), so k(s,s) = 1 and MMD is in [0, sqrt 2].
The last term depends on D alone and is kept per partition (updated in O(n d) when points are appended);
a query batch costs one pass over the concatenated data and a segment sum per partition (``exact``), or
a constant per query with ``nystrom`` landmarks / random Fourier features (``rff``).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Sequence

import numpy as np
import torch

from ._accel.small_mmd import SmallQuery, small_states
from ._checks import check_int, is_integer, is_real

__all__ = ["MMDIndex", "gaussian_kernel", "median_heuristic", "mmd_from_terms"]

_METHODS = ("exact", "nystrom", "rff")
_PRECISIONS = ("float32", "float64")
#: the usable bandwidths (the units of the scaled states): outside, the float32 rows x / sigma overflow or every kernel is 1
MIN_BANDWIDTH, MAX_BANDWIDTH = 1e-12, 1e12
# A kernel block holds at most this many entries (16 MiB float32, 32 MiB for its float64 prefix sum): memory stays bounded for any m and B.
_BLOCK_ELEMS = 1 << 22
_MEDIAN_MAX_PAIRS = 20_000
_LEVEL_SAMPLE = 1024
_SYMMETRIC_MIN_ROWS = 8192  # self terms of larger partitions use the kernel's symmetry (half the work)
_SYMMETRIC_BLOCK = 4096


def gaussian_kernel(x: torch.Tensor, y: torch.Tensor, bandwidth: float) -> torch.Tensor:
    """Gaussian kernel matrix ``exp(-||x_i - y_j||^2 / (2 bandwidth^2))`` of ``[n, d]`` and ``[m, d]``."""
    return torch.exp(-torch.cdist(x, y).pow(2) / (2.0 * bandwidth**2))


def median_heuristic(
    x: torch.Tensor,
    max_pairs: int = _MEDIAN_MAX_PAIRS,
    generator: torch.Generator | None = None,
    min_distance: float = 1e-3,
) -> float:
    """Median Euclidean distance between pairs of points of ``x`` ``[n, d]``, near-duplicates ignored.

    All ``n(n-1)/2`` pairs are used when there are at most ``max_pairs`` of them, otherwise ``max_pairs``
    random pairs ``(i, j), i != j`` drawn with ``generator``. Pairs closer than ``min_distance`` are left
    out: a demonstration that holds a set-point (the car at 7 m/s for 85 of 100 steps) is mostly repeated
    states, and their ~0 distances would otherwise make the median, hence the bandwidth, vanish.
    Returns 1.0 when no pair is left.
    """
    n = x.shape[0]
    if n < 2:
        return 1.0
    x = x.double()
    if n * (n - 1) // 2 <= max_pairs:
        i, j = torch.triu_indices(n, n, offset=1, device=x.device)
    else:
        i = torch.randint(0, n, (max_pairs,), generator=generator, device="cpu").to(x.device)
        j = torch.randint(0, n - 1, (max_pairs,), generator=generator, device="cpu").to(x.device)
        j = j + (j >= i).long()  # j != i, uniform over the others
    dist = (x[i] - x[j]).norm(dim=-1)
    dist = dist[dist > min_distance]
    return dist.median().item() if dist.numel() else 1.0


def _as_states(states, name: str, dim: int | None) -> torch.Tensor:
    if not isinstance(states, torch.Tensor):
        states = torch.as_tensor(states)
    if states.ndim < 1:
        raise ValueError(f"{name} must have shape [*B, d], got a scalar")
    if dim is not None and states.shape[-1] != dim:
        raise ValueError(f"{name} has width {states.shape[-1]}, the index holds states of width {dim}")
    return states


def _check_finite(states: torch.Tensor, name: str) -> None:
    if not torch.isfinite(states).all():
        raise ValueError(f"{name} contains NaN or infinite values")


def _check_states(states, name: str, dim: int | None) -> torch.Tensor:
    states = _as_states(states, name, dim)
    _check_finite(states, name)
    return states


def mmd_from_terms(mean_kernel: torch.Tensor, self_term: torch.Tensor | float) -> torch.Tensor:
    """``MMD(s, D) = sqrt(max(k(s,s) - 2 mean_x k(s,x) + self term, 0))`` with ``k(s,s) = 1``: the one formula
    every exact answer of the index goes through (the few-states fast path computes it in place, in float64 numpy,
    with the same operations in the same order)."""
    sq = 1.0 - 2.0 * mean_kernel + self_term
    return sq.clamp_(min=0).sqrt_()


@dataclasses.dataclass
class _Derived:
    """What an index derives from its data, built on first use and dropped (``clear``) when the data change."""

    self_terms: torch.Tensor | None = None  #: [K] float64, (1/n^2) sum k(x, x')
    levels: torch.Tensor | None = None  #: [K] float64, ``self_levels``
    affine: tuple[torch.Tensor, torch.Tensor] | None = None  #: ``(a, b)`` of ``_affine``
    bounds: torch.Tensor | None = None  #: the partition bounds on the index's device
    segment: torch.Tensor | None = None  #: each stored row's partition
    sizes: torch.Tensor | None = None  #: [K] float64 partition sizes
    nystrom: dict | None = None  #: landmarks and projection (``method="nystrom"``)
    rff: dict | None = None  #: Fourier features and partition means (``method="rff"``)
    small: SmallQuery | None = None  #: the float64 columns of the few-states fast path
    store64: torch.Tensor | None = None  #: the stored rows widened and re-augmented (``precision="float64"``)

    def clear(self) -> None:
        for field in dataclasses.fields(self):
            setattr(self, field.name, None)


class MMDIndex:
    """MMD of each state of a batch to each of K datasets (partitions), Gaussian kernel.

    Args:
        bandwidth: the kernel's sigma in *standardised* units; ``None`` (default) is the median heuristic:
            the median distance between pairs of standardised points of the first partition (all pairs up
            to 20,000, else 20,000 random pairs from ``seed``; near-duplicate pairs closer than 1e-3 left
            out, see :func:`median_heuristic`), times ``bandwidth_scale``.
        bandwidth_scale: multiplies the bandwidth (heuristic or given).
        method: ``"exact"`` (one pass over all data per query batch), ``"nystrom"`` (``num_landmarks``
            landmarks drawn across partitions; cross term approximated, self terms exact; per-query cost
            independent of m) or ``"rff"`` (``num_features`` random Fourier features).
        standardize: states are standardised with the mean and std of the *first* partition, frozen from
            then on (so later distances stay comparable); a constant feature gets std 1 instead of 0. With
            ``False`` states are only centred on that mean (distances unchanged), which keeps the float32
            store exact for data far from the origin.
        seed: seeds the median-heuristic pairs, the landmarks and the Fourier features.
        self_term_max_rows: ``None`` (default): every self term exact (O(n^2 d), using the kernel's
            symmetry past 8,192 rows). Otherwise partitions of more rows get an unbiased estimate of their
            self term from ``self_term_pairs`` random pairs (standard error in ``self_term_stderr``,
            typically ~1e-4 for 1e6 pairs): a 1e6-row partition then builds in seconds instead of hours.
        device: where data is stored; default the device of the first partition.
        precision: the arithmetic of the exact method's batched path (a batch of more states than a policy step).
            ``"float32"`` (default): one float32 GEMM per block of stored rows, accumulated in float64 — fast,
            but a state's MMD then depends on its batch (which rows share the GEMM) by up to ~5e-5 at the median
            bandwidth and more at small bandwidths. ``"float64"``: the same formula in float64 from the stored
            points and the unrounded query, as the few-states path computes it: a state's MMD is the same
            alone or in any batch (to well under 1e-6), at 2-4x the batched path's time on a CPU
            (``python benchmarks/mmd_precision.py``). A policy step's few states always take the float64
            path. Other methods are unaffected.

    Example:
        >>> import torch
        >>> index = MMDIndex()
        >>> index.add_partition(torch.randn(100, 3))
        0
        >>> index.add_partition(torch.randn(50, 3) + 5.0)
        1
        >>> index.index(torch.zeros(4, 3)).shape
        torch.Size([4, 2])
    """

    def __init__(
        self,
        bandwidth: float | None = None,
        bandwidth_scale: float = 1.0,
        method: str = "exact",
        num_landmarks: int = 1024,
        num_features: int = 2048,
        standardize: bool = True,
        seed: int = 0,
        device: torch.device | str | None = None,
        self_term_max_rows: int | None = None,
        self_term_pairs: int = 1_000_000,
        precision: str = "float32",
    ) -> None:
        if bandwidth is not None and not (
            is_real(bandwidth) and math.isfinite(bandwidth) and MIN_BANDWIDTH <= bandwidth <= MAX_BANDWIDTH
        ):
            raise ValueError(
                f"bandwidth must be None or a number in [{MIN_BANDWIDTH:g}, {MAX_BANDWIDTH:g}] (in the units "
                f"of the scaled states; outside it the float32 kernel rows overflow and MMDs are NaN), got {bandwidth!r}"
            )
        if not (is_real(bandwidth_scale) and math.isfinite(bandwidth_scale) and bandwidth_scale > 0):
            raise ValueError(f"bandwidth_scale must be positive, got {bandwidth_scale!r}")
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        if precision not in _PRECISIONS:
            raise ValueError(f"precision must be one of {_PRECISIONS}, got {precision!r}")
        check_int("num_landmarks", num_landmarks, 1)  # 2.7 was truncated to 2
        check_int("num_features", num_features, 1)
        if self_term_max_rows is not None and not (is_integer(self_term_max_rows) and self_term_max_rows >= 1):
            raise ValueError(f"self_term_max_rows must be None or an int >= 1, got {self_term_max_rows!r}")
        if not (is_integer(self_term_pairs) and self_term_pairs >= 2):
            raise ValueError(f"self_term_pairs must be an int >= 2, got {self_term_pairs!r}")
        self.self_term_max_rows = None if self_term_max_rows is None else int(self_term_max_rows)
        self.self_term_pairs = int(self_term_pairs)
        self._stderr: dict[int, float] = {}
        self.requested_bandwidth = None if bandwidth is None else float(bandwidth)
        self.bandwidth_scale = float(bandwidth_scale)
        self.method = method
        self.precision = precision
        self.num_landmarks = int(num_landmarks)
        self.num_features = int(num_features)
        self.standardize = bool(standardize)
        self.seed = check_int("seed", seed)
        self.device = None if device is None else torch.device(device)
        self.bandwidth: float | None = None  # effective sigma, set at the first partition
        self.mean: torch.Tensor | None = None
        self.std: torch.Tensor | None = None
        # all partitions in one growable float32 matrix, rows [x / sigma (standardised), -|x|^2 / 2, 1],
        # so one GEMV with [q, 1, -|q|^2 / 2] gives -|x - q|^2 / 2 for every stored x; partition k holds
        # rows bounds[k]:bounds[k+1]
        self._store: torch.Tensor | None = None
        self._bounds: list[int] = [0]
        self._self_sums: list[float] = []  # sum_{x,x'} k(x,x') per partition, float64
        self._levels: list[float | None] = []  # mean MMD(x, D_k) over x in D_k, computed when first asked
        self._cache = _Derived()

    # ------------------------------------------------------------------ properties
    @property
    def num_partitions(self) -> int:
        return len(self._bounds) - 1

    @property
    def dim(self) -> int | None:
        return None if self.mean is None else self.mean.numel()

    @property
    def sizes(self) -> list[int]:
        return [b - a for a, b in zip(self._bounds[:-1], self._bounds[1:])]

    @property
    def self_terms(self) -> torch.Tensor:
        """``(1/n^2) sum k(x,x')`` per partition, float64."""
        if self._cache.self_terms is None:
            n = torch.tensor(self.sizes, dtype=torch.float64)
            self._cache.self_terms = (torch.tensor(self._self_sums, dtype=torch.float64) / n.pow(2)).to(self.device)
        return self._cache.self_terms

    @property
    def self_levels(self) -> torch.Tensor:
        """Each partition's own in-distribution MMD level: the mean of ``MMD(x, D_k)`` over its points
        ``x`` (over a seeded sample of at most 1024 of them), ``[K]`` float64.

        A one-point dataset has level 0, a spread-out one a positive floor; calibrated routing compares
        ``MMD(s, D_k) - level_k`` across partitions so a tiny or tight dataset does not win by construction.
        Computed once per partition (O(min(n_k, 1024) n_k d)) and again only after the partition grows.
        """
        if self._cache.levels is None:
            for k, level in enumerate(self._levels):
                if level is None:
                    self._levels[k] = self._level(k)
            self._cache.levels = torch.tensor(self._levels, dtype=torch.float64, device=self.device)
        return self._cache.levels

    def _level(self, k: int) -> float:
        lo, hi = self._bounds[k], self._bounds[k + 1]
        n = hi - lo
        g = torch.Generator().manual_seed(self.seed + 3 + k)
        pick = (
            torch.randperm(n, generator=g)[:_LEVEL_SAMPLE].to(self.device)
            if n > _LEVEL_SAMPLE
            else torch.arange(n, device=self.device)
        )
        cross = self._row_sums(self._store[lo + pick, : self.dim], self._store[lo:hi, : self.dim])
        return mmd_from_terms(cross / n, self._self_sums[k] / n**2).mean().item()

    def partition(self, k: int) -> torch.Tensor:
        """The stored points of partition k, standardised and divided by the bandwidth ``[n_k, d]``."""
        return self._store[self._bounds[k] : self._bounds[k + 1], : self.dim]

    # ------------------------------------------------------------------ building
    def _scale(self, states: torch.Tensor) -> torch.Tensor:
        a, b = self._affine()
        # in float64, then stored as float32: centring first keeps the digits of data far from the origin
        return torch.addcmul(-b, states.to(self.device, torch.float64), a).float()

    def _affine(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, b)`` float64 with ``(s - mean) / std / sigma == s * a - b``."""
        if self._cache.affine is None:
            a = 1.0 / (self.std.double() * self.bandwidth)
            self._cache.affine = (a, self.mean.double() * a)
        return self._cache.affine

    def _fit_first(self, states: torch.Tensor) -> None:
        if self.device is None:
            self.device = states.device
        x = states.to(self.device, torch.float64)
        if self.standardize:
            mean = x.mean(0)
            std = x.std(0, correction=0) if x.shape[0] > 1 else torch.ones_like(mean)
            std = torch.where(std > 1e-12, std, torch.ones_like(std))
        else:  # centred all the same: MMD is translation-invariant, and float32 rows far from 0 lose every digit
            mean, std = x.mean(0), torch.ones(x.shape[1], dtype=x.dtype, device=x.device)
        if self.requested_bandwidth is None:
            g = torch.Generator().manual_seed(self.seed)
            sigma = median_heuristic((x - mean) / std, generator=g)
        else:
            sigma = self.requested_bandwidth
        if not (
            math.isfinite(sigma * self.bandwidth_scale)
            and MIN_BANDWIDTH <= sigma * self.bandwidth_scale <= MAX_BANDWIDTH
        ):
            raise ValueError(
                f"the bandwidth would be {sigma:g} x bandwidth_scale {self.bandwidth_scale:g} = "
                f"{sigma * self.bandwidth_scale:g}, outside [{MIN_BANDWIDTH:g}, {MAX_BANDWIDTH:g}]: pass bandwidth= "
                "(the median heuristic fails on a dataset whose states are all equal)"
            )
        self.mean, self.std = mean.float(), std.float()
        self.bandwidth = sigma * self.bandwidth_scale

    @staticmethod
    def _augment(x: torch.Tensor) -> torch.Tensor:
        """Stored rows ``[x, -|x|^2/2, 1]``."""
        return torch.cat([x, -0.5 * x.pow(2).sum(-1, keepdim=True), torch.ones_like(x[:, :1])], -1)

    @staticmethod
    def _augment_query(q: torch.Tensor) -> torch.Tensor:
        """Query rows ``[q, 1, -|q|^2/2]``: an augmented row times one of these is -|x - q|^2 / 2."""
        return torch.cat([q, torch.ones_like(q[:, :1]), -0.5 * q.pow(2).sum(-1, keepdim=True)], -1)

    @staticmethod
    def _kernel(rows: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        """``exp(rows @ other)`` for augmented rows times augmented queries (columns): the Gaussian kernel,
        the exponent clamped below so exp never makes denormals."""
        return (rows @ other).clamp_(min=-80.0, max=0.0).exp_()

    def _insert_rows(self, at: int, x: torch.Tensor) -> None:
        """Insert scaled points at row ``at``; appending at the end is amortised O(n_new)."""
        rows = self._augment(x)
        n = self._bounds[-1]
        if self._store is None:
            self._store = torch.empty(max(2 * rows.shape[0], 64), rows.shape[1], device=self.device)
        if at == n and n + rows.shape[0] <= self._store.shape[0]:
            self._store[n : n + rows.shape[0]] = rows
            return
        cap = max(2 * (n + rows.shape[0]), 64)
        store = torch.empty(cap, rows.shape[1], device=self.device)
        store[:at] = self._store[:at]
        store[at : at + rows.shape[0]] = rows
        store[at + rows.shape[0] : n + rows.shape[0]] = self._store[at:n]
        self._store = store  # a fresh tensor: views held by prefix() indices stay valid

    @staticmethod
    def _row_sums(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """``[len(a)]`` float64: sum_j k(a_i, b_j) for scaled points, in memory-bounded chunks of ``a``.

        Both sets are first centred on ``a``'s mean (distances do not change): the GEMM form
        ``a.b - |a|^2/2 - |b|^2/2`` of ``-|a - b|^2/2`` then subtracts small numbers, not large ones, so a
        partition far from the first partition's mean keeps its digits in float32."""
        centre = a.mean(0, dtype=torch.float64).to(a.dtype)
        a, b = a - centre, b - centre
        out = torch.empty(a.shape[0], dtype=torch.float64, device=a.device)
        bsq = b.pow(2).sum(-1)
        rows = max(1, _BLOCK_ELEMS // max(1, b.shape[0]))
        for s in range(0, a.shape[0], rows):
            ac = a[s : s + rows]
            arg = ac @ b.T
            arg.mul_(2).sub_(ac.pow(2).sum(-1, keepdim=True)).sub_(bsq).mul_(0.5).clamp_(min=-80.0, max=0.0)
            out[s : s + rows] = arg.exp_().sum(-1, dtype=torch.float64)
        return out

    def _pair_sum(self, a: torch.Tensor, b: torch.Tensor) -> float:
        """sum_{i,j} k(a_i, b_j) for scaled points (:meth:`_row_sums`, summed)."""
        return self._row_sums(a, b).sum().item()

    def _self_sum(self, x: torch.Tensor, k: int) -> float:
        """sum_{i,j} k(x_i, x_j) of one partition. Up to ``_SYMMETRIC_MIN_ROWS`` rows one blocked pass; above
        it only the diagonal blocks and the blocks above them are computed (the kernel matrix is symmetric),
        half the work. Past ``self_term_max_rows`` rows an unbiased estimate from ``self_term_pairs`` random
        pairs (``self_term_stderr`` holds its standard error, in self-term units)."""
        n = x.shape[0]
        if self.self_term_max_rows is not None and n > self.self_term_max_rows:
            g = torch.Generator().manual_seed(self.seed + 4 + k)
            m = self.self_term_pairs
            i = torch.randint(0, n, (m,), generator=g).to(x.device)
            j = torch.randint(0, n - 1, (m,), generator=g).to(x.device)
            j = j + (j >= i).long()  # i != j, uniform over the pairs
            kv = torch.cat(
                [
                    torch.exp(-0.5 * (x[i[c : c + 65536]] - x[j[c : c + 65536]]).pow(2).sum(-1).double())
                    for c in range(0, m, 65536)
                ]
            )  # chunks: bounded memory for any m and d
            # E[k(x_i, x_j)], i != j, estimated without bias; the diagonal is exactly n
            self._stderr[k] = (kv.std().item() / math.sqrt(m)) * (n - 1) / n
            return n + n * (n - 1) * kv.mean().item()
        if n <= _SYMMETRIC_MIN_ROWS:
            return self._pair_sum(x, x)
        total = 0.0
        for s in range(0, n, _SYMMETRIC_BLOCK):
            a = x[s : s + _SYMMETRIC_BLOCK]
            total += self._pair_sum(a, a)
            if s + _SYMMETRIC_BLOCK < n:
                total += 2.0 * self._pair_sum(a, x[s + _SYMMETRIC_BLOCK :])
        return total

    @property
    def self_term_stderr(self) -> list[float]:
        """Standard error of each partition's self term: 0 where it is exact."""
        return [self._stderr.get(k, 0.0) for k in range(self.num_partitions)]

    def add_partition(self, states: torch.Tensor) -> int:
        """Add a dataset ``[n, d]`` (n >= 1) as a new partition; returns its id."""
        states = _check_states(states, "states", self.dim)
        states = states.reshape(-1, states.shape[-1])
        if states.shape[0] == 0:
            raise ValueError("states is empty: a partition needs at least one point")
        if self.mean is None:
            self._fit_first(states)
        x = self._scale(states).contiguous()
        self._self_sums.append(self._self_sum(x, len(self._self_sums)))
        self._levels.append(None)
        self._insert_rows(self._bounds[-1], x)
        self._bounds.append(self._bounds[-1] + x.shape[0])
        self._cache.clear()
        return self.num_partitions - 1

    def extend_partition(self, partition: int, states: torch.Tensor) -> None:
        """Append points to a partition; its self term is updated in O(n_old * n_new * d)."""
        if not (0 <= int(partition) < self.num_partitions):
            raise ValueError(f"partition must be in [0, {self.num_partitions}), got {partition!r}")
        partition = int(partition)
        states = _check_states(states, "states", self.dim).reshape(-1, self.dim)
        if states.shape[0] == 0:
            return
        new = self._scale(states).contiguous()
        old = self.partition(partition)
        self._self_sums[partition] += 2.0 * self._pair_sum(new, old) + self._pair_sum(new, new)
        self._levels[partition] = None
        self._insert_rows(self._bounds[partition + 1], new)
        self._bounds[partition + 1 :] = [b + new.shape[0] for b in self._bounds[partition + 1 :]]
        self._cache.clear()

    def _copy(self) -> "MMDIndex":
        """A copy whose mutable state is its own (the lists, the standard errors, the derived values); the stored
        rows are shared as a view of exactly the used rows (capacity == size: an append to either index
        reallocates, so neither writes into the other's rows)."""
        new = copy.copy(self)
        new._bounds, new._self_sums, new._levels = list(self._bounds), list(self._self_sums), list(self._levels)
        new._stderr = dict(self._stderr)
        new._cache = _Derived()
        if self._store is not None:
            new._store = self._store[: self._bounds[-1]]
        return new

    def prefix(self, k: int) -> "MMDIndex":
        """A new index over partitions ``0..k-1`` only (a view of the stored data, not a copy)."""
        if not (1 <= k <= self.num_partitions):
            raise ValueError(f"k must be in [1, {self.num_partitions}], got {k!r}")
        new = self._copy()
        new._bounds = new._bounds[: k + 1]
        new._store = self._store[: new._bounds[-1]]
        new._self_sums, new._levels = new._self_sums[:k], new._levels[:k]
        new._stderr = {j: v for j, v in new._stderr.items() if j < k}
        return new

    def with_method(self, method: str, num_landmarks: int | None = None, num_features: int | None = None) -> "MMDIndex":
        """The same data and self terms queried with another ``method`` (nothing recomputed)."""
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        new = self._copy()
        new.method = method
        if num_landmarks is not None:
            new.num_landmarks = check_int("num_landmarks", num_landmarks, 1)
        if num_features is not None:
            new.num_features = check_int("num_features", num_features, 1)
        return new

    # ------------------------------------------------------------------ querying
    def _segment_sums(self, fn, out_cols: int, store: torch.Tensor | None = None) -> torch.Tensor:
        """``[K, C]`` float64: per partition, the sum over its rows of ``fn(store_rows) -> [r, C]``.

        One pass over the stored rows in memory-bounded blocks, no loop over partitions or states.
        Partitions are contiguous, so with one column a segment sum is a float64 prefix sum read at the
        partition bounds; with several, it is one GEMM of a 0/1 partition-indicator matrix (only the
        partitions a block overlaps) with the block, over blocks of at most 8192 rows so float32
        accumulation stays well under 1e-6 relative.
        """
        n = self._bounds[-1]
        c = self._cache
        if c.bounds is None:
            c.bounds = torch.tensor(self._bounds, device=self.device)
            c.segment = torch.repeat_interleave(
                torch.arange(self.num_partitions, device=self.device), torch.tensor(self.sizes, device=self.device)
            )
        bounds, seg = c.bounds, c.segment
        out = torch.zeros(self.num_partitions, out_cols, dtype=torch.float64, device=self.device)
        rows = _BLOCK_ELEMS if out_cols == 1 else min(8192, max(1, _BLOCK_ELEMS // out_cols))
        for s in range(0, n, rows):  # blocks of memory, not partitions
            e = min(s + rows, n)
            vals = fn((self._store if store is None else store)[s:e])
            if out_cols == 1:
                cs = vals.reshape(-1).cumsum(0, dtype=torch.float64)
                lo, hi = bounds[:-1].clamp(s, e) - s, bounds[1:].clamp(s, e) - s
                upto = lambda p: torch.where(p > 0, cs[(p - 1).clamp(min=0)], 0.0)  # noqa: E731
                out[:, 0] += upto(hi) - upto(lo)
            else:
                k0, k1 = int(seg[s]), int(seg[e - 1]) + 1
                ind = seg[s:e][None, :] == torch.arange(k0, k1, device=self.device)[:, None]
                out[k0:k1] += (ind.to(vals.dtype) @ vals).double()
        return out

    def _cross_exact(self, q: torch.Tensor) -> torch.Tensor:
        """sum_{x in D_k} k(q, x) for scaled queries ``[B, d]`` -> ``[B, K]`` (float64)."""
        q_aug = self._augment_query(q).T.contiguous()  # one GEMV / GEMM per block: -|x - q|^2 / 2
        return self._segment_sums(lambda rows: self._kernel(rows, q_aug), q.shape[0]).T

    def _cross_exact64(self, states: torch.Tensor) -> torch.Tensor:
        """:meth:`_cross_exact` in float64 (``precision="float64"``) for unscaled states ``[B, d]``: the query scaled
        without rounding, the stored points widened and re-augmented once per data change (cached), one float64 GEMM
        per block."""
        a, b = self._affine()
        q_aug = self._augment_query(torch.addcmul(-b, states.to(self.device, torch.float64), a)).T.contiguous()
        if self._cache.store64 is None:  # once per data change: twice the store's memory while float64 is used
            self._cache.store64 = self._augment(self._store[: self._bounds[-1], : self.dim].double())
        return self._segment_sums(lambda rows: self._kernel(rows, q_aug), q_aug.shape[1], self._cache.store64).T

    def _landmark_state(self) -> dict:
        c = self._cache
        if c.nystrom is not None:
            return c.nystrom
        g = torch.Generator().manual_seed(self.seed + 1)
        sizes = self.sizes
        L = min(self.num_landmarks, sum(sizes))
        # stratified: every partition gets an equal share (capped at its size), the rest by size, so the
        # small correction datasets of MMD-IL are represented as well as the big demonstration
        quota = [min(n, L // len(sizes)) for n in sizes]
        left = L - sum(quota)
        while left > 0:
            room = [n - q for n, q in zip(sizes, quota)]
            tot = sum(room)
            for k, r in enumerate(room):
                e = min(r, max(1 if r else 0, (left * r) // tot), left)
                quota[k] += e
                left -= e
        picks = [
            self._bounds[k] + torch.randperm(n, generator=g)[:q] for k, (n, q) in enumerate(zip(sizes, quota)) if q
        ]
        lm = self._store[torch.cat(picks).to(self.device), : self.dim]
        kll = torch.exp(-torch.cdist(lm.double(), lm.double()).pow(2) / 2)
        evals, evecs = torch.linalg.eigh(kll)
        keep = evals > evals.max() * 1e-10
        w = evecs[:, keep] / evals[keep].sqrt()  # phi(x) = k_L(x) @ w, so phi(x).phi(y) ~ k(x, y)
        lm_aug = self._augment_query(lm).T.contiguous()
        sums = self._segment_sums(lambda rows: self._kernel(rows, lm_aug), lm.shape[0])
        # mean phi per partition
        mu = (sums @ w) / torch.tensor(sizes, dtype=torch.float64, device=self.device)[:, None]
        # cross term of a query = k_L(q) @ (w @ mu^T): [L, K], float32 for one small GEMM per batch
        c.nystrom = {"landmarks_aug": self._augment(lm).T.contiguous(), "proj": (w @ mu.T).float()}
        return c.nystrom

    def _rff_state(self) -> dict:
        c = self._cache
        if c.rff is None:
            g = torch.Generator().manual_seed(self.seed + 2)
            D, d = self.num_features, self.dim
            omega = torch.randn(d, D, generator=g).to(self.device)  # kernel of unit bandwidth (scaled data)
            phase = (torch.rand(D, generator=g) * 2 * math.pi).to(self.device)
            sums = self._segment_sums(lambda rows: self._rff(rows[:, :d], omega, phase), D)
            mu = sums / torch.tensor(self.sizes, dtype=torch.float64, device=self.device)[:, None]
            c.rff = {"omega": omega, "phase": phase, "mu": mu.float()}
        return c.rff

    @staticmethod
    def _rff(x: torch.Tensor, omega: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
        return torch.cos(x @ omega + phase) * math.sqrt(2.0 / omega.shape[1])

    def _small(self) -> SmallQuery:
        """The few-states fast path's view of the data (``torchrl_mmdil._accel.small_mmd``), once per data change."""
        if self._cache.small is None:
            self._cache.small = SmallQuery(self)
        return self._cache.small

    def _query(self, states) -> tuple[torch.Tensor, np.ndarray | None]:
        if self.num_partitions == 0:
            raise ValueError("the index has no partition: add_partition first")
        states = _as_states(states, "states", self.dim)
        small = small_states(self, states)
        if small is None:
            _check_finite(states, "states")
        return states, small

    def mean_kernel(self, states: torch.Tensor) -> torch.Tensor:
        """``(1/n_k) sum_{x in D_k} k(s, x)`` for ``[*B, d]`` -> ``[*B, K]`` (float64)."""
        states, small = self._query(states)
        if small is not None:
            return torch.from_numpy(self._small().mean_kernel(small)).reshape(*states.shape[:-1], self.num_partitions)
        return self._batched_mean_kernel(states)

    def _batched_mean_kernel(self, states: torch.Tensor) -> torch.Tensor:
        """:meth:`mean_kernel` of states already checked by :meth:`_query`, on the batched path."""
        batch = states.shape[:-1]
        if batch.numel() == 0:  # no state: an empty answer, whatever the method
            return torch.zeros(*batch, self.num_partitions, device=states.device)
        flat = states.reshape(-1, self.dim)
        if self.method == "exact":
            if self._cache.sizes is None:
                self._cache.sizes = torch.tensor(self.sizes, dtype=torch.float64, device=self.device)
            cross = self._cross_exact64(flat) if self.precision == "float64" else self._cross_exact(self._scale(flat))
            mk = cross / self._cache.sizes
        elif self.method == "nystrom":
            q = self._scale(flat)
            st = self._landmark_state()
            mk = self._kernel(self._augment_query(q), st["landmarks_aug"]) @ st["proj"]
        else:
            q = self._scale(flat)
            st = self._rff_state()
            mk = self._rff(q, st["omega"], st["phase"]) @ st["mu"].T
        return mk.reshape(*batch, self.num_partitions).to(states.device)

    def index(self, states: torch.Tensor) -> torch.Tensor:
        """MMD of every state ``[*B, d]`` to every partition -> ``[*B, K]`` (float32, in [0, sqrt 2])."""
        states, small = self._query(states)
        if small is not None:  # a policy step: numpy end to end
            return torch.from_numpy(self._small().index(small)).reshape(*states.shape[:-1], self.num_partitions)
        return self._batched_index(states)

    def _batched_index(self, states: torch.Tensor) -> torch.Tensor:
        mk = self._batched_mean_kernel(states).double()
        return mmd_from_terms(mk, self.self_terms.to(mk.device)).float()

    def index_array(self, states: torch.Tensor) -> np.ndarray:
        """:meth:`index` of ``[N, d]`` states as a ``[N, K]`` float32 numpy array on the host (what routing
        decides on; a policy step's few states never become a tensor in between)."""
        states, small = self._query(states)
        if small is not None:
            return self._small().index(small)
        return self._batched_index(states).reshape(-1, self.num_partitions).cpu().numpy()

    __call__ = index

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        return {
            "config": dict(
                bandwidth=self.requested_bandwidth,
                bandwidth_scale=self.bandwidth_scale,
                method=self.method,
                num_landmarks=self.num_landmarks,
                num_features=self.num_features,
                standardize=self.standardize,
                seed=self.seed,
                self_term_max_rows=self.self_term_max_rows,
                self_term_pairs=self.self_term_pairs,
                # only when not the default: a config saved before the option existed (a checkpoint's
                # fingerprint) reads the same as today's default one
                **({"precision": self.precision} if self.precision != "float32" else {}),
            ),
            "effective_bandwidth": self.bandwidth,
            "mean": None if self.mean is None else self.mean.cpu(),
            "std": None if self.std is None else self.std.cpu(),
            "parts": [self.partition(k).cpu().clone() for k in range(self.num_partitions)],
            "self_sums": list(self._self_sums),
        }

    @classmethod
    def from_state_dict(
        cls, state: dict, device: torch.device | str | None = None, states: Sequence[torch.Tensor] | None = None
    ) -> "MMDIndex":
        """Rebuild an index from :meth:`state_dict`.

        ``states``: the raw states of every partition (e.g. from the replay buffer's own files). The stored
        rows are then recomputed from them with the saved statistics, and so are the self terms, which must
        agree with the saved ones (else ``ValueError``): derived values are checked against the data, never
        trusted blindly. The saved self terms are the ones kept (they passed the check), so the rebuilt index
        answers exactly as the saved one did.
        """
        new = cls(**state["config"], device=device)
        if state["mean"] is None:
            return new
        dev = new.device or torch.device("cpu")
        new.device = dev
        bw = state["effective_bandwidth"]
        if not (isinstance(bw, float) and math.isfinite(bw) and bw > 0):
            raise ValueError(f"index state: effective_bandwidth must be a positive float, got {bw!r}")
        mean, std = state["mean"].to(dev, torch.float32), state["std"].to(dev, torch.float32)
        if mean.shape != std.shape or mean.ndim != 1 or not (torch.isfinite(mean).all() and (std > 0).all()):
            raise ValueError("index state: mean and std must be finite [d] tensors with std > 0")
        new.bandwidth, new.mean, new.std = bw, mean, std
        if states is None:
            parts = [p.to(dev) for p in state["parts"]]
        else:
            parts = [new._scale(_check_states(x, "states", new.dim).reshape(-1, new.dim)).contiguous() for x in states]
        saved = list(state["self_sums"])
        if len(saved) != len(parts):
            raise ValueError(f"index state has {len(saved)} self terms for {len(parts)} partitions")
        for p in parts:
            new._insert_rows(new._bounds[-1], p)
            new._bounds.append(new._bounds[-1] + p.shape[0])
        if states is not None:  # derived values checked against the data, never trusted blindly
            for k, p in enumerate(parts):
                a, b = saved[k], new._self_sum(p, k)
                if not math.isclose(a, b, rel_tol=1e-5, abs_tol=1e-6):
                    raise ValueError(f"index state: partition {k}'s self term {a!r} does not match its data ({b!r})")
        # the saved sums themselves: a partition grown by extend_partition summed its self term in pieces, which
        # rounds apart from one pass over it; keeping them gives the saved index's answers bit for bit (a resumed
        # run goes on as the uninterrupted one)
        new._self_sums = [float(v) for v in saved]
        new._levels = [None] * len(new._self_sums)
        return new

    def __repr__(self) -> str:
        return f"MMDIndex(method={self.method!r}, partitions={self.sizes}, dim={self.dim}, bandwidth={self.bandwidth})"
