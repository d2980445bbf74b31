"""The oracle: its contract (an answer of exactly ``[n, action_dim]`` finite actions for n states, else
``OracleError``; ``OperatorStop`` to end an iteration; the optional ``start_iteration(i)``), and the oracle as the
acting policy: the driver that asks it at every step (demonstrations, BC) and D*, the oracle's demonstration."""

from __future__ import annotations

import math
from typing import Callable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from .collection import collect
from .keys import ORACLE_ACTION
from .modules import as_module, callable_name

__all__ = [
    "demonstration_pairs",
    "OperatorStop",
    "OracleDriver",
    "OracleError",
    "check_oracle_answer",
    "oracle_driver",
    "oracle_demonstrations",
    "start_iteration",
]


class OperatorStop(Exception):
    """Raised by an oracle (a person pressing "stop this run") during an iteration: the loop ends the
    iteration there and keeps the labels given so far as its data (a record with ``partial=True``)."""


class OracleError(ValueError):
    """The oracle's answer broke its contract (shape, finiteness, dtype)."""


def check_oracle_answer(oracle, answer, shape: tuple, dtype: torch.dtype) -> torch.Tensor:
    """The oracle's answer for ``shape[0]`` queried states as a tensor of exactly ``shape``: no broadcasting
    of a scalar, an unbatched ``[k]`` or a ``[n, 1]`` answer, finite, castable to ``dtype``; otherwise an
    :class:`OracleError` naming the oracle (or the name given) and what it returned."""
    name = oracle if isinstance(oracle, str) else callable_name(oracle)
    try:
        answer = torch.as_tensor(answer)
    except (TypeError, ValueError, RuntimeError) as e:
        raise OracleError(f"oracle {name} returned {type(answer).__name__}, not an array of actions: {e}") from e
    if tuple(answer.shape) != tuple(shape):
        raise OracleError(
            f"oracle {name} returned an action of shape {tuple(answer.shape)}; expected exactly "
            f"{tuple(shape)} (one row per queried state, no broadcasting)"
        )
    if answer.dtype == torch.bool or answer.is_complex():
        raise OracleError(f"oracle {name} returned {answer.dtype} actions, expected numbers castable to {dtype}")
    if answer.is_floating_point() and not _all_finite(answer):  # before the cast (an int dtype hides a NaN) ...
        bad = (~torch.isfinite(answer)).reshape(-1, shape[-1]).any(-1).nonzero().squeeze(-1)[:5].tolist()
        raise OracleError(f"oracle {name} returned non-finite actions (NaN or inf), rows {bad}")
    answer = answer.to(dtype)  # ... and after it: a float64 1e39 is inf in float32
    if answer.is_floating_point() and not _all_finite(answer):
        bad = (~torch.isfinite(answer)).reshape(-1, shape[-1]).any(-1).nonzero().squeeze(-1)[:5].tolist()
        raise OracleError(
            f"oracle {name} returned actions that are not finite as {dtype} (NaN, inf or out of range), rows {bad}"
        )
    return answer


def _all_finite(x: torch.Tensor) -> bool:
    if x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64):  # a few actions: numpy is cheaper
        total = float(x.detach().numpy().sum())  # finite unless some entry is not (or the sum overflows)
        return math.isfinite(total) or bool(torch.isfinite(x).all())
    return bool(torch.isfinite(x).all())


def start_iteration(oracle: Callable, i: int) -> None:
    """Tell the oracle that iteration ``i`` starts, through the one optional method of the oracle contract,
    ``oracle.start_iteration(i)`` (``HumanOracle``: the window shows it); an oracle without it is not told."""
    hook = getattr(oracle, "start_iteration", None)
    if hook is not None:
        hook(i)


class OracleDriver(TensorDictModuleBase):
    """The oracle as the acting policy (demonstrations, BC): asks it at every step, checks and streams its answer.
    Run it as a ``PolicyChain`` (``collect`` does), so that a collector never calls it at construction."""

    asks_oracle = True  # (collection.PolicyChain runs no module from here on to learn shapes)

    def __init__(
        self,
        oracle: Callable,
        action_spec,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        label_sink: Callable | None = None,
    ) -> None:
        super().__init__()
        self.oracle_name = callable_name(oracle)
        self.module = as_module(oracle, observation_key, action_key, name="oracle")
        self.action_spec, self.action_key, self.observation_key = action_spec, action_key, observation_key
        self.label_sink = label_sink
        # the answer is also written under ("mmdil", "oracle_action"), as in every batch with oracle answers: a
        # declared key the env does not have is what makes torchrl's Collector take the spec and skip its call
        # at construction (with the action key alone it calls the policy, i.e. asks the oracle, once)
        self.in_keys, self.out_keys = list(self.module.in_keys), [action_key, ORACLE_ACTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        # the oracle gets a copy of the states
        out = self.module(tensordict.copy().set(self.observation_key, obs.clone()))
        out = tensordict.set(self.action_key, out.get(self.action_key))
        shape = tuple(tensordict.batch_size) + tuple(self.action_spec.shape)
        answer = check_oracle_answer(self.oracle_name, out.get(self.action_key), shape, self.action_spec.dtype)
        if self.label_sink is not None:
            self.label_sink(obs.reshape(-1, obs.shape[-1]), answer.reshape(-1, answer.shape[-1]))
        return out.set(self.action_key, answer).set(ORACLE_ACTION, answer)


def oracle_driver(
    env: EnvBase,
    oracle: Callable,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    label_sink: Callable | None = None,
) -> OracleDriver:
    spec = env.full_action_spec[action_key]
    if env.batch_size and spec.shape[: len(env.batch_size)] == env.batch_size:
        spec = spec[(0,) * len(env.batch_size)]  # one env's spec; the driver is called on any batch
    return OracleDriver(oracle, spec, observation_key, action_key, label_sink)


def oracle_demonstrations(
    env: EnvBase,
    oracle: Callable,
    frames: int,
    seed: int | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    label_sink: Callable | None = None,
) -> TensorDict:
    """D*: ``frames`` steps driven by the oracle, as (observation, action) pairs (``label_sink``: called with
    each step's pairs as the oracle gives them, e.g. to stream them to disk)."""
    batch = collect(env, oracle_driver(env, oracle, observation_key, action_key, label_sink), frames, seed)
    return demonstration_pairs(batch, observation_key, action_key)


def demonstration_pairs(
    batch: TensorDictBase, observation_key: NestedKey = "observation", action_key: NestedKey = "action"
) -> TensorDict:
    """A collected batch's (observation, executed action) pairs, flat."""
    batch = batch.reshape(-1)
    return TensorDict(
        {observation_key: batch.get(observation_key), action_key: batch.get(action_key)}, batch_size=[batch.shape[0]]
    )
