"""Callables become TensorDictModules once, at construction: the one helper every component uses."""

from __future__ import annotations

import functools
import hashlib
import inspect
import re
import sys
from typing import Callable

import torch
from tensordict import NestedKey, TensorDict, unravel_key
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

__all__ = [
    "as_module",
    "tensor_function",
    "callable_name",
    "identity",
    "oracle_identity",
    "other_pythons",
    "without_code_digests",
]


class _Callable(nn.Module):
    """A plain ``observation -> action`` callable as an ``nn.Module`` (so it can sit in a ``ModuleList``)."""

    def __init__(self, fn: Callable) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, observation: torch.Tensor):
        return self.fn(observation)  # as returned: the caller checks it (an oracle's answer is validated)

    def __repr__(self) -> str:
        return f"Callable({callable_name(self.fn)})"


def _unwrapped(fn):
    """The callable inside the TensorDictModules (and ``_Callable`` wrappers) around it."""
    while isinstance(fn, (TensorDictModule, _Callable)):
        fn = fn.module if isinstance(fn, TensorDictModule) else fn.fn
    return fn


def callable_name(fn) -> str:
    """A readable name for a policy, oracle or rule (for messages and fingerprints)."""
    fn = _unwrapped(fn)
    return getattr(fn, "__name__", type(fn).__name__)


_PLAIN = (int, float, str, bool, type(None), bytes)


def _value_identity(v, depth: int) -> str:
    if isinstance(v, _PLAIN):
        return repr(v)
    if isinstance(v, (tuple, list)):
        inner = ", ".join(_value_identity(x, depth) for x in v)
        return f"({inner})" if isinstance(v, tuple) else f"[{inner}]"
    if isinstance(v, dict):
        return (
            "{"
            + ", ".join(f"{k!r}: {_value_identity(x, depth)}" for k, x in sorted(v.items(), key=lambda kv: repr(kv[0])))
            + "}"
        )
    return identity(v, depth + 1) if depth < 4 else type(v).__qualname__


def _plain_data(v) -> bool:
    if isinstance(v, _PLAIN):
        return True
    if isinstance(v, (tuple, list, frozenset)):
        return all(_plain_data(x) for x in v)
    if isinstance(v, dict):
        return all(isinstance(k, _PLAIN) and _plain_data(x) for k, x in v.items())
    return False


def _global_names(code) -> set:
    names = set(code.co_names)
    for c in code.co_consts:
        if hasattr(c, "co_code"):
            names |= _global_names(c)
    return names


def _plain_globals(fn, code) -> tuple:
    """``(name, value)`` of the module globals ``fn``'s code names whose values are plain data (functions, modules
    and objects are left to their own names: a change there is not seen)."""
    env = getattr(fn, "__globals__", None) or {}
    return tuple(
        (n, repr(env[n]))
        for n in sorted(_global_names(code))
        if n in env and not n.startswith("__") and _plain_data(env[n])
    )


def _code_signature(code) -> tuple:
    """A code object without where it was written (file, line numbers): its bytecode, names and constants
    (nested code objects likewise), so the same function moved in its file or to another path is the same."""
    consts = tuple(_code_signature(c) if hasattr(c, "co_code") else repr(c) for c in code.co_consts)
    return (code.co_code.hex(), code.co_names, code.co_varnames, consts)


#: the interpreter a function's code digest was taken on: bytecode is the same for the same source on one Python
#: minor version (its magic number is fixed from the first release candidate on) and differs between them
PYTHON_TAG = f"py{sys.version_info.major}.{sys.version_info.minor}"

#: a function's code digest inside an identity (``... code@py3.11:0123abcd...``): what
#: :func:`without_code_digests` removes to compare identities taken on two Python versions
CODE_DIGEST = re.compile(r" code@(py\d+\.\d+):[0-9a-f]{16}")


def _parameters(fn) -> str:
    """A function's declared parameters, by name and kind (``a, b=, *args, c=, **kw``): defaults are in the digest."""
    try:
        parameters = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature
        return "..."
    prefix = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}
    out, star = [], False
    for p in parameters:
        if p.kind is inspect.Parameter.KEYWORD_ONLY and not star:
            out.append("*")
        star = star or p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.VAR_POSITIONAL)
        default = "=" if p.default is not inspect.Parameter.empty else ""
        out.append(f"{prefix.get(p.kind, '')}{p.name}{default}")
    return ", ".join(out)


def _digest(what) -> str:
    return hashlib.sha256((what if isinstance(what, str) else repr(what)).encode()).hexdigest()[:16]


def identity(obj, _depth: int = 0) -> str:
    """What an object *is*, for a checkpoint's fingerprint.

    - A function: ``qualname(parameters)@D code@pyX.Y:C``. ``D`` digests what is data and the same on every
      interpreter: its defaults, closure values and the plain values (numbers, strings, tuples of them) of the module
      globals it names (a rule reading a threshold defined beside it is another rule once that threshold is edited).
      ``C`` digests its code (bytecode, names, constants), which is exact on one Python minor version and differs
      between them: a resume compares it only when the checkpoint was written on the same minor version
      (:func:`without_code_digests`), so a Python upgrade never refuses a resume for it.
    - A ``partial``: its function and arguments.
    - An object whose class has a ``fingerprint()`` method: what that says (a person as the oracle: its settings,
      not its counters).
    - Any other object: its class and public attributes (a learner's hyper-parameters)."""
    obj = _unwrapped(obj)
    if isinstance(obj, functools.partial):
        return f"partial({identity(obj.func, _depth + 1)}, {_value_identity(obj.args, _depth)}, {_value_identity(obj.keywords, _depth)})"
    hook = getattr(type(obj), "fingerprint", None)
    if callable(hook):
        return f"{type(obj).__qualname__}({_value_identity(obj.fingerprint(), _depth)})"
    code = getattr(obj, "__code__", None)
    if code is not None:
        cells = tuple(c.cell_contents if c.cell_contents is not obj else "<self>" for c in (obj.__closure__ or ()))
        data = (
            _value_identity(obj.__defaults__, _depth),
            _value_identity(obj.__kwdefaults__, _depth),
            _value_identity(cells, _depth),
            *_plain_globals(obj, code),
        )
        # the functions among the defaults and closure values bring their own code digests: out of the data digest
        # (which must be the same on every interpreter), into this function's code digest
        text = repr(data)
        nested = [m.group(0) for m in CODE_DIGEST.finditer(text)]
        code_digest = _digest((_code_signature(code), nested))
        name = getattr(obj, "__qualname__", callable_name(obj))
        return f"{name}({_parameters(obj)})@{_digest(without_code_digests(text))} code@{PYTHON_TAG}:{code_digest}"
    attrs = getattr(obj, "__dict__", None)
    if attrs is None:
        return type(obj).__qualname__
    fields = {
        k: v for k, v in sorted(attrs.items()) if not k.startswith("_") and not isinstance(v, (torch.Tensor, nn.Module))
    }
    return f"{type(obj).__qualname__}({', '.join(f'{k}={_value_identity(v, _depth)}' for k, v in fields.items())})"


def other_pythons(text: str) -> list[str]:
    """The Python versions other than this one (``py3.10``) the function code digests in ``text`` (an identity, or
    JSON holding some) were taken on: where there are any, ``text`` is compared :func:`without_code_digests`."""
    return sorted(set(CODE_DIGEST.findall(text)) - {PYTHON_TAG})


def without_code_digests(text: str) -> str:
    """``text`` with every function code digest removed: what two identities taken on different Python versions
    are compared by (names, parameters, defaults, closure values, plain globals, attributes)."""
    return CODE_DIGEST.sub("", text)


def oracle_identity(oracle) -> str:
    """What a checkpoint records of an oracle: a function by :func:`identity` (its code, constants, closure and
    plain globals; a ``partial`` with its arguments), an object by what its ``fingerprint()`` says, else by its
    class alone — an oracle object's public attributes are often counters or test switches, which change while
    it answers and say nothing about the answers."""
    oracle = _unwrapped(oracle)
    if (
        isinstance(oracle, functools.partial)
        or hasattr(oracle, "__code__")
        or callable(getattr(type(oracle), "fingerprint", None))
    ):
        return identity(oracle)
    return f"{type(oracle).__module__}.{type(oracle).__qualname__}"


def as_module(
    fn, observation_key: NestedKey = "observation", action_key: NestedKey = "action", name: str = "policy"
) -> TensorDictModuleBase:
    """A TensorDictModule from a TensorDictModule (returned as is) or a callable ``observation -> action``
    (wrapped to read ``observation_key`` and write ``action_key``). ``name`` is the parameter named in the
    error for anything else."""
    if isinstance(fn, TensorDictModuleBase):
        return fn
    if fn is None or not callable(fn):
        raise ValueError(f"{name} must be a TensorDictModule or a callable observation -> action, got {fn!r}")
    return TensorDictModule(_Callable(fn), in_keys=[observation_key], out_keys=[action_key])


def tensor_module(module: TensorDictModuleBase, observation_key: NestedKey, action_key: NestedKey) -> nn.Module | None:
    """The ``nn.Module`` a ``TensorDictModule`` wraps when it reads exactly ``observation_key`` and writes
    exactly ``action_key`` (so it can be called on the tensor itself); None for any other module."""
    if (
        isinstance(module, TensorDictModule)
        and list(module.in_keys) == [unravel_key(observation_key)]
        and list(module.out_keys) == [unravel_key(action_key)]
        and isinstance(module.module, nn.Module)
    ):
        return module.module
    return None


def tensor_function(
    module: TensorDictModuleBase, observation_key: NestedKey, action_key: NestedKey
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``observation [N, d] -> action [N, k]`` for a module reading ``observation_key`` and writing
    ``action_key``. A ``TensorDictModule`` with exactly those keys is called on the tensor directly (no
    TensorDict built per call: the hot path of a mixture step); any other module gets a TensorDict."""
    inner = tensor_module(module, observation_key, action_key)
    if isinstance(inner, _Callable):  # a wrapped plain callable: the callable itself
        return inner.fn
    if inner is not None:
        return inner

    def call(obs: torch.Tensor) -> torch.Tensor:
        td = TensorDict({observation_key: obs}, batch_size=obs.shape[:1], device=obs.device)
        return module(td).get(action_key)

    return call
