"""MMD between single states and a growing collection of datasets (the hot path of MMD-IL).

    MMD(s, D) = sqrt( k(s,s) - (2/n) sum_{x in D} k(s,x) + (1/n^2) sum_{x,x' in D} k(x,x') )

with the Gaussian kernel k(x, y) = exp(-||x - y||^2 / (2 sigma^2)), so k(s,s) = 1 and MMD is in [0, sqrt 2].
The last term depends on D alone and is kept per partition (updated in O(n d) when points are appended);
a query batch costs one pass over the concatenated data and a segment sum per partition (``exact``), or
a constant per query with ``nystrom`` landmarks / random Fourier features (``rff``).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

__all__ = ["MMDIndex", "gaussian_kernel", "median_heuristic"]

_METHODS = ("exact", "nystrom", "rff")
# A kernel block holds at most this many float32 entries (64 MiB): memory stays bounded for any m and B.
_BLOCK_ELEMS = 1 << 24
_MEDIAN_MAX_PAIRS = 20_000


def gaussian_kernel(x: torch.Tensor, y: torch.Tensor, bandwidth: float) -> torch.Tensor:
    """Gaussian kernel matrix ``exp(-||x_i - y_j||^2 / (2 bandwidth^2))`` of ``[n, d]`` and ``[m, d]``."""
    return torch.exp(-torch.cdist(x, y).pow(2) / (2.0 * bandwidth**2))


def median_heuristic(
    x: torch.Tensor, max_pairs: int = _MEDIAN_MAX_PAIRS, generator: torch.Generator | None = None,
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


def _check_states(states: torch.Tensor, name: str, dim: int | None) -> torch.Tensor:
    if not isinstance(states, torch.Tensor):
        states = torch.as_tensor(states)
    if states.ndim < 1:
        raise ValueError(f"{name} must have shape [*B, d], got a scalar")
    if dim is not None and states.shape[-1] != dim:
        raise ValueError(f"{name} has width {states.shape[-1]}, the index holds states of width {dim}")
    if not torch.isfinite(states).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return states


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
            then on (so later distances stay comparable); a constant feature gets std 1 instead of 0.
        seed: seeds the median-heuristic pairs, the landmarks and the Fourier features.
        device: where data is stored; default the device of the first partition.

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
    ) -> None:
        if bandwidth is not None and not (isinstance(bandwidth, (int, float)) and math.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"bandwidth must be a positive finite number or None, got {bandwidth!r}")
        if not (math.isfinite(bandwidth_scale) and bandwidth_scale > 0):
            raise ValueError(f"bandwidth_scale must be positive, got {bandwidth_scale!r}")
        if method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {method!r}")
        if int(num_landmarks) < 1:
            raise ValueError(f"num_landmarks must be >= 1, got {num_landmarks!r}")
        if int(num_features) < 1:
            raise ValueError(f"num_features must be >= 1, got {num_features!r}")
        self.requested_bandwidth = None if bandwidth is None else float(bandwidth)
        self.bandwidth_scale = float(bandwidth_scale)
        self.method = method
        self.num_landmarks = int(num_landmarks)
        self.num_features = int(num_features)
        self.standardize = bool(standardize)
        self.seed = int(seed)
        self.device = None if device is None else torch.device(device)
        self.bandwidth: float | None = None  # effective sigma, set at the first partition
        self.mean: torch.Tensor | None = None
        self.std: torch.Tensor | None = None
        self._parts: list[torch.Tensor] = []  # scaled states (standardised / sigma), float32, per partition
        self._self_sums: list[float] = []  # sum_{x,x'} k(x,x') per partition, float64
        self._cache: dict = {}

    # ------------------------------------------------------------------ properties
    @property
    def num_partitions(self) -> int:
        return len(self._parts)

    @property
    def dim(self) -> int | None:
        return None if self.mean is None else self.mean.numel()

    @property
    def sizes(self) -> list[int]:
        return [p.shape[0] for p in self._parts]

    @property
    def self_terms(self) -> torch.Tensor:
        """``(1/n^2) sum k(x,x')`` per partition, float64."""
        n = torch.tensor(self.sizes, dtype=torch.float64)
        return torch.tensor(self._self_sums, dtype=torch.float64) / n.pow(2)

    # ------------------------------------------------------------------ building
    def _scale(self, states: torch.Tensor) -> torch.Tensor:
        states = states.to(self.device, torch.float32)
        return (states - self.mean) / self.std / self.bandwidth

    def _fit_first(self, states: torch.Tensor) -> None:
        if self.device is None:
            self.device = states.device
        x = states.to(self.device, torch.float64)
        if self.standardize:
            mean = x.mean(0)
            std = x.std(0, correction=0) if x.shape[0] > 1 else torch.ones_like(mean)
            std = torch.where(std > 1e-12, std, torch.ones_like(std))
        else:
            mean, std = torch.zeros(x.shape[1], dtype=x.dtype, device=x.device), torch.ones(x.shape[1], dtype=x.dtype, device=x.device)
        if self.requested_bandwidth is None:
            g = torch.Generator().manual_seed(self.seed)
            sigma = median_heuristic((x - mean) / std, generator=g)
        else:
            sigma = self.requested_bandwidth
        self.mean, self.std = mean.float(), std.float()
        self.bandwidth = sigma * self.bandwidth_scale

    def _pair_sum(self, a: torch.Tensor, b: torch.Tensor) -> float:
        """sum_{i,j} k(a_i, b_j) for scaled points, chunked, accumulated in float64."""
        total = torch.zeros((), dtype=torch.float64, device=a.device)
        bsq = b.pow(2).sum(-1)
        rows = max(1, _BLOCK_ELEMS // max(1, b.shape[0]))
        for s in range(0, a.shape[0], rows):
            ac = a[s : s + rows]
            arg = ac @ b.T
            arg.mul_(2).sub_(ac.pow(2).sum(-1, keepdim=True)).sub_(bsq).clamp_(max=0).mul_(0.5)
            total += arg.exp_().sum(dtype=torch.float64)
        return total.item()

    def add_partition(self, states: torch.Tensor) -> int:
        """Add a dataset ``[n, d]`` (n >= 1) as a new partition; returns its id."""
        states = _check_states(states, "states", self.dim)
        states = states.reshape(-1, states.shape[-1])
        if states.shape[0] == 0:
            raise ValueError("states is empty: a partition needs at least one point")
        if self.mean is None:
            self._fit_first(states)
        x = self._scale(states).contiguous()
        self._parts.append(x)
        self._self_sums.append(self._pair_sum(x, x))
        self._cache.clear()
        return len(self._parts) - 1

    def extend_partition(self, partition: int, states: torch.Tensor) -> None:
        """Append points to a partition; its self term is updated in O(n_old * n_new * d)."""
        if not (0 <= int(partition) < self.num_partitions):
            raise ValueError(f"partition must be in [0, {self.num_partitions}), got {partition!r}")
        states = _check_states(states, "states", self.dim).reshape(-1, self.dim)
        if states.shape[0] == 0:
            return
        new = self._scale(states).contiguous()
        old = self._parts[partition]
        self._self_sums[partition] += 2.0 * self._pair_sum(new, old) + self._pair_sum(new, new)
        self._parts[partition] = torch.cat([old, new])
        self._cache.clear()

    def prefix(self, k: int) -> "MMDIndex":
        """A new index over partitions ``0..k-1`` only (data tensors shared, not copied)."""
        if not (1 <= k <= self.num_partitions):
            raise ValueError(f"k must be in [1, {self.num_partitions}], got {k!r}")
        new = MMDIndex.__new__(MMDIndex)
        new.__dict__.update(self.__dict__)
        new._parts = list(self._parts[:k])
        new._self_sums = list(self._self_sums[:k])
        new._cache = {}
        return new

    # ------------------------------------------------------------------ querying
    def _concat(self) -> dict:
        c = self._cache
        if "data" not in c:
            c["data"] = torch.cat(self._parts) if len(self._parts) > 1 else self._parts[0]
            c["half_sq"] = 0.5 * c["data"].pow(2).sum(-1)
            c["seg"] = torch.repeat_interleave(
                torch.arange(self.num_partitions, device=self.device),
                torch.tensor(self.sizes, device=self.device),
            )
        return c

    def _cross_exact(self, q: torch.Tensor) -> torch.Tensor:
        """sum_{x in D_k} k(q, x) for scaled queries ``[B, d]`` -> ``[B, K]`` (float64)."""
        c = self._concat()
        data, half_sq, seg = c["data"], c["half_sq"], c["seg"]
        q_half = 0.5 * q.pow(2).sum(-1)
        out = torch.zeros(self.num_partitions, q.shape[0], dtype=torch.float64, device=q.device)
        rows = max(1, _BLOCK_ELEMS // max(1, q.shape[0]))
        for s in range(0, data.shape[0], rows):  # blocks of memory, not partitions: bounded memory
            e = min(s + rows, data.shape[0])
            arg = data[s:e] @ q.T  # [rows, B]: x.q - |x|^2/2 - |q|^2/2 = -|x-q|^2/2
            arg.sub_(half_sq[s:e, None]).sub_(q_half).clamp_(max=0).exp_()
            # segment sum per partition in one op; float64 so that 10^6 terms keep 1e-7 precision
            out.index_add_(0, seg[s:e], arg.double())
        return out.T
        return out

    def _landmark_state(self) -> dict:
        c = self._cache
        if "nys" in c:
            return c["nys"]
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
            extra = [min(r, max(1 if r else 0, (left * r) // tot)) for r in room]
            for k, e in enumerate(extra):
                e = min(e, left)
                quota[k] += e
                left -= e
        lm = torch.cat([p[torch.randperm(p.shape[0], generator=g)[:q].to(p.device)] for p, q in zip(self._parts, quota) if q])
        kll = torch.exp(-torch.cdist(lm.double(), lm.double()).pow(2) / 2)
        evals, evecs = torch.linalg.eigh(kll)
        keep = evals > evals.max() * 1e-10
        w = evecs[:, keep] / evals[keep].sqrt()  # phi(x) = k_L(x) @ w, so phi(x).phi(y) ~ k(x, y)
        # mean feature per partition: (1/n) sum_x phi(x), one pass over the data in blocks
        mu = torch.zeros(self.num_partitions, w.shape[1], dtype=torch.float64, device=lm.device)
        for k, p in enumerate(self._parts):
            rows = max(1, _BLOCK_ELEMS // lm.shape[0])
            acc = torch.zeros(lm.shape[0], dtype=torch.float64, device=lm.device)
            for s in range(0, p.shape[0], rows):
                acc += self._landmark_kernel(p[s : s + rows], lm).sum(0, dtype=torch.float64)
            mu[k] = (acc @ w) / p.shape[0]
        # cross term of a query = k_L(q) @ (w @ mu^T): [L, K], stored float32 for a fast GEMM
        proj = (w @ mu.T).float()
        c["nys"] = {"landmarks": lm, "lm_half_sq": 0.5 * lm.pow(2).sum(-1), "proj": proj}
        return c["nys"]

    @staticmethod
    def _landmark_kernel(x: torch.Tensor, lm: torch.Tensor, lm_half_sq: torch.Tensor | None = None) -> torch.Tensor:
        if lm_half_sq is None:
            lm_half_sq = 0.5 * lm.pow(2).sum(-1)
        arg = x @ lm.T
        return arg.sub_(0.5 * x.pow(2).sum(-1, keepdim=True)).sub_(lm_half_sq).clamp_(max=0).exp_()

    def _rff_state(self) -> dict:
        c = self._cache
        if "rff" not in c:
            g = torch.Generator().manual_seed(self.seed + 2)
            D = self.num_features
            omega = torch.randn(self.dim, D, generator=g).to(self.device)  # kernel of unit bandwidth
            phase = (torch.rand(D, generator=g) * 2 * math.pi).to(self.device)
            mu = torch.stack([self._rff(p, omega, phase).mean(0, dtype=torch.float64) for p in self._parts])
            c["rff"] = {"omega": omega, "phase": phase, "mu": mu.float()}
        return c["rff"]

    @staticmethod
    def _rff(x: torch.Tensor, omega: torch.Tensor, phase: torch.Tensor) -> torch.Tensor:
        return torch.cos(x @ omega + phase) * math.sqrt(2.0 / omega.shape[1])

    def mean_kernel(self, states: torch.Tensor) -> torch.Tensor:
        """``(1/n_k) sum_{x in D_k} k(s, x)`` for ``[*B, d]`` -> ``[*B, K]`` (float32)."""
        if self.num_partitions == 0:
            raise ValueError("the index has no partition: add_partition first")
        states = _check_states(states, "states", self.dim)
        batch = states.shape[:-1]
        q = self._scale(states.reshape(-1, self.dim))
        n = torch.tensor(self.sizes, dtype=torch.float64, device=q.device)
        if self.method == "exact":
            mk = self._cross_exact(q) / n
        elif self.method == "nystrom":
            st = self._landmark_state()
            mk = self._landmark_kernel(q, st["landmarks"], st["lm_half_sq"]) @ st["proj"]
        else:
            st = self._rff_state()
            mk = self._rff(q, st["omega"], st["phase"]) @ st["mu"].T
        return mk.reshape(*batch, self.num_partitions).to(states.device)

    def index(self, states: torch.Tensor) -> torch.Tensor:
        """MMD of every state ``[*B, d]`` to every partition -> ``[*B, K]`` (float32, in [0, sqrt 2])."""
        mk = self.mean_kernel(states).double()
        sq = 1.0 - 2.0 * mk + self.self_terms.to(mk.device)
        return sq.clamp_(min=0).sqrt_().float()

    __call__ = index

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        return {
            "config": dict(
                bandwidth=self.requested_bandwidth, bandwidth_scale=self.bandwidth_scale, method=self.method,
                num_landmarks=self.num_landmarks, num_features=self.num_features,
                standardize=self.standardize, seed=self.seed,
            ),
            "effective_bandwidth": self.bandwidth,
            "mean": None if self.mean is None else self.mean.cpu(),
            "std": None if self.std is None else self.std.cpu(),
            "parts": [p.cpu() for p in self._parts],
            "self_sums": list(self._self_sums),
        }

    @classmethod
    def from_state_dict(cls, state: dict, device: torch.device | str | None = None) -> "MMDIndex":
        new = cls(**state["config"], device=device)
        if state["mean"] is not None:
            dev = new.device or torch.device("cpu")
            new.device = dev
            new.bandwidth = state["effective_bandwidth"]
            new.mean, new.std = state["mean"].to(dev), state["std"].to(dev)
            new._parts = [p.to(dev) for p in state["parts"]]
            new._self_sums = list(state["self_sums"])
        return new

    def __repr__(self) -> str:
        return (
            f"MMDIndex(method={self.method!r}, partitions={self.sizes}, dim={self.dim}, "
            f"bandwidth={self.bandwidth})"
        )
