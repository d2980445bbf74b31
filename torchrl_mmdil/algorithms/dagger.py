"""DAgger (Ross, Gordon & Bagnell, AISTATS 2011), the baseline, on the same collector machinery."""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictSequential
from tqdm.auto import tqdm

from ..intervention import OracleIntervention
from ..partition import PartitionedReplayBuffer
from .common import IterationRecord, _env, collect, counts, labelled_pairs, oracle_demonstrations

__all__ = ["DAgger", "beta_schedule"]


def beta_schedule(spec) -> Callable[[int], float]:
    """beta_i for iteration i >= 1 (beta_0 = 1 is the demonstration).

    ``"zero"`` (default): beta_i = 0; a float p in [0, 1]: beta_i = p**i; a callable i -> beta is used as is.
    """
    if callable(spec):
        return spec
    if spec is None or spec == "zero":
        return lambda i: 0.0
    if isinstance(spec, (int, float)) and 0.0 <= spec <= 1.0:
        return lambda i: float(spec) ** i
    raise ValueError(f"beta_schedule must be 'zero', a float in [0, 1] or a callable, got {spec!r}")


class DAgger:
    """Execute beta_i pi* + (1 - beta_i) pi_i, label every visited state, train one policy on all data.

    Same arguments as ``MMDIL`` where they overlap; ``beta_schedule`` as in :func:`beta_schedule`.
    Each iteration's labels are a partition of ``self.buffer`` (so they can be inspected per iteration);
    training uses their aggregate.
    """

    def __init__(self, env, oracle: Callable, learner, frames_per_iteration: int, beta_schedule="zero",
                 observation_key: NestedKey = "observation", action_key: NestedKey = "action", seed: int = 0,
                 progress: bool = True) -> None:
        if int(frames_per_iteration) < 1:
            raise ValueError(f"frames_per_iteration must be >= 1, got {frames_per_iteration!r}")
        if not hasattr(learner, "fit"):
            raise ValueError(f"learner must have a fit(observations, actions) method, got {learner!r}")
        self.env = _env(env)
        self.oracle, self.learner = oracle, learner
        self.frames_per_iteration = int(frames_per_iteration)
        self.beta = globals()["beta_schedule"](beta_schedule)
        self.observation_key, self.action_key = observation_key, action_key
        self.intervention = OracleIntervention.dagger(oracle, beta=0.0, observation_key=observation_key,
                                                      action_key=action_key,
                                                      generator=torch.Generator().manual_seed(int(seed)))
        self.buffer = PartitionedReplayBuffer(observation_key=observation_key, action_key=action_key)
        self.seed = int(seed)
        self.progress = progress
        self.policy = None

    def _fit_all(self):
        data = self.buffer.all()
        return self.learner.fit(data[self.observation_key], data[self.action_key])

    def train(self, iterations: int, demonstrations: TensorDictBase | None = None,
              demonstration_frames: int | None = None) -> list[IterationRecord]:
        """Run N iterations; returns N + 1 records (record 0: the demonstration and pi_0)."""
        if int(iterations) < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations!r}")
        if demonstrations is None:
            demonstrations = oracle_demonstrations(self.env, self.oracle, demonstration_frames or self.frames_per_iteration,
                                                   self.seed, self.observation_key, self.action_key)
        self.buffer.add_partition(demonstrations)
        self.policy = self._fit_all()
        n0 = self.buffer.sizes[0]
        records = [IterationRecord(0, n0, n0, n0, n0, n0, 1, self.policy)]
        bar = tqdm(range(1, int(iterations) + 1), desc="DAgger", disable=not self.progress)
        for i in bar:
            self.intervention.beta = self.beta(i)
            batch = collect(self.env, TensorDictSequential(self.policy, self.intervention), self.frames_per_iteration,
                            self.seed + i)
            self.buffer.add_partition(labelled_pairs(batch, self.observation_key, self.action_key))
            self.policy = self._fit_all()  # one policy on the aggregate D_0 u ... u D_i
            c = counts(batch)
            records.append(IterationRecord(i, c["queries"], c["labels"], c["interventions"], c["steps"],
                                           records[-1].cumulative_labels + c["labels"], 1, self.policy, batch))
            bar.set_postfix(labels=records[-1].cumulative_labels, beta=self.intervention.beta)
        return records
