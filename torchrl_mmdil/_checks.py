"""What counts as a number where parameters enter: Python or numpy reals and integers, never a bool."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["is_real", "is_integer"]


def is_real(value) -> bool:
    """A real number (``numbers.Real``: int, float, numpy scalars), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def is_integer(value) -> bool:
    """An integer (``numbers.Integral``: int, numpy integers), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
