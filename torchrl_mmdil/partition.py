"""The replay-buffer partitioner: one torchrl replay buffer per dataset D_k, with its MMD index in sync."""

from __future__ import annotations

import json
import logging
import os
import shutil
import tempfile
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, ReplayBufferEnsemble, RoundRobinWriter

from ._checks import check_int, is_integer
from .mmd import MMDIndex
from .storage import (
    atomic_save,
    atomic_write,
    load_tensors,
    read_verified,
    verify_manifest,
)

__all__ = ["PartitionedReplayBuffer", "as_pairs", "extend_quietly"]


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
        self.min_capacity = check_int("min_capacity", min_capacity, 1)  # 2.5 was truncated, -1 accepted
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
        # everything is checked before anything is written: a refused write leaves buffer and index unchanged
        for name, key in (("observations", self.observation_key), ("actions", self.action_key)):
            value = data[key]
            if value.ndim != 2:
                raise ValueError(
                    f"data {name} have shape {tuple(value.shape)} for {data.shape[0]} pairs: each needs a "
                    f"feature dimension ([n, d]; a scalar becomes [n, 1] with .unsqueeze(-1))"
                )
            if not value.is_floating_point():
                raise ValueError(f"data {name} have dtype {value.dtype}; expected floating point")
            if not torch.isfinite(value).all():
                raise ValueError(f"data contains NaN or infinite {name}")
        if self.buffers:
            ref = self.buffers[0][:1]
            for name, key in (("observation", self.observation_key), ("action", self.action_key)):
                if data[key].shape[1:] != ref[key].shape[1:]:
                    raise ValueError(
                        f"{name} of shape {tuple(data[key].shape[1:])} does not match the buffer's "
                        f"{tuple(ref[key].shape[1:])}"
                    )
                if data[key].dtype != ref[key].dtype:
                    raise ValueError(f"{name} of dtype {data[key].dtype} does not match the buffer's {ref[key].dtype}")
        return data

    def _new_buffer(self, capacity: int) -> ReplayBuffer:
        # compilable=True keeps the storage's length and the writer's cursor plain ints of this process: torchrl's
        # default keeps them in shared memory (mp.Value), so a forked child's write moved the parent's length over
        # rows the parent never received (uninitialised memory, an index out of step, a dump that failed to load)
        storage = LazyTensorStorage(max(capacity, self.min_capacity), compilable=True)
        return ReplayBuffer(storage=storage, writer=RoundRobinWriter(compilable=True), batch_size=None)

    def add_partition(self, data: TensorDictBase) -> int:
        """Store ``data`` (any batch shape, flattened) as a new dataset D_K; returns K."""
        data = self._check(data)
        self.index.add_partition(data[self.observation_key])  # validates the states first
        rb = self._new_buffer(2 * data.shape[0])
        extend_quietly(rb, data.clone())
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
            extend_quietly(bigger, rb[:])
            self.buffers[partition] = rb = bigger
        extend_quietly(rb, data.clone())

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

    def sample(
        self, batch_size: int, weighting: str = "size", generator: torch.Generator | None = None
    ) -> TensorDictBase:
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
        ens = ReplayBufferEnsemble(
            *self.buffers, p=p, num_buffer_sampled=batch_size, batch_size=batch_size, generator=generator
        )
        out = ens.sample().reshape(batch_size)
        return out.exclude("index", "buffer_ids")

    # ------------------------------------------------------------------ persistence
    FORMAT_VERSION = 2

    def dumps(self, path: str | Path) -> None:
        """Write every partition, the index state and the metadata to ``path``, with a manifest.

        Partitions are plain tensors (``torch.save`` of ``{"observation", "action"}``, read back with
        ``weights_only=True``); ``manifest.json`` holds the format version and the sha256 and size of every
        file. Everything is written into a fresh directory beside ``path`` (created exclusively, so nothing
        there is followed or overwritten), which then replaces ``path`` by renames: a dump killed part-way
        leaves the previous dump (or none) at ``path``, never a mix.
        """
        path = Path(path)
        if path.is_symlink() or (path.exists() and not path.is_dir()):
            raise ValueError(f"{path} is not a directory (or is a symlink): dumps writes a directory there")
        path.parent.mkdir(parents=True, exist_ok=True)
        fresh = Path(tempfile.mkdtemp(prefix=f".{path.name}.new-", dir=path.parent))
        try:
            self._dump_into(fresh)
            if path.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
                os.replace(path, old / "dump")  # the old dump aside, the new one in, the old one removed
                os.replace(fresh, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(fresh, path)
        except BaseException:
            shutil.rmtree(fresh, ignore_errors=True)
            raise

    def _dump_into(self, path: Path) -> None:
        files = {}
        for k in range(len(self.buffers)):
            data = self[k]
            files[f"partition_{k:04d}.pt"] = atomic_save(
                {"observation": data[self.observation_key].contiguous(), "action": data[self.action_key].contiguous()},
                path / f"partition_{k:04d}.pt",
            )
        state = self.index.state_dict()
        state.pop("parts")  # the rows are recomputed from the partitions' own files on load
        files["index.pt"] = atomic_save(state, path / "index.pt")
        meta = {
            "num_partitions": len(self.buffers),
            "sizes": self.sizes,
            "observation_key": list(self.observation_key)
            if isinstance(self.observation_key, tuple)
            else self.observation_key,
            "action_key": list(self.action_key) if isinstance(self.action_key, tuple) else self.action_key,
            "min_capacity": self.min_capacity,
        }
        files["meta.json"] = atomic_write(json.dumps(meta, indent=1).encode(), path / "meta.json")
        manifest = {
            "format": "torchrl_mmdil.PartitionedReplayBuffer",
            "format_version": self.FORMAT_VERSION,
            "files": files,
        }
        atomic_write(json.dumps(manifest, indent=1).encode(), path / "manifest.json")

    @staticmethod
    def _restore_aside(path: Path) -> None:
        """A :meth:`dumps` over an existing dump that was killed between its two renames left no dump at ``path`` and
        the previous one aside, in ``.<name>.old-*/dump``: put the newest such back (nothing else is touched)."""
        aside = [
            d / "dump"
            for d in path.parent.glob(f".{path.name}.old-*")
            if d.is_dir() and not d.is_symlink() and (d / "dump").is_dir() and not (d / "dump").is_symlink()
        ]
        if aside:
            newest = max(aside, key=lambda d: d.stat().st_mtime)
            os.replace(newest, path)
            shutil.rmtree(newest.parent, ignore_errors=True)

    @classmethod
    def loads(cls, path: str | Path, device: torch.device | str | None = None) -> "PartitionedReplayBuffer":
        """Rebuild a buffer written by :meth:`dumps`, verifying every file against the manifest first
        (missing, truncated, zeroed or altered files raise ``ValueError`` naming the file). Nothing is
        unpickled: tensors are read with ``torch.load(weights_only=True)``; the index is recomputed from the
        partitions and its saved self terms are checked against them. No dump at ``path`` but the previous one set
        aside by an interrupted :meth:`dumps`: that one is put back first."""
        path = Path(path)
        if not path.exists() and not path.is_symlink():
            cls._restore_aside(path)
        manifest = verify_manifest(path)
        try:
            meta = json.loads(read_verified(path, "meta.json", manifest).decode())
            key = lambda k: tuple(k) if isinstance(k, list) else k  # noqa: E731
            sizes, cap = meta["sizes"], meta["min_capacity"]
            if not (
                isinstance(sizes, list)
                and all(is_integer(n) and n >= 1 for n in sizes)
                and len(sizes) == meta["num_partitions"]
            ):
                raise ValueError(f"sizes {sizes!r} are not {meta['num_partitions']!r} positive counts")
            if not (is_integer(cap) and 1 <= cap <= MAX_MIN_CAPACITY):
                raise ValueError(f"min_capacity {cap!r} is not an int in [1, {MAX_MIN_CAPACITY}]")
            new = cls(
                observation_key=key(meta["observation_key"]), action_key=key(meta["action_key"]), min_capacity=cap
            )
        except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as e:
            raise ValueError(f"{path / 'meta.json'} is malformed: {e}") from e
        names = sorted(n for n in manifest["files"] if n.startswith("partition_"))
        if len(names) != meta["num_partitions"]:
            raise ValueError(f"{path}: {len(names)} partition files for {meta['num_partitions']} partitions")
        parts = []
        for name, n in zip(names, meta["sizes"]):
            raw = load_tensors(path, name, manifest, device)
            if not (
                isinstance(raw, dict)
                and set(raw) == {"observation", "action"}
                and all(isinstance(v, torch.Tensor) and v.ndim == 2 and v.shape[0] == n for v in raw.values())
            ):
                raise ValueError(f"{path / name}: not a partition file of {n} [n, d] observations and actions")
            parts.append(
                TensorDict(
                    {new.observation_key: raw["observation"], new.action_key: raw["action"]},
                    batch_size=raw["observation"].shape[:1],
                )
            )
        state = load_tensors(path, "index.pt", manifest, None)
        try:
            new.index = MMDIndex.from_state_dict(state, device=device, states=[p[new.observation_key] for p in parts])
        except (KeyError, TypeError, AttributeError, IndexError, RuntimeError, RecursionError) as e:
            raise ValueError(f"{path / 'index.pt'} is malformed: {type(e).__name__}: {e}") from e
        for p in parts:
            p = new._check(p)
            rb = new._new_buffer(2 * p.shape[0])
            extend_quietly(rb, p)
            new.buffers.append(rb)
        if new.sizes != meta["sizes"] or new.index.sizes != meta["sizes"]:
            raise ValueError(f"{path} is inconsistent: sizes {new.sizes} / index {new.index.sizes} vs {meta['sizes']}")
        return new

    def __repr__(self) -> str:
        return f"PartitionedReplayBuffer(sizes={self.sizes}, index={self.index!r})"


def as_pairs(
    observations: torch.Tensor,
    actions: torch.Tensor,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDict:
    """A TensorDict of (observation, action) pairs with a flat batch dimension."""
    observations, actions = torch.as_tensor(observations), torch.as_tensor(actions)
    if observations.shape[:-1] != actions.shape[:-1]:
        raise ValueError(
            f"observations {tuple(observations.shape)} and actions {tuple(actions.shape)} disagree on the batch shape"
        )
    n = observations.shape[:-1].numel()
    return TensorDict(
        {
            observation_key: observations.reshape(n, observations.shape[-1]),
            action_key: actions.reshape(n, actions.shape[-1]),
        },
        batch_size=[n],
    )


#: the largest min_capacity a dump may ask for (a partition's first allocation)
MAX_MIN_CAPACITY = 1 << 20


def extend_quietly(rb: ReplayBuffer, data: TensorDictBase) -> None:
    """``rb.extend(data)`` without torchrl's INFO line ("Initialized LazyTensorStorage ...") for every new
    dataset: the torchrl logger is raised to WARNING for the call only, the user's level restored after."""
    logger = logging.getLogger("torchrl")
    level = logger.level
    if logger.getEffectiveLevel() < logging.WARNING:
        logger.setLevel(logging.WARNING)
    try:
        rb.extend(data)
    finally:
        logger.setLevel(level)
