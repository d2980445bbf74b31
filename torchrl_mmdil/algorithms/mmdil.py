"""MMD-IL (Kim & Pineau, RSS 2013, Algorithm 1) as a loop over torchrl collectors. Read top to bottom."""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictSequential
from tqdm.auto import tqdm

from ..intervention import OracleIntervention
from ..mmd import MMDIndex
from ..partition import PartitionedReplayBuffer
from ..policy import MMDMixturePolicy
from .common import IterationRecord, _env, collect, counts, labelled_pairs, oracle_demonstrations

__all__ = ["MMDIL"]


class MMDIL:
    """Train a mixture of experts, one per dataset of oracle corrections, routed by MMD.

    Args:
        env: a torchrl env (or a callable making one); batched envs collect several trajectories at once.
        oracle: pi*, a TensorDictModule or a callable ``observation -> action``.
        learner: has ``fit(observations, actions) -> TensorDictModule`` (``DecisionTreeLearner``, ...).
        alpha, gamma, norm: the query and mistake thresholds of ``OracleIntervention``.
        frames_per_iteration: environment steps per iteration (the paper: one trajectory of length T).
        index: the ``MMDIndex`` to fill (bandwidth, method); default ``MMDIndex()`` (median heuristic).
        seed: env seeds are ``seed + iteration``.

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> from torchrl_mmdil import MMDIL, DecisionTreeLearner  # doctest: +SKIP
        >>> algo = MMDIL(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(5),
        ...              alpha=0.3, gamma=0.1, frames_per_iteration=100)  # doctest: +SKIP
        >>> records = algo.train(iterations=10)  # doctest: +SKIP
        >>> policy = records[-1].policy  # doctest: +SKIP
    """

    def __init__(self, env, oracle: Callable, learner, alpha: float, gamma: float, frames_per_iteration: int,
                 norm: float = 1, index: MMDIndex | None = None, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", seed: int = 0, progress: bool = True) -> None:
        if int(frames_per_iteration) < 1:
            raise ValueError(f"frames_per_iteration must be >= 1, got {frames_per_iteration!r}")
        if not hasattr(learner, "fit"):
            raise ValueError(f"learner must have a fit(observations, actions) method, got {learner!r}")
        self.env = _env(env)
        self.oracle, self.learner = oracle, learner
        self.frames_per_iteration = int(frames_per_iteration)
        self.observation_key, self.action_key = observation_key, action_key
        self.intervention = OracleIntervention(oracle, alpha=alpha, gamma=gamma, norm=norm,
                                               observation_key=observation_key, action_key=action_key)
        self.buffer = PartitionedReplayBuffer(index, observation_key=observation_key, action_key=action_key)
        self.seed = int(seed)
        self.progress = progress
        self.policy: MMDMixturePolicy | None = None

    def _train_expert(self, data: TensorDictBase):
        return self.learner.fit(data[self.observation_key], data[self.action_key])

    def train(self, iterations: int, demonstrations: TensorDictBase | None = None,
              demonstration_frames: int | None = None) -> list[IterationRecord]:
        """Run N iterations; returns N + 1 records (record 0: the demonstration D_0 and pi_0).

        ``demonstrations``: D* as a TensorDict of (observation, action); if None, the oracle drives
        ``demonstration_frames`` (default ``frames_per_iteration``) steps with env seed ``seed``.
        """
        if int(iterations) < 0:
            raise ValueError(f"iterations must be >= 0, got {iterations!r}")
        if demonstrations is None:
            demonstrations = oracle_demonstrations(self.env, self.oracle, demonstration_frames or self.frames_per_iteration,
                                                   self.seed, self.observation_key, self.action_key)
        # D_0 <- D*;  pi_0 <- Train(D_0)
        self.buffer.add_partition(demonstrations)
        self.policy = MMDMixturePolicy([self._train_expert(self.buffer[0])], self.buffer.index,
                                       self.observation_key, self.action_key)
        n0 = self.buffer.sizes[0]
        records = [IterationRecord(0, n0, n0, n0, n0, n0, 1, self.policy.prefix(1))]
        chain = TensorDictSequential(self.policy, self.intervention)
        bar = tqdm(range(1, int(iterations) + 1), desc="MMD-IL", disable=not self.progress)
        for i in bar:
            # execute pi_MMD with the oracle gate for one iteration; labels are the interventions
            batch = collect(self.env, chain, self.frames_per_iteration, self.seed + i)
            new = labelled_pairs(batch, self.observation_key, self.action_key)
            if new.shape[0]:  # an iteration with no intervention adds no dataset and no expert
                self.buffer.add_partition(new)
                self.policy.add_expert(self._train_expert(new))  # pi_{i+1} <- Train(D_{i+1}) alone
            c = counts(batch)
            records.append(IterationRecord(i, c["queries"], c["labels"], c["interventions"], c["steps"],
                                           records[-1].cumulative_labels + c["labels"], self.policy.num_experts,
                                           self.policy.prefix(self.policy.num_experts), batch))
            bar.set_postfix(labels=c["labels"], experts=self.policy.num_experts)
        return records
