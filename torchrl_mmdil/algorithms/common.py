"""What the MMD-IL and DAgger loops share: collecting one iteration, oracle demonstrations, records, tests."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from ..intervention import INTERVENED, LABELLED, ORACLE_ACTION, QUERIED
from ..policy import _Callable

__all__ = ["IterationRecord", "as_module", "collect", "oracle_demonstrations", "evaluate"]


@dataclass
class IterationRecord:
    """What one iteration cost and produced. Iteration 0 is the initial oracle demonstration."""

    iteration: int
    queries: int  # calls to the oracle (one per queried state)
    labels: int  # (s, a*) pairs added to the data
    interventions: int  # steps where the oracle's action was executed
    steps: int  # environment steps taken
    cumulative_labels: int
    num_experts: int
    policy: TensorDictModuleBase = field(repr=False)  # the policy after this iteration
    rollout: TensorDictBase | None = field(default=None, repr=False)  # the collected batch

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("iteration", "queries", "labels", "interventions", "steps",
                                              "cumulative_labels", "num_experts")}


def as_module(fn: Callable, observation_key: NestedKey = "observation", action_key: NestedKey = "action") -> TensorDictModuleBase:
    """A TensorDictModule from a TensorDictModule (returned as is) or a callable ``obs -> action``."""
    if isinstance(fn, TensorDictModuleBase):
        return fn
    if not callable(fn):
        raise ValueError(f"expected a TensorDictModule or a callable, got {fn!r}")
    return TensorDictModule(_Callable(fn), in_keys=[observation_key], out_keys=[action_key])


def _env(env) -> EnvBase:
    if isinstance(env, EnvBase):
        return env
    if callable(env):
        return env()
    raise ValueError(f"env must be a torchrl EnvBase or a callable returning one, got {env!r}")


def collect(env: EnvBase, policy: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase:
    """One batch of ``frames`` steps from a fresh ``torchrl.collectors.Collector`` (env reset first)."""
    if int(frames) < 1:
        raise ValueError(f"frames must be >= 1, got {frames!r}")
    if seed is not None:
        env.set_seed(int(seed))
    # total_frames=-1: a collector that reaches total_frames closes the env, which we reuse next iteration
    collector = Collector(env, policy, frames_per_batch=int(frames), total_frames=-1,
                          auto_register_policy_transforms=False)
    try:
        batch = next(iter(collector)).clone()
    finally:
        collector.shutdown(close_env=False)
    return batch


def labelled_pairs(batch: TensorDictBase, observation_key: NestedKey, action_key: NestedKey) -> TensorDict:
    """The (s, a*) pairs of a collected batch that the intervention marked as labels."""
    flat = batch.reshape(-1)
    mask = flat.get(LABELLED)
    return TensorDict({observation_key: flat.get(observation_key)[mask], action_key: flat.get(ORACLE_ACTION)[mask]},
                      batch_size=[int(mask.sum())])


def counts(batch: TensorDictBase) -> dict:
    return {"queries": int(batch.get(QUERIED).sum()), "labels": int(batch.get(LABELLED).sum()),
            "interventions": int(batch.get(INTERVENED).sum()), "steps": batch.batch_size.numel()}


def oracle_demonstrations(env: EnvBase, oracle: Callable, frames: int, seed: int | None = None,
                          observation_key: NestedKey = "observation", action_key: NestedKey = "action") -> TensorDict:
    """D*: ``frames`` steps driven by the oracle, as (observation, action) pairs."""
    batch = collect(env, as_module(oracle, observation_key, action_key), frames, seed).reshape(-1)
    return TensorDict({observation_key: batch.get(observation_key), action_key: batch.get(action_key)},
                      batch_size=[batch.shape[0]])


@torch.no_grad()
def evaluate(policy: Callable, env: EnvBase, episodes: int, max_steps: int, seed: int | None = None,
             observation_key: NestedKey = "observation", action_key: NestedKey = "action") -> torch.Tensor:
    """Undiscounted return of ``episodes`` episodes of at most ``max_steps`` steps -> ``[episodes]``.

    A batched env (``SerialEnv``/``ParallelEnv`` of n copies) runs n episodes per rollout. Rewards after
    an env's first ``done`` are not counted.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    policy = as_module(policy, observation_key, action_key)
    per = max(1, env.batch_size.numel())
    returns = []
    for r in range((int(episodes) + per - 1) // per):
        if seed is not None:
            env.set_seed(int(seed) + r * per)
        td = env.rollout(int(max_steps), policy, break_when_any_done=False, auto_cast_to_device=True)
        td = td.reshape(per, -1) if env.batch_size.numel() else td.reshape(1, -1)
        reward = td.get(("next", "reward")).reshape(per, -1)
        done = td.get(("next", "done")).reshape(per, -1)
        alive = torch.ones_like(done)
        alive[:, 1:] = ~(done.cumsum(-1)[:, :-1].bool())  # steps up to and including the first done
        returns.append((reward * alive).sum(-1))
    return torch.cat(returns)[: int(episodes)]
