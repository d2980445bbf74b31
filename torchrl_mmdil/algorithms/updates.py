"""What differs between methods after the oracle has answered: how the labels are absorbed and the policy rebuilt.

An update holds the labelled data (a ``PartitionedReplayBuffer``: D_0, then one partition per iteration) and the
policy made from it; ``InteractiveLoop`` drives it (its checkpoint reads its ``state_dict``):

- :meth:`Update.start` — D_0 in, pi_0 out;
- :meth:`Update.absorb` — an iteration's labelled pairs in, the policy updated;
- :meth:`Update.restore` — a checkpoint's data in, the policy and every record's policy made again (experts are
  refit from the stored partitions: deterministic learners, nothing unpickled).

:class:`Aggregate` is the one-learner update (DAgger, HG-DAgger, BC, the robot-gated peers): every pair so far,
one fit. :class:`Mixture` is MMD-IL's: each new dataset D_k gets an expert of its own, routed by MMD.
"""

from __future__ import annotations

import json
import math
import time

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase

from .._checks import is_integer, is_real
from ..keys import EXPERT, ITERATION, MMD
from ..learners import Learner, as_learner
from ..mmd import MMDIndex
from ..partition import PartitionedReplayBuffer
from ..policy import ROUTINGS, MMDMixturePolicy
from .inputs import check_module_keys, with_keys

__all__ = ["Update", "Aggregate", "Mixture", "check_update"]


class Update:
    """The data and the policy of one loop, and Train(D) timed (``fit_seconds``: a record's ``fit_s``).

    ``learner``: has ``fit(observations, actions) -> TensorDictModule``; one with ``observation_key`` /
    ``action_key`` attributes that differ from the loop's is copied with the loop's. ``index``: the MMD index the
    buffer keeps in sync with its partitions (default ``MMDIndex()``). A subclass defines :meth:`start`,
    :meth:`absorb` and :meth:`restore`.
    """

    def __init__(
        self,
        learner: Learner,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        index: MMDIndex | None = None,
    ) -> None:
        self.learner = with_keys(learner, observation_key, action_key)
        #: the learner as Train(D) calls it: ``fit(data)`` on a TensorDict (a ``fit(observations, actions)``
        #: learner through ``PairLearner``)
        self.trainer = as_learner(self.learner, observation_key, action_key)
        self.observation_key, self.action_key = observation_key, action_key
        self.buffer = PartitionedReplayBuffer(index, observation_key=observation_key, action_key=action_key)
        self.policy: TensorDictModuleBase | None = None
        #: seconds spent fitting since the loop last took them (the gate's own fitting is added by the loop)
        self.fit_seconds = 0.0

    # ---------------------------------------------------------------- what an update defines
    def start(self, demonstrations: TensorDictBase) -> TensorDictModuleBase:
        """Store D_0 and return pi_0 (also :attr:`policy`)."""
        raise NotImplementedError

    def absorb(self, new: TensorDictBase) -> None:
        """Add an iteration's labelled pairs to the data and update :attr:`policy`."""
        raise NotImplementedError

    def restore(self, buffer: PartitionedReplayBuffer, state: dict, records: list[dict]) -> list:
        """Adopt a checkpoint's ``buffer`` and :meth:`state_dict`; returns the policy after each of ``records``."""
        raise NotImplementedError

    def state_dict(self) -> dict:
        """What a checkpoint stores beside the data to rebuild the policy (JSON)."""
        return {}

    def fingerprint(self) -> dict:
        """The update's options a checkpoint must have been written with."""
        return {}

    #: the keys its policy writes besides the action (a gate may read them: MMD-IL's gate, the mixture's MMD)
    writes: tuple = ()

    @property
    def num_experts(self) -> int:
        return 1

    def snapshot(self) -> TensorDictModuleBase:
        """The policy as it is now, for a record (later updates must not change it)."""
        return self.policy

    # ---------------------------------------------------------------- Train(D)
    def groups(self, parts) -> torch.Tensor:
        """``[n]`` the partition each row of ``torch.cat([self.buffer[k] for k in parts])`` comes from (0: D_0)."""
        sizes = self.buffer.sizes
        return torch.cat([torch.full((sizes[k],), k, dtype=torch.long) for k in parts])

    def fit(self, data: TensorDictBase, init: TensorDictModuleBase | None = None, groups: torch.Tensor | None = None):
        """Train(D) on ``data``: the learner is handed its pairs as a TensorDict with ``("mmdil", "iteration")``,
        each row's partition ``groups`` (0 = D_0). ``init``: the previous fit, which a ``warm_start`` learner
        starts from."""
        start = time.perf_counter()
        pairs = data.select(self.observation_key, self.action_key)
        if groups is not None:
            pairs.set(ITERATION, groups)
        kwargs = {"init": init} if init is not None and getattr(self.learner, "warm_start", False) else {}
        module = self.trainer.fit(pairs, **kwargs)
        self.fit_seconds += time.perf_counter() - start
        check_module_keys(module, self.learner, self.observation_key, self.action_key)
        return module

    def take_fit_seconds(self) -> float:
        """The fitting time since the last call (and restart the count)."""
        out, self.fit_seconds = self.fit_seconds, 0.0
        return out


class Aggregate(Update):
    """One policy refit on every pair so far (DAgger's aggregate; each iteration's pairs kept as a partition, for
    inspection); a ``warm_start`` learner continues from the previous fit.

    ``learner``: Train(D); ``index``: the MMD index the buffer fills (give an ``MMDNovelty``'s own, so that a
    ``NoveltyGate`` scores with the data); ``fingerprint_index``: a checkpoint records the index's settings too
    (``RobotGatedDAgger``'s, whose MMD novelty reads it)."""

    def __init__(
        self, learner, observation_key="observation", action_key="action", index=None, *, fingerprint_index=False
    ):
        super().__init__(learner, observation_key, action_key, index)
        self.fingerprint_index = fingerprint_index

    def start(self, demonstrations):
        self.buffer.add_partition(demonstrations)
        self.policy = self.fit(self.buffer.all(), groups=self.groups([0]))
        return self.policy

    def absorb(self, new):
        if new.shape[0]:
            self.buffer.add_partition(new)
            # one policy on the aggregate D_0 u ... u D_i (a warm_start learner continues from the last one)
            self.policy = self.fit(self.buffer.all(), init=self.policy, groups=self.groups(range(len(self.buffer))))

    def restore(self, buffer, state, records):
        # the one policy after each record's iteration, refit on the partitions stored by then
        self.buffer = buffer
        fits, last = {}, None
        for r in records:  # in the order they were made: a warm_start learner's chain of fits is made again
            n = r["num_partitions"]
            if n not in fits:
                fits[n] = last = self.fit(torch.cat([buffer[k] for k in range(n)]), last, self.groups(range(n)))
        if len(buffer) not in fits:
            fits[len(buffer)] = self.fit(buffer.all(), last, self.groups(range(len(buffer))))
        self.policy = fits[len(buffer)]
        return [fits[r["num_partitions"]] for r in records]

    def fingerprint(self):
        return {"index": self.buffer.index.state_dict()["config"]} if self.fingerprint_index else {}


#: what an MMD-IL expert is trained on (``Mixture``'s ``expert_data``)
EXPERT_DATA = ("own", "cumulative", "with_d0")


class Mixture(Update):
    """MMD-IL's mixture of experts: each new dataset D_k gets an expert of ``learner``'s, routed by MMD to the
    datasets (``routing="min"``: ``argmin_k MMD(s, D_k)``, the paper's; ``"soft"``, the default: a blend).

    Corrections accumulate in a *pending* dataset (stored, in the index, so they count for the gate's query test)
    until it holds ``min_expert_size`` pairs; only then is an expert trained on it, on the data ``expert_data``
    names (``"own"``: D_k alone, ``"cumulative"``: D_0 ... D_k, ``"with_d0"``: D_0 and D_k). ``routing`` and
    ``temperature`` as for ``MMDMixturePolicy``; ``index``: the ``MMDIndex`` the buffer fills (default
    ``MMDIndex()``: the median-heuristic bandwidth); ``options``: extra settings a checkpoint records (``MMDIL``'s
    variant name).
    The defaults are ``MMDIL``'s default variant; the paper's Algorithm 1 is ``routing="min", min_expert_size=1,
    expert_data="own"``.
    """

    def __init__(
        self,
        learner,
        observation_key="observation",
        action_key="action",
        index=None,
        *,
        routing: str = "soft",
        temperature: float = 0.05,
        min_expert_size: int = 10,
        expert_data: str = "cumulative",
        options: dict | None = None,
    ) -> None:
        if not (is_real(temperature) and math.isfinite(temperature) and temperature > 0):
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        if routing not in ROUTINGS:
            raise ValueError(f"routing must be one of {ROUTINGS}, got {routing!r}")
        if not (is_integer(min_expert_size) and min_expert_size >= 1):
            raise ValueError(f"min_expert_size must be an int >= 1, got {min_expert_size!r}")
        if expert_data not in EXPERT_DATA:
            raise ValueError(f"expert_data must be one of {EXPERT_DATA}, got {expert_data!r}")
        super().__init__(learner, observation_key, action_key, index)
        self.routing, self.temperature = routing, temperature
        self.min_expert_size, self.expert_data = int(min_expert_size), expert_data
        self.options = dict(options or {})

    writes = (EXPERT, MMD)

    @property
    def pending(self) -> int:
        """Corrections stored but not yet numerous enough for an expert of their own."""
        return self.buffer.sizes[-1] if len(self.buffer) > self.policy.num_experts else 0

    @property
    def num_experts(self) -> int:
        return self.policy.num_experts

    def snapshot(self):
        return self.policy.prefix(self.policy.num_experts)

    def train_expert(self, k: int):
        """Train(D) for partition k, on the data ``expert_data`` names."""
        if self.expert_data == "own" or k == 0:
            parts = [k]
        elif self.expert_data == "cumulative":
            parts = list(range(k + 1))
        else:  # with_d0
            parts = [0, k]
        data = self.buffer[k] if len(parts) == 1 else torch.cat([self.buffer[j] for j in parts])
        return self.fit(data, groups=self.groups(parts))

    def _mixture(self, experts: list) -> MMDMixturePolicy:
        return MMDMixturePolicy(
            experts,
            self.buffer.index,
            self.observation_key,
            self.action_key,
            routing=self.routing,
            temperature=self.temperature,
        )

    def start(self, demonstrations):
        # D_0 <- D*;  pi_0 <- Train(D_0)
        self.buffer.add_partition(demonstrations)
        self.policy = self._mixture([self.fit(self.buffer[0], groups=self.groups([0]))])
        return self.policy

    def absorb(self, new):
        if new.shape[0]:  # an iteration with no label adds no dataset and no expert
            if self.pending:
                self.buffer.extend(len(self.buffer) - 1, new)
            else:
                self.buffer.add_partition(new)
            if self.buffer.sizes[-1] >= self.min_expert_size:
                self.policy.add_expert(self.train_expert(len(self.buffer) - 1))  # pi_{i+1} <- Train(D_{i+1})

    def state_dict(self):
        return {"num_experts": self.policy.num_experts}

    def restore(self, buffer, state, records):
        saved, ours = buffer.index.state_dict()["config"], self.buffer.index.state_dict()["config"]
        if json.loads(json.dumps(saved)) != json.loads(json.dumps(ours)):
            raise ValueError(f"the checkpoint's MMD index was built with {saved}, this loop's with {ours}")
        n = state["num_experts"]
        if not (is_integer(n) and 1 <= n <= len(buffer)):
            raise ValueError(f"loop_state num_experts {n!r} does not fit {len(buffer)} partitions")
        self.buffer = buffer
        self.policy = self._mixture([self.train_expert(k) for k in range(n)])
        return [self.policy.prefix(r["num_experts"]) for r in records]

    def fingerprint(self):
        return {
            **self.options,
            "routing": self.routing,
            "min_expert_size": self.min_expert_size,
            "expert_data": self.expert_data,
            "temperature": self.temperature,
            "index": self.buffer.index.state_dict()["config"],
        }


def check_update(update, observation_key: NestedKey, action_key: NestedKey) -> None:
    """A loop's ``update``: an :class:`Update` built with the loop's keys."""
    if not isinstance(update, Update):
        hint = "; wrap the learner: Mixture(learner) or Aggregate(learner)" if hasattr(update, "fit") else ""
        raise ValueError(f"update must be an Update (Mixture, Aggregate), got {type(update).__name__}{hint}")
    for name, mine in (("observation_key", observation_key), ("action_key", action_key)):
        if unravel_key(getattr(update, name)) != unravel_key(mine):
            raise ValueError(f"update reads {name}={getattr(update, name)!r}, the loop's {name} is {mine!r}")
