"""What a learner is handed and how it is called: the loop's labelled pairs as one TensorDict, the ``Learner``
protocol over it, and the adapter that keeps a ``fit(observations, actions)`` learner working."""

from __future__ import annotations

import inspect
import math
from typing import Protocol, runtime_checkable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase

from .._checks import is_real
from ..keys import ITERATION

__all__ = [
    "ITERATION",
    "Learner",
    "PairLearner",
    "as_learner",
    "check_data",
    "check_device",
    "fit_data",
    "intervention_weights",
    "labelled_data",
    "takes_tensordict",
]


@runtime_checkable
class Learner(Protocol):
    """Train(D): what a loop needs of a learner, the one way to bring a policy.

    ``fit(data)`` is handed the labelled pairs so far as a TensorDict of batch ``[n]``: the loop's
    ``observation_key`` and ``action_key`` (the oracle's action a*) and ``("mmdil", "iteration")`` (int64, the
    dataset D_i each pair joined: 0 for the demonstration D_0, i for iteration i's labels). It returns the expert: a
    TensorDictModule reading the observation key and writing the action key. A learner with a ``warm_start = True``
    attribute is also given ``init=``, the previous fit.

    A learner whose ``fit`` takes two positional arguments, ``fit(observations [n, d], actions [n, k])``, keeps
    working: the loop calls it through :class:`PairLearner` (``groups=`` each pair's iteration, for a learner with an
    ``intervention_weight``). The learners of this package take either form.
    """

    def fit(self, data: TensorDictBase, *, init=None) -> TensorDictModuleBase: ...


def labelled_data(
    observations,
    actions,
    iterations=None,
    *,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> TensorDict:
    """``[n, ...]`` observations and actions (and ``[n]`` iterations) as the TensorDict a learner is handed."""
    obs, act = torch.as_tensor(observations), torch.as_tensor(actions)
    if obs.ndim == 0 or act.ndim == 0:
        raise ValueError(f"observations and actions must be [n, ...], got {tuple(obs.shape)} and {tuple(act.shape)}")
    if obs.shape[0] != act.shape[0]:
        raise ValueError(f"observations ({obs.shape[0]}) and actions ({act.shape[0]}) differ in length")
    entries = {observation_key: obs, action_key: act}
    if iterations is not None:
        entries[ITERATION] = _check_iterations(iterations, obs.shape[0], "groups")
    return TensorDict(entries, batch_size=[obs.shape[0]])


def fit_data(data, actions, groups, observation_key: NestedKey, action_key: NestedKey) -> TensorDictBase:
    """What a learner's ``fit(data, actions=None, *, groups=None)`` was given, as one TensorDict: ``data`` itself
    (a TensorDict carries its iterations) or the ``observations``, ``actions`` and ``groups`` it was called with."""
    if actions is None and isinstance(data, TensorDictBase):
        if groups is not None:
            raise ValueError("groups= goes with fit(observations, actions); a TensorDict carries them as iterations")
        return data
    if actions is None:
        raise ValueError("fit takes a TensorDict of labelled pairs, or observations and actions")
    return labelled_data(data, actions, groups, observation_key=observation_key, action_key=action_key)


def _check_iterations(values, n: int, name: str = "iteration") -> torch.Tensor:
    g = torch.as_tensor(values)
    if g.shape != (n,) or g.is_floating_point() or g.dtype == torch.bool or (g < 0).any():
        raise ValueError(f"{name} must be [n] non-negative integers (n = {n}), got shape {tuple(g.shape)}")
    return g.long()


def check_data(data, observation_key: NestedKey, action_key: NestedKey, *, flat: bool = False) -> TensorDictBase:
    """``data`` as a learner may use it, or a ``ValueError`` saying what is wrong: a TensorDict of batch ``[n]``,
    ``n >= 1``, with finite floating observations and actions (``flat``: ``[n, d]`` and ``[n, k]``) and, where
    present, ``[n]`` non-negative integer iterations. Observations and actions are made float32."""
    if not isinstance(data, TensorDictBase):
        raise ValueError(f"data must be a TensorDict of labelled pairs, got {type(data).__name__}")
    if data.batch_dims != 1:
        raise ValueError(f"data must have one batch dimension [n], got batch_size={tuple(data.batch_size)}")
    keys = [unravel_key(k) for k in data.keys(True, True)]
    for name, key in (("observation_key", observation_key), ("action_key", action_key)):
        if unravel_key(key) not in keys:
            raise ValueError(f"data has no {name}={key!r} entry (it has {keys})")
    n = data.shape[0]
    if n == 0:
        raise ValueError("observations is empty: Train(D) needs at least one pair")
    obs, act = data.get(observation_key), data.get(action_key)
    if flat and (obs.ndim != 2 or act.ndim != 2):
        raise ValueError(
            f"observations and actions must be [n, d] and [n, k], got {tuple(obs.shape)} and {tuple(act.shape)}"
        )
    obs, act = obs.to(torch.float32), act.to(torch.float32)
    if not (torch.isfinite(obs).all() and torch.isfinite(act).all()):
        raise ValueError("observations or actions contain NaN or infinite values")
    out = data.clone(False)
    out.set(observation_key, obs)
    out.set(action_key, act)
    if ITERATION in keys:
        out.set(ITERATION, _check_iterations(data.get(ITERATION), n))
    return out


def takes_tensordict(learner) -> bool:
    """The learner's ``fit`` takes the data as one TensorDict (exactly one positional argument without a
    default); False for a ``fit(observations, actions)`` learner (two, or ``*args``)."""
    try:
        params = inspect.signature(learner.fit).parameters.values()
    except (TypeError, ValueError):
        return False
    if any(p.kind is p.VAR_POSITIONAL for p in params):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len([p for p in positional if p.default is p.empty]) == 1


class PairLearner:
    """A ``fit(observations, actions)`` learner called with the loop's TensorDict: its observations and actions,
    ``init=`` for a ``warm_start`` learner and ``groups=`` (each pair's iteration) for one with an
    ``intervention_weight`` — the keywords it asks for, no others."""

    def __init__(self, learner, observation_key: NestedKey = "observation", action_key: NestedKey = "action"):
        if not hasattr(learner, "fit"):
            raise ValueError(f"learner must have a fit method, got {learner!r}")
        self.learner, self.observation_key, self.action_key = learner, observation_key, action_key

    @property
    def warm_start(self) -> bool:
        return bool(getattr(self.learner, "warm_start", False))

    def fit(self, data: TensorDictBase, *, init=None):
        kwargs = {}
        if init is not None and self.warm_start:
            kwargs["init"] = init
        if getattr(self.learner, "intervention_weight", None) is not None and ITERATION in data.keys(True):
            kwargs["groups"] = data.get(ITERATION)
        return self.learner.fit(data.get(self.observation_key), data.get(self.action_key), **kwargs)


def as_learner(learner, observation_key: NestedKey = "observation", action_key: NestedKey = "action"):
    """The learner as the loop calls it: itself when its ``fit`` takes the TensorDict, else a
    :class:`PairLearner` around it."""
    if not hasattr(learner, "fit"):
        raise ValueError(f"learner must have a fit(data) method, got {learner!r}")
    return learner if takes_tensordict(learner) else PairLearner(learner, observation_key, action_key)


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device`` that is there, or a ``ValueError`` naming ``device``."""
    if device is None:
        return torch.device("cpu")
    try:
        d = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda:0', got {device!r}") from e
    if d.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (d.index or 0) >= n:
            raise ValueError(f"device={device!r}: this machine has {n} CUDA device(s); use device='cpu'")
    elif d.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"device={device!r}: MPS is not available here; use device='cpu'")
    elif d.type != "cpu":
        raise ValueError(f"device must be 'cpu', 'cuda[:i]' or 'mps', got {device!r}")
    return d


def intervention_weights(groups: torch.Tensor, weight) -> torch.Tensor | None:
    """Each row's sampling weight from its group (0: the demonstration D_0; >= 1: an iteration's labels, the
    oracle's corrections): ``"balanced"`` gives D_0 and the corrections half the draws each (IWR's balance,
    Mandlekar et al. 2020); a number w gives each correction w times a demonstration row's weight. None where
    there are no corrections or no demonstration rows (uniform)."""
    corr = groups > 0
    nc = int(corr.sum())
    if nc == 0 or nc == groups.numel():
        return None
    if weight == "balanced":
        return torch.where(corr, 0.5 / nc, 0.5 / (groups.numel() - nc)).double()
    return torch.where(corr, float(weight), 1.0).double()


def check_intervention_weight(value):
    if value is None or value == "balanced" or (is_real(value) and math.isfinite(value) and value > 0):
        return value if value is None or value == "balanced" else float(value)
    raise ValueError(f"intervention_weight must be None, 'balanced' or a finite number > 0, got {value!r}")


def minibatches(
    n: int, steps: int, batch_size: int, generator: torch.Generator, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """``[steps, b]`` row indices, ``b = min(batch_size, n)``: consecutive chunks of a stream of random
    permutations of ``range(n)`` (epoch after epoch, so every row is seen equally often); with ``weight``
    ``[n]``, rows drawn with replacement with probability proportional to it."""
    b = min(batch_size, n)
    if weight is not None:
        return torch.multinomial(weight.double(), steps * b, replacement=True, generator=generator).view(steps, b)
    perms = -(-steps * b // n)  # ceil
    order = torch.cat([torch.randperm(n, generator=generator) for _ in range(perms)])
    return order[: steps * b].view(steps, b)
