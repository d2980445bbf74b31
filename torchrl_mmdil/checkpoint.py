"""Checkpoints of a training loop: nothing the oracle answered is lost, and nothing is unpickled on load.

Layout of a checkpoint directory::

    LATEST                      name of the last committed iteration's directory (written last, atomically)
    iteration_0003/             one directory per commit (older ones removed once a newer one is committed)
      data/                     the PartitionedReplayBuffer (plain tensors + its own manifest)
      state.json                records, loop state, the arguments' fingerprint, format version
      rng.pt                    generator states (tensors only)
      manifest.json             sha256 and size of state.json and rng.pt
    pending/iteration_0004/     labels of the iteration in progress, one small tensor file per oracle answer
                                (pending/iteration_0000/: the demonstration D_0 as the oracle drives it)
    LOCK                        held (``flock``) by the process training into the directory; it holds its pid

Every file read is a regular file inside the directory, checked against a manifest (size first, then sha256)
or, for ``LATEST`` and the pending chunks, against the shape it must have; anything malformed raises one
``ValueError`` naming the file.

Experts are not stored: learners are deterministic given their seed, so resuming refits every expert from
the stored partitions, which gives the same experts without ever reading a model file.

What a resume checks it goes on as it started (the loop's fingerprint, refused with every difference named): the
loop, env, keys and widths, seed, frames per iteration, the gate's thresholds and options, the index's settings,
and the learner, the oracle and the mistake rule by what they are (``torchrl_mmdil.modules.identity``):

- an object by what its class's ``fingerprint()`` says, else by its class and public attributes (an oracle object
  without ``fingerprint()`` by its class alone: its attributes are often counters);
- a function by its qualified name, its declared parameters, its defaults, closure values and the plain-valued
  module globals it reads; its code (bytecode, names, constants) only when the checkpoint was written on the same
  Python minor version, where bytecode is exact (across versions it is left out and a warning says so).

``state.json`` records the versions it was written with (Python, torchrl-mmdil, torch, torchrl, tensordict): they
are not compared (an upgrade between a run and its resume is allowed) and are named in a refusal. What a resume cannot
see: who answers for a person, what a function reads that is not plain data (an array or object it reaches through
a global, a file, a service), code a rule calls by name (a helper function edited since), and, after a Python
upgrade, a function body edited since. Give a changed oracle or rule a new ``checkpoint_dir``.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import json
import math
import os
import shutil
import signal
import stat
import sys
import threading
import warnings
from pathlib import Path
from typing import Callable

import torch
from tensordict import NestedKey, TensorDict

from ._checks import is_integer
from .modules import PYTHON_TAG, other_pythons, without_code_digests
from .partition import PartitionedReplayBuffer
from .storage import (
    atomic_save,
    atomic_write,
    load_error,
    load_tensors,
    read_regular,
    read_verified,
    remove_path,
    verify_manifest,
)
from .versions import written_with

__all__ = ["Checkpoint", "FORMAT_VERSION"]

FORMAT_VERSION = 1


def _versions_said(versions) -> str:
    if not isinstance(versions, dict):
        return "unknown versions"
    return ", ".join(f"{k} {v}" for k, v in versions.items() if isinstance(k, str) and isinstance(v, str))


#: how a float JSON has no number for (an infinite threshold: alpha = -inf under a query rate) is written
_NON_FINITE = "$float"


def _strict(value):
    if isinstance(value, float) and not math.isfinite(value):
        return {_NON_FINITE: repr(value)}  # 'inf', '-inf', 'nan'
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def _to_json(value, indent: int | None = None, sort_keys: bool = False) -> str:
    """Strict JSON (RFC 8259: no ``Infinity`` / ``NaN``, which other readers refuse): a non-finite float is
    written as ``{"$float": "-inf"}`` and read back as the float by :func:`_from_json`."""
    return json.dumps(_strict(value), indent=indent, allow_nan=False, sort_keys=sort_keys)


def _from_json(text: str):
    """:func:`_to_json`'s text back."""

    def hook(d: dict):
        if len(d) == 1 and _NON_FINITE in d and d[_NON_FINITE] in ("inf", "-inf", "nan"):
            return float(d[_NON_FINITE])
        return d

    return json.loads(text, object_hook=hook)


@contextlib.contextmanager
def interrupts_held(note: Callable[[], str]):
    """Ctrl-C (SIGINT) held until the block has run, so a commit is never left half done: the first Ctrl-C prints
    one line and is raised as ``KeyboardInterrupt`` (with ``note()`` added) once the block ends; a second one goes
    through at once. A Python handler that was installed instead of the default one is called then, as it would have
    been. Outside the main thread (where no signal handler can be set) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []

    def hold(signum, frame):
        if received:  # a second Ctrl-C: now
            raise KeyboardInterrupt
        received.append(signum)
        print(
            "Ctrl-C: finishing the checkpoint commit first (Ctrl-C again to stop at once)", file=sys.stderr, flush=True
        )

    previous = signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)  # None: not set from Python
    if not received or previous is signal.SIG_IGN:
        return
    if callable(previous) and previous is not signal.default_int_handler:
        previous(signal.SIGINT, None)  # the program's own handler (e.g. "stop after this iteration")
        return
    interrupt = KeyboardInterrupt()
    interrupt.add_note(note())
    raise interrupt


class Checkpoint:
    """One loop's checkpoint directory (see the module docstring). ``fingerprint``: the loop's arguments
    that must match on resume (a JSON-able dict)."""

    def __init__(self, path: str | Path, fingerprint: dict) -> None:
        self.path = Path(path)
        self.fingerprint = _from_json(_to_json(fingerprint))  # normalised as it will be read back
        self._lock_fd: int | None = None

    # ------------------------------------------------------------------ one writer at a time
    def lock(self) -> None:
        """Create the directory (so an unwritable place fails before any oracle is asked) and take its
        exclusive lock; another live process holding it -> ``ValueError`` with its pid. The lock is the
        kernel's (``flock``): it goes with the process, so a killed run leaves no stale lock behind."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path / "LOCK", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as e:
            raise ValueError(f"checkpoint_dir={str(self.path)!r} cannot be created or written: {e}") from e
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO, a device: flock and truncate fail with a bare EINVAL
            os.close(fd)
            raise ValueError(
                f"{self.path / 'LOCK'} is not a regular file: a checkpoint writes its own LOCK (remove it)"
            )
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise ValueError(
                f"checkpoint_dir={str(self.path)!r} is in use by another run (pid {holder}); "
                "wait for it to end or use another checkpoint_dir"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._lock_fd, 0)
            os.close(self._lock_fd)  # closing releases the flock
            self._lock_fd = None

    # ------------------------------------------------------------------ committed state
    def exists(self) -> bool:
        return (self.path / "LATEST").exists() or (self.path / "LATEST").is_symlink()

    def commit(
        self,
        iteration: int,
        buffer: PartitionedReplayBuffer,
        records: list[dict],
        loop_state: dict,
        rng: dict[str, torch.Tensor],
        steps: Callable[[], list[dict]] | None = None,
    ) -> Path:
        """Write everything after ``iteration`` and make it the one ``LATEST`` names. A Ctrl-C while it writes
        is held until the commit is whole, then raised with a note saying the iteration was committed.
        ``steps``: called first, inside the commit, to write the session log's new steps; returns every
        iteration's entry (``torchrl_mmdil.session``), which the commit lists."""
        note = (
            f"the interrupt came while iteration {iteration} was being committed; the commit was finished first, so "
            f"its labels are in {self.path}: train again with the same checkpoint_dir to resume after it"
        )
        with interrupts_held(lambda: note):
            return self._commit(iteration, buffer, records, loop_state, rng, None if steps is None else steps())

    def _commit(self, iteration, buffer, records, loop_state, rng, steps=None) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        name = f"iteration_{iteration:04d}"
        d = self.path / name
        if d.is_symlink():
            raise ValueError(f"{d} is a symlink: a checkpoint writes its own directories (remove it)")
        if d.exists():
            shutil.rmtree(d)
        tmp = self.path / f".{name}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        buffer.dumps(tmp / "data")
        state = {
            "format": "torchrl_mmdil.checkpoint",
            "format_version": FORMAT_VERSION,
            "versions": written_with(),
            "iteration": iteration,
            "fingerprint": self.fingerprint,
            "records": records,
            "loop_state": loop_state,
            **({"steps": steps} if steps is not None else {}),
        }
        files = {
            "state.json": atomic_write(_to_json(state, indent=1).encode(), tmp / "state.json"),
            "rng.pt": atomic_save({k: v.clone() for k, v in rng.items()}, tmp / "rng.pt"),
        }
        atomic_write(
            json.dumps({"format_version": FORMAT_VERSION, "files": files}, indent=1).encode(), tmp / "manifest.json"
        )
        tmp.rename(d)
        atomic_write(name.encode(), self.path / "LATEST")
        for old in self.path.glob("iteration_*"):
            if old.name != name:
                if old.is_symlink():
                    old.unlink()
                else:
                    shutil.rmtree(old)
        shutil.rmtree(self.pending_dir(iteration), ignore_errors=True)
        return d

    def tidy(self) -> None:
        """Remove what an interrupted commit or run left behind, once ``LATEST`` has been read: older iterations'
        directories, a commit's temporary directory, and the pending labels of iterations already committed
        (their labels are in the commit). The pending labels of the next iteration are kept."""
        latest = self.latest()
        number = latest.name.split("_", 1)[1]
        committed = int(number) if number.isdigit() else -1
        for d in [*self.path.glob("iteration_*"), *self.path.glob(".iteration_*.tmp")]:
            if d.name != latest.name:
                remove_path(d)
        pending = self.path / "pending"
        if pending.is_symlink() or not pending.is_dir():  # not a directory this checkpoint wrote: left alone
            return
        for d in pending.glob("iteration_*"):
            suffix = d.name.split("_")[1]
            if suffix.isdigit() and int(suffix) <= committed:
                remove_path(d)

    def latest(self) -> Path:
        """The directory ``LATEST`` names (a committed iteration here, checked)."""
        name = read_regular(self.path / "LATEST", 64).decode(errors="replace").strip()
        d = self.path / name
        if not name.startswith("iteration_") or "/" in name or d.is_symlink() or not d.is_dir():
            raise ValueError(f"{self.path / 'LATEST'} names {name!r}, which is not a committed iteration here")
        return d

    def read_state(self) -> dict:
        """The last commit's ``state.json``, its files verified (whatever loop wrote it: no fingerprint compared)."""
        return self._read_state(self.latest())[0]

    def _check_format(self, d: Path, found, versions=None) -> None:
        """A commit of another format (a newer torchrl-mmdil's) is refused first, before its layout is read, with
        both versions named and nothing on disk changed."""
        if found == FORMAT_VERSION:
            return
        newer = is_integer(found) and found > FORMAT_VERSION
        raise ValueError(
            f"{d}: checkpoint format {found!r} (written with {_versions_said(versions)}); this version "
            f"({_versions_said(written_with())}) reads format {FORMAT_VERSION}"
            + (": upgrade torchrl-mmdil to resume it (pip install -U torchrl-mmdil)" if newer else "")
            + f". Nothing in {self.path} was changed."
        )

    def _peek(self, d: Path, name: str) -> dict:
        """``d/name`` as JSON before any check (to read its format first); ``{}`` where it cannot be read."""
        try:
            found = json.loads(read_regular(d / name, 1 << 26))
        except (ValueError, OSError, RecursionError):
            return {}
        return found if isinstance(found, dict) else {}

    def _read_state(self, d: Path) -> tuple[dict, dict]:
        manifest_said, state_said = self._peek(d, "manifest.json"), self._peek(d, "state.json")
        for said in (manifest_said, state_said):
            if "format_version" in said:
                self._check_format(d, said["format_version"], state_said.get("versions"))
        manifest = verify_manifest(d)
        try:
            state = _from_json(read_verified(d, "state.json", manifest).decode())
            if (
                not isinstance(state, dict)
                or not isinstance(state.get("fingerprint"), dict)
                or not isinstance(state.get("records"), list)
            ):
                raise ValueError("no fingerprint and records")
        except (ValueError, UnicodeDecodeError, RecursionError) as e:
            raise ValueError(f"{d / 'state.json'} is malformed: {e}") from e
        steps = state.get("steps")
        if steps is not None and not (
            isinstance(steps, list)
            and all(
                isinstance(e, dict)
                and is_integer(e.get("iteration"))
                and is_integer(e.get("rows"))
                and isinstance(e.get("files"), dict)
                and isinstance(e.get("episodes"), list)
                and len(e["episodes"]) == 2
                and all(is_integer(x) for x in e["episodes"])
                for e in steps
            )
        ):
            raise ValueError(f"{d / 'state.json'} is malformed: its steps are not the session log's entries")
        return state, manifest

    def load(self, device=None) -> tuple[dict, PartitionedReplayBuffer, dict]:
        """``(state, buffer, rng)`` of the last commit, every file verified; the fingerprint must match."""
        d = self.latest()
        state, manifest = self._read_state(d)
        written = state.get("versions")
        self._check_format(d, state.get("format_version"), written)
        saved = state["fingerprint"]
        # a function's code digest is exact on one Python minor version only: written on another, it is left out of
        # the comparison (names, parameters, defaults, closure values, plain globals and attributes still count)
        other_python = other_pythons(_to_json(saved))

        def said(value) -> str:  # (keys sorted: a later release may order a config's keys otherwise)
            text = _to_json(value, sort_keys=True)
            return without_code_digests(text) if other_python else text

        diff = {
            k: (saved.get(k), self.fingerprint.get(k))
            for k in sorted(set(saved) | set(self.fingerprint))
            if said(saved.get(k)) != said(self.fingerprint.get(k))
        }
        if diff:
            lines = ", ".join(f"{k}: checkpoint {a!r} vs now {b!r}" for k, (a, b) in diff.items())
            versions = (
                ""
                if written == written_with()
                else f" (it was written with {_versions_said(written)}; now {_versions_said(written_with())})"
            )
            raise ValueError(
                f"{self.path} was written by a loop with other arguments ({lines}){versions}; "
                f"use a new checkpoint_dir or the same arguments. Nothing in {self.path} was changed."
            )
        if other_python:
            warnings.warn(
                f"{self.path} was written on {', '.join(other_python)} and is resumed on {PYTHON_TAG}: the code of its "
                "functions (a mistake= rule, a function oracle or learner) cannot be compared across Python versions, "
                "only their names, parameters, defaults, closure values and plain globals were; if you edited one's "
                "body since, stop and use a new checkpoint_dir",
                stacklevel=2,
            )
        rng = load_tensors(d, "rng.pt", manifest, None)
        if not (
            isinstance(rng, dict) and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in rng.items())
        ):
            raise ValueError(f"{d / 'rng.pt'} is not a dict of generator states")
        return state, PartitionedReplayBuffer.loads(d / "data", device=device), rng

    # ------------------------------------------------------------------ labels in flight
    def pending_dir(self, iteration: int) -> Path:
        return self.path / "pending" / f"iteration_{iteration:04d}"

    def pending_writer(
        self, iteration: int, observation_key: NestedKey, action_key: NestedKey, keep: bool = False
    ) -> Callable:
        """A sink ``(observations [n, d], actions [n, k]) -> None`` that writes each answer to disk at once
        (``keep``: after the chunks already there, which are kept)."""
        d = self.pending_dir(iteration)
        if not keep:
            shutil.rmtree(d, ignore_errors=True)
        d.mkdir(parents=True, exist_ok=True)
        count = [len(list(d.glob("*.pt")))]

        def sink(observations: torch.Tensor, actions: torch.Tensor) -> None:
            atomic_save(
                {"observation": observations.detach().cpu().clone(), "action": actions.detach().cpu().clone()},
                d / f"{count[0]:07d}.pt",
            )
            count[0] += 1

        return sink

    def pending(self, iteration: int, observation_key: NestedKey, action_key: NestedKey) -> TensorDict | None:
        """The labels written for ``iteration`` before it was interrupted (None if there are none)."""
        d = self.pending_dir(iteration)
        chunks = sorted(d.glob("*.pt")) if d.is_dir() and not d.is_symlink() else []
        if not chunks:
            return None
        obs, act = [], []
        for f in chunks:
            try:
                raw = torch.load(io.BytesIO(read_regular(f, 1 << 28)), weights_only=True)
                if not (isinstance(raw, dict) and set(raw) == {"observation", "action"}):
                    raise ValueError("not {observation, action}")
                o, a = raw["observation"], raw["action"]
                o, a = o.reshape(-1, o.shape[-1]), a.reshape(-1, a.shape[-1])
                if o.shape[0] != a.shape[0] or (
                    obs and (o.shape[1:], a.shape[1:]) != (obs[0].shape[1:], act[0].shape[1:])
                ):
                    raise ValueError(
                        f"observations {tuple(o.shape)} and actions {tuple(a.shape)} do not pair with the other chunks'"
                    )
            except Exception as e:  # a damaged chunk: torch's reader raises many kinds
                raise ValueError(f"{f} (a pending label chunk) cannot be read: {load_error(e)}") from None
            obs.append(o)
            act.append(a)
        obs, act = torch.cat(obs), torch.cat(act)
        return TensorDict({observation_key: obs, action_key: act}, batch_size=[obs.shape[0]])
