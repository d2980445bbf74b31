"""Files that are never half-written and never read unchecked: atomic writes (a temporary file, fsync, a rename),
manifests of sha256 and size, and reads that accept only a regular file of the expected size and digest. Used by
the replay buffer's dumps (``partition``) and the checkpoints (``checkpoint``)."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import pickle
import re
import shutil
import stat
import tempfile
from pathlib import Path

import torch

from ._checks import is_integer

__all__ = [
    "MAX_MANIFEST_BYTES",
    "atomic_save",
    "atomic_write",
    "load_tensors",
    "read_regular",
    "read_verified",
    "remove_path",
    "sha256",
    "verify_manifest",
]


def remove_path(path: Path) -> None:
    """A file, a symlink or a directory tree (a symlink itself, never what it points to)."""
    if path.is_symlink() or not path.is_dir():
        path.unlink()
    else:
        shutil.rmtree(path)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def atomic_write(data: bytes, path: Path) -> dict:
    """Write ``data`` to ``path`` through a temporary file and a rename; returns its manifest entry. The
    temporary file is created exclusively under an unpredictable name (``mkstemp``: no symlink followed)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return {"sha256": sha256(data), "size": len(data)}


def atomic_save(obj, path: Path) -> dict:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write(buf.getvalue(), path)


#: the largest manifest (bytes) read
MAX_MANIFEST_BYTES = 1 << 20


def read_regular(f: Path, max_bytes: int | None = None) -> bytes:
    """The bytes of ``f``, which must be a regular file (no symlink, FIFO or device) of at most ``max_bytes``."""
    try:
        st = os.lstat(f)
    except FileNotFoundError:
        raise ValueError(f"{f} is missing") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{f} is not a regular file (a symlink, FIFO or device is never read)")
    if max_bytes is not None and st.st_size > max_bytes:
        raise ValueError(f"{f} has {st.st_size} bytes, more than the {max_bytes} expected")
    return f.read_bytes()


def read_verified(path: Path, name: str, manifest: dict) -> bytes:
    """The bytes of ``path/name`` after checking them against the manifest entry (size first, then sha256)."""
    entry = manifest["files"].get(name)
    if entry is None:
        raise ValueError(f"{path / name} is not listed in {path / 'manifest.json'}: it is not read")
    data = read_regular(path / name, entry["size"])
    if len(data) != entry["size"]:
        raise ValueError(
            f"{path / name} has {len(data)} bytes, the manifest says {entry['size']} (truncated or replaced)"
        )
    if sha256(data) != entry["sha256"]:
        raise ValueError(f"{path / name} does not match its sha256 in the manifest (altered or zeroed)")
    return data


def load_error(e: BaseException) -> str:
    """What ``torch.load(weights_only=True)``'s error ``e`` says of a file, without torch's advice to load it with
    ``weights_only=False`` (never right for a file that was refused: it runs whatever the file holds)."""
    text = str(e)
    if isinstance(e, pickle.UnpicklingError) and "weights_only" in text:
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        why = next((line for line in lines[1:] if "GLOBAL" in line or "Unsupported" in line), "")
        # torch's advice (allow-list the class, load with weights_only=False) is cut: the file is refused
        why = re.split(r"\. (?:Please|To|If|Check|Re-running)\b", why.replace("WeightsUnpickler error: ", ""))[0]
        return (
            f"it holds more than tensors ({why.rstrip('.') or 'an object torch will not load as data'}); this "
            "library never unpickles objects, so the file is refused: it was not written by it, or was altered"
        )
    return f"{type(e).__name__}: {text}"


def load_tensors(path: Path, name: str, manifest: dict, device):
    """``torch.load(weights_only=True)`` of the verified bytes of ``path/name`` (what was checked is what is read)."""
    data = read_verified(path, name, manifest)
    try:
        return torch.load(io.BytesIO(data), weights_only=True, map_location=device or "cpu")
    except Exception as e:  # torch's unpickler raises many kinds for a damaged file
        raise ValueError(f"{path / name} cannot be read as tensors: {load_error(e)}") from None


def verify_manifest(path: str | Path) -> dict:
    """Check every file listed in ``path/manifest.json`` (a regular file in the directory, its size before it
    is read, sha256); returns the manifest."""
    path = Path(path)
    mf = path / "manifest.json"
    if path.is_symlink() or not path.is_dir():
        raise ValueError(f"{path} is not a directory (a symlinked one is refused)")
    if not mf.exists() and not mf.is_symlink():
        raise ValueError(f"{mf} is missing: not a directory written by dumps (or a checkpoint)")
    try:
        manifest = json.loads(read_regular(mf, MAX_MANIFEST_BYTES).decode())
        files = manifest["files"]
        if not isinstance(files, dict) or not all(
            isinstance(e, dict) and is_integer(e.get("size")) and e["size"] >= 0 and isinstance(e.get("sha256"), str)
            for e in files.values()
        ):
            raise ValueError("its entries are not {name: {sha256, size}}")
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as e:
        raise ValueError(f"{mf} is not a valid manifest: {e}") from e
    for name in files:
        if not isinstance(name, str) or "/" in name or "\\" in name or name.startswith(".") or not name:
            raise ValueError(f"{mf} names a file outside the directory: {name!r}")
        read_verified(path, name, manifest)
    return manifest
