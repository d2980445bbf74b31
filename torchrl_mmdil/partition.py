"""The replay-buffer partitioner: one torchrl replay buffer per dataset D_k, with its MMD index in sync."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, ReplayBufferEnsemble

from .mmd import MMDIndex

__all__ = ["PartitionedReplayBuffer"]


class PartitionedReplayBuffer:
    """Datasets D_0 ... D_K of (observation, action) pairs, one ``ReplayBuffer(LazyTensorStorage)`` each.

    Every partition is readable whole (``buffer[k]``) and sampleable (``buffer.buffers[k].sample(n)``);
    ``sample(n)`` draws across partitions through torchrl's ``ReplayBufferEnsemble`` (DAgger's aggregate).
    The ``MMDIndex`` over the observations is updated with every write, so routing always sees the data.
    A partition's storage grows by doubling, so no capacity has to be guessed up front.

    Args:
        index: the MMD index kept in sync (default ``MMDIndex()``).
        observation_key / action_key: the keys of the stored pairs.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = PartitionedReplayBuffer()
        >>> rb.add_partition(TensorDict(observation=torch.randn(10, 4), action=torch.rand(10, 2), batch_size=[10]))
        0
        >>> rb[0]["action"].shape, rb.index.num_partitions
        (torch.Size([10, 2]), 1)
    """

    def __init__(
        self,
        index: MMDIndex | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        min_capacity: int = 256,
    ) -> None:
        self.index = MMDIndex() if index is None else index
        if self.index.num_partitions:
            raise ValueError("index must be empty: the buffer fills it as partitions are added")
        self.observation_key = observation_key
        self.action_key = action_key
        self.min_capacity = int(min_capacity)
        self.buffers: list[ReplayBuffer] = []

    # ------------------------------------------------------------------ writing
    def _check(self, data: TensorDictBase) -> TensorDictBase:
        if not isinstance(data, TensorDictBase):
            raise ValueError(f"data must be a TensorDict, got {type(data).__name__}")
        for name, key in (("observation_key", self.observation_key), ("action_key", self.action_key)):
            if key not in data.keys(include_nested=True):
                raise ValueError(f"data has no {name} {key!r}")
        data = data.select(self.observation_key, self.action_key).reshape(-1)
        if data.shape[0] == 0:
            raise ValueError("data is empty: a partition needs at least one point")
        act = data[self.action_key]
        if not torch.isfinite(act).all():
            raise ValueError("data contains NaN or infinite actions")
        if self.buffers:
            ref = self.buffers[0][:1]
            for name, key in (("observation", self.observation_key), ("action", self.action_key)):
                if data[key].shape[1:] != ref[key].shape[1:]:
                    raise ValueError(
                        f"{name} of shape {tuple(data[key].shape[1:])} does not match the buffer's "
                        f"{tuple(ref[key].shape[1:])}"
                    )
        return data

    def _new_buffer(self, capacity: int) -> ReplayBuffer:
        return ReplayBuffer(storage=LazyTensorStorage(max(capacity, self.min_capacity)), batch_size=None)

    def add_partition(self, data: TensorDictBase) -> int:
        """Store ``data`` (any batch shape, flattened) as a new dataset D_K; returns K."""
        data = self._check(data)
        self.index.add_partition(data[self.observation_key])  # validates the states first
        rb = self._new_buffer(2 * data.shape[0])
        rb.extend(data.clone())
        self.buffers.append(rb)
        return len(self.buffers) - 1

    def extend(self, partition: int, data: TensorDictBase) -> None:
        """Append ``data`` to partition ``partition`` (its MMD self term is updated incrementally)."""
        if not (0 <= int(partition) < len(self.buffers)):
            raise ValueError(f"partition must be in [0, {len(self.buffers)}), got {partition!r}")
        data = self._check(data)
        self.index.extend_partition(partition, data[self.observation_key])
        rb = self.buffers[partition]
        cap = rb.storage.max_size
        if len(rb) + data.shape[0] > cap:
            bigger = self._new_buffer(2 * (len(rb) + data.shape[0]))
            bigger.extend(rb[:])
            self.buffers[partition] = rb = bigger
        rb.extend(data.clone())

    # ------------------------------------------------------------------ reading
    def __len__(self) -> int:
        return len(self.buffers)

    def __getitem__(self, partition: int) -> TensorDictBase:
        return self.buffers[partition][:]

    @property
    def sizes(self) -> list[int]:
        return [len(rb) for rb in self.buffers]

    def all(self) -> TensorDictBase:
        """Every stored pair, partitions concatenated in order (the aggregate dataset)."""
        if not self.buffers:
            raise ValueError("the buffer has no partition")
        return torch.cat([rb[:] for rb in self.buffers])

    def sample(self, batch_size: int, weighting: str = "size", generator: torch.Generator | None = None) -> TensorDictBase:
        """Sample ``batch_size`` pairs across partitions with ``ReplayBufferEnsemble``.

        ``weighting="size"``: every stored pair equally likely (partitions drawn in proportion to size);
        ``"uniform"``: every partition equally likely.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
        if weighting not in ("size", "uniform"):
            raise ValueError(f"weighting must be 'size' or 'uniform', got {weighting!r}")
        if not self.buffers:
            raise ValueError("the buffer has no partition")
        p = torch.tensor(self.sizes, dtype=torch.float) if weighting == "size" else torch.ones(len(self))
        # one draw of a partition per sample, so the mixture over partitions is exactly p
        ens = ReplayBufferEnsemble(*self.buffers, p=p, num_buffer_sampled=batch_size, batch_size=batch_size, generator=generator)
        out = ens.sample().reshape(batch_size)
        return out.exclude("index", "buffer_ids")

    # ------------------------------------------------------------------ persistence
    def dumps(self, path: str | Path) -> None:
        """Write every partition (torchrl's ``ReplayBuffer.dumps``), the index and the metadata to ``path``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        for k, rb in enumerate(self.buffers):
            rb.dumps(path / f"partition_{k:04d}")
        torch.save(self.index.state_dict(), path / "index.pt")
        meta = {
            "num_partitions": len(self.buffers),
            "sizes": self.sizes,
            "capacities": [rb.storage.max_size for rb in self.buffers],
            "observation_key": list(self.observation_key) if isinstance(self.observation_key, tuple) else self.observation_key,
            "action_key": list(self.action_key) if isinstance(self.action_key, tuple) else self.action_key,
            "min_capacity": self.min_capacity,
        }
        (path / "meta.json").write_text(json.dumps(meta, indent=1))

    @classmethod
    def loads(cls, path: str | Path, device: torch.device | str | None = None) -> "PartitionedReplayBuffer":
        """Rebuild a buffer written by :meth:`dumps`."""
        path = Path(path)
        meta = json.loads((path / "meta.json").read_text())
        key = lambda k: tuple(k) if isinstance(k, list) else k  # noqa: E731
        new = cls(observation_key=key(meta["observation_key"]), action_key=key(meta["action_key"]), min_capacity=meta["min_capacity"])
        new.index = MMDIndex.from_state_dict(torch.load(path / "index.pt", weights_only=False), device=device)
        for k, cap in enumerate(meta["capacities"]):
            rb = ReplayBuffer(storage=LazyTensorStorage(cap), batch_size=None)
            rb.loads(path / f"partition_{k:04d}")
            new.buffers.append(rb)
        if new.sizes != meta["sizes"] or new.index.sizes != meta["sizes"]:
            raise ValueError(f"{path} is inconsistent: sizes {new.sizes} / index {new.index.sizes} vs {meta['sizes']}")
        return new

    def __repr__(self) -> str:
        return f"PartitionedReplayBuffer(sizes={self.sizes}, index={self.index!r})"


def as_pairs(observations: torch.Tensor, actions: torch.Tensor, observation_key: NestedKey = "observation", action_key: NestedKey = "action") -> TensorDict:
    """A TensorDict of (observation, action) pairs with a flat batch dimension."""
    observations, actions = torch.as_tensor(observations), torch.as_tensor(actions)
    if observations.shape[:-1] != actions.shape[:-1]:
        raise ValueError(f"observations {tuple(observations.shape)} and actions {tuple(actions.shape)} disagree on the batch shape")
    n = observations.shape[:-1].numel()
    return TensorDict({observation_key: observations.reshape(n, observations.shape[-1]),
                       action_key: actions.reshape(n, actions.shape[-1])}, batch_size=[n])
