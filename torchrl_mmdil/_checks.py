"""What counts as a number where parameters enter: Python or numpy reals and integers, never a bool."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["is_real", "is_integer", "check_int"]


def is_real(value) -> bool:
    """A real number (``numbers.Real``: int, float, numpy scalars), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_integer(value) -> bool:
    """An integer (``numbers.Integral``: int, numpy integers), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_int(name: str, value, minimum: int | None = None, allow_none: bool = False) -> int | None:
    """``value`` as an int, or a ``ValueError`` naming ``name``: an integer (no float, however whole, no
    string, no bool) of at least ``minimum``; ``None`` only where ``allow_none``."""
    if value is None and allow_none:
        return None
    if not is_integer(value) or (minimum is not None and value < minimum):
        want = "an int" + (f" >= {minimum}" if minimum is not None else "") + (" or None" if allow_none else "")
        raise ValueError(f"{name} must be {want}, got {value!r}")
    return int(value)
