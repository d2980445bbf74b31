"""What counts as a number where parameters enter: Python or numpy reals and integers, never a bool."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["is_real", "is_integer", "check_int", "check_flag_keys"]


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


def check_flag_keys(name: str, keys, env, reserved=()) -> tuple:
    """``keys`` as a tuple of the env's flag names (info keys such as ``"collision"``, read as ``("next", key)``),
    or a ``ValueError`` naming ``name``: a sequence of strings, each a key of the env's observation spec holding
    one value per step (a typo or a missing key would count 0 silently; the reward is not an info flag, nor is an
    observation with features), none of ``reserved`` (names the result already uses)."""
    if isinstance(keys, str) or not all(isinstance(k, str) for k in keys):
        raise ValueError(f"{name} must be a sequence of info key names (e.g. ['collision']), got {keys!r}")
    spec = env.full_observation_spec
    batch = tuple(env.batch_size)

    def is_flag(k):
        shape = tuple(spec[k].shape)
        return shape in (batch, (*batch, 1))

    flags = sorted(k for k in spec.keys(True, True) if isinstance(k, str) and is_flag(k))
    for k in keys:
        if k in reserved:
            raise ValueError(f"{name}: {k!r} is a name the result already has ({list(reserved)}); it cannot be a flag")
        if k not in spec.keys(True, True):
            raise ValueError(f"{name}: the env has no info key {k!r}; its flags: {flags}")
        if not is_flag(k):
            raise ValueError(
                f"{name}: the env's {k!r} has shape {tuple(spec[k].shape)}, not one flag per step; its flags: {flags}"
            )
    return tuple(keys)
