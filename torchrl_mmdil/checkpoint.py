"""Checkpoints of a training loop: nothing the oracle answered is lost, and nothing is unpickled on load.

Layout of a checkpoint directory::

    LATEST                      name of the last committed iteration's directory (written last, atomically)
    iteration_0003/             one directory per commit (older ones removed once a newer one is committed)
      data/                     the PartitionedReplayBuffer (plain tensors + its own manifest)
      state.json                records, loop state, the arguments' fingerprint, format version
      rng.pt                    generator states (tensors only)
      manifest.json             sha256 and size of state.json and rng.pt
    pending/iteration_0004/     labels of the iteration in progress, one small tensor file per oracle answer

Experts are not stored: learners are deterministic given their seed, so resuming refits every expert from
the stored partitions, which gives the same experts without ever reading a model file.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Callable

import torch
from tensordict import NestedKey, TensorDict

from .partition import PartitionedReplayBuffer, _atomic_save, _atomic_write, verify_manifest

__all__ = ["Checkpoint", "FORMAT_VERSION"]

FORMAT_VERSION = 1


class Checkpoint:
    """One loop's checkpoint directory (see the module docstring). ``fingerprint``: the loop's arguments
    that must match on resume (a JSON-able dict)."""

    def __init__(self, path: str | Path, fingerprint: dict) -> None:
        self.path = Path(path)
        self.fingerprint = json.loads(json.dumps(fingerprint))  # normalised as it will be read back

    # ------------------------------------------------------------------ committed state
    def exists(self) -> bool:
        return (self.path / "LATEST").exists()

    def commit(self, iteration: int, buffer: PartitionedReplayBuffer, records: list[dict], loop_state: dict,
               rng: dict[str, torch.Tensor]) -> Path:
        """Write everything after ``iteration`` and make it the one ``LATEST`` names."""
        self.path.mkdir(parents=True, exist_ok=True)
        name = f"iteration_{iteration:04d}"
        d = self.path / name
        if d.exists():
            shutil.rmtree(d)
        tmp = self.path / f".{name}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        buffer.dumps(tmp / "data")
        state = {"format": "torchrl_mmdil.checkpoint", "format_version": FORMAT_VERSION, "iteration": iteration,
                 "fingerprint": self.fingerprint, "records": records, "loop_state": loop_state}
        files = {"state.json": _atomic_write(json.dumps(state, indent=1).encode(), tmp / "state.json"),
                 "rng.pt": _atomic_save({k: v.clone() for k, v in rng.items()}, tmp / "rng.pt")}
        _atomic_write(json.dumps({"format_version": FORMAT_VERSION, "files": files}, indent=1).encode(),
                      tmp / "manifest.json")
        tmp.rename(d)
        _atomic_write(name.encode(), self.path / "LATEST")
        for old in self.path.glob("iteration_*"):
            if old.name != name:
                shutil.rmtree(old)
        shutil.rmtree(self.pending_dir(iteration), ignore_errors=True)
        return d

    def load(self, device=None) -> tuple[dict, PartitionedReplayBuffer, dict]:
        """``(state, buffer, rng)`` of the last commit, every file verified; the fingerprint must match."""
        name = (self.path / "LATEST").read_text().strip()
        d = self.path / name
        if not name.startswith("iteration_") or "/" in name or not d.is_dir():
            raise ValueError(f"{self.path / 'LATEST'} names {name!r}, which is not a committed iteration here")
        verify_manifest(d)
        state = json.loads((d / "state.json").read_text())
        if state.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"{d}: checkpoint format {state.get('format_version')!r}, this version reads {FORMAT_VERSION}")
        saved = state["fingerprint"]
        diff = {k: (saved.get(k), self.fingerprint.get(k)) for k in sorted(set(saved) | set(self.fingerprint))
                if saved.get(k) != self.fingerprint.get(k)}
        if diff:
            lines = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"{self.path} was written by a loop with other arguments ({lines}); "
                             "use a new checkpoint_dir or the same arguments")
        rng = torch.load(d / "rng.pt", weights_only=True)
        return state, PartitionedReplayBuffer.loads(d / "data", device=device), rng

    # ------------------------------------------------------------------ labels in flight
    def pending_dir(self, iteration: int) -> Path:
        return self.path / "pending" / f"iteration_{iteration:04d}"

    def pending_writer(self, iteration: int, observation_key: NestedKey, action_key: NestedKey) -> Callable:
        """A sink ``(observations [n, d], actions [n, k]) -> None`` that writes each answer to disk at once."""
        d = self.pending_dir(iteration)
        shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True)
        count = [0]

        def sink(observations: torch.Tensor, actions: torch.Tensor) -> None:
            _atomic_save({"observation": observations.detach().cpu().clone(), "action": actions.detach().cpu().clone()},
                         d / f"{count[0]:07d}.pt")
            count[0] += 1

        return sink

    def pending(self, iteration: int, observation_key: NestedKey, action_key: NestedKey) -> TensorDict | None:
        """The labels written for ``iteration`` before it was interrupted (None if there are none)."""
        d = self.pending_dir(iteration)
        chunks = sorted(d.glob("*.pt")) if d.is_dir() else []
        if not chunks:
            return None
        obs, act = [], []
        for f in chunks:
            raw = torch.load(f, weights_only=True)
            obs.append(raw["observation"].reshape(-1, raw["observation"].shape[-1]))
            act.append(raw["action"].reshape(-1, raw["action"].shape[-1]))
        obs, act = torch.cat(obs), torch.cat(act)
        return TensorDict({observation_key: obs, action_key: act}, batch_size=[obs.shape[0]])
