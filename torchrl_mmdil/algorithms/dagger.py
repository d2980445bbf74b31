"""The baselines that train ONE policy on all data: DAgger, HG-DAgger and behaviour cloning (BC).

- DAgger (Ross, Gordon & Bagnell, AISTATS 2011): execute beta_i pi* + (1 - beta_i) pi_i, label every
  visited state with pi*, aggregate, refit.
- HG-DAgger (Kelly et al., ICRA 2019): every step is watched, the oracle takes over where the learner errs
  (||a* - a|| > gamma, MMD-IL's gate at alpha = 0), the take-over pairs are aggregated, refit. The natural
  ablation of MMD-IL: the same gate without the mixture.
- BC: the oracle drives every step; its (s, a*) pairs are aggregated, refit (the non-interactive floor).
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..collection import Backend, PolicyChain
from ..distributed import RayWorkers
from ..intervention import BetaSchedule, DAggerMixture, OracleIntervention
from ..learners import Learner
from ..modules import identity
from ..oracle import oracle_driver
from ..partition import PartitionedReplayBuffer
from .common import InteractiveLoop
from .inputs import check_given_gate, options_set

__all__ = ["AggregateLoop", "DAgger", "HGDAgger", "BC"]


class AggregateLoop(InteractiveLoop):
    """One learner refit on every pair so far (each iteration's pairs kept as a partition, for inspection)."""

    def __init__(
        self,
        env: EnvBase | Callable[[], EnvBase],
        oracle: Callable,
        learner: Learner,
        frames_per_iteration: int,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int = 0,
        progress: bool = True,
        *,
        workers: "int | RayWorkers" = 1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: "Backend | None" = None,
    ) -> None:
        super().__init__(
            env,
            oracle,
            learner,
            frames_per_iteration,
            observation_key,
            action_key,
            seed,
            progress,
            workers=workers,
            safety_keys=safety_keys,
            monitor=monitor,
            backend=backend,
        )
        self.buffer = PartitionedReplayBuffer(observation_key=observation_key, action_key=action_key)

    def _start(self, demonstrations: TensorDictBase):
        self.buffer.add_partition(demonstrations)
        return self._fit(self.buffer.all(), groups=self._groups([0]))

    def _absorb(self, new: TensorDictBase) -> None:
        if new.shape[0]:
            self.buffer.add_partition(new)
            # one policy on the aggregate D_0 u ... u D_i (a warm_start learner continues from the last one)
            self.policy = self._fit(self.buffer.all(), init=self.policy, groups=self._groups(range(len(self.buffer))))

    def _restore(self, buffer, loop_state, rng, records):
        # the one policy after each record's iteration, refit on the partitions stored by then
        self.buffer = buffer
        fits, last = {}, None
        for r in records:  # in the order they were made: a warm_start learner's chain of fits is made again
            n = r["num_partitions"]
            if n not in fits:
                fits[n] = last = self._fit(torch.cat([buffer[k] for k in range(n)]), last, self._groups(range(n)))
        if len(buffer) not in fits:
            fits[len(buffer)] = self._fit(buffer.all(), last, self._groups(range(len(buffer))))
        self.policy = fits[len(buffer)]
        return [fits[r["num_partitions"]] for r in records]


class DAgger(AggregateLoop):
    """Execute beta_i pi* + (1 - beta_i) pi_i, label every visited state, train one policy on all data.

    Same arguments as ``MMDIL`` where they overlap (``workers`` / ``backend`` too); ``beta_schedule`` as in
    :func:`beta_schedule`; ``gate``: instead of ``beta_schedule``, the ``DAggerMixture`` itself (with a
    ``torch.Generator``, built with the loop's oracle and keys).

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> algo = DAgger(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(),
        ...               frames_per_iteration=100)  # doctest: +SKIP
        >>> records = algo.train(10, label_budget=500)  # doctest: +SKIP
    """

    name = "DAgger"

    def __init__(
        self,
        env: EnvBase | Callable[[], EnvBase],
        oracle: Callable,
        learner: Learner,
        frames_per_iteration: int,
        beta_schedule="zero",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int = 0,
        progress: bool = True,
        *,
        workers: "int | RayWorkers" = 1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: "Backend | None" = None,
        gate: DAggerMixture | None = None,
    ) -> None:
        super().__init__(
            env,
            oracle,
            learner,
            frames_per_iteration,
            observation_key,
            action_key,
            seed,
            progress,
            workers=workers,
            safety_keys=safety_keys,
            monitor=monitor,
            backend=backend,
        )
        if gate is not None:
            check_given_gate(gate, DAggerMixture, self, options_set({}, beta_schedule=(beta_schedule, "zero")))
            if not isinstance(gate.generator, torch.Generator):
                raise ValueError("gate: give the DAggerMixture a torch.Generator (a checkpoint keeps its state)")
        self.intervention = gate
        if gate is None:
            self.intervention = DAggerMixture(
                oracle,
                BetaSchedule(beta_schedule),
                observation_key=observation_key,
                action_key=action_key,
                generator=torch.Generator().manual_seed(int(seed)),
            )
        self.schedule = self.intervention.schedule

    def _fingerprint(self) -> dict:
        return {**super()._fingerprint(), "beta_schedule": self.schedule.name}

    def _rng_state(self) -> dict:
        return {"coin": self.intervention.generator.get_state()}

    def _restore(self, buffer, loop_state, rng, records):
        self.intervention.generator.set_state(rng["coin"])
        return super()._restore(buffer, loop_state, rng, records)

    def _iterate(self, i: int, label_budget: int | None):
        out = self._gated_iteration(i, label_budget)  # with beta_i: the schedule stands at iteration i
        self.intervention.step()
        return out

    def _after_resume(self, records: list) -> None:
        self.schedule.load_state_dict({"iteration": records[-1].iteration + 1})  # the next iteration's beta


class HGDAgger(AggregateLoop):
    """HG-DAgger: the oracle watches every step and takes over where ``||a* - a||_norm > gamma``; the
    take-over pairs are aggregated and ONE policy is refit on all of them (records: ``num_experts == 1``).

    ``mistake`` replaces the norm rule as in ``OracleIntervention``; ``workers`` / ``backend`` as for ``MMDIL``;
    ``gate``: instead of ``gamma`` / ``norm`` / ``mistake``, the ``OracleIntervention(oracle, alpha=0.0,
    gamma=...)`` itself (built with the loop's oracle and keys).

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> algo = HGDAgger(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(),
        ...                 gamma=0.1, frames_per_iteration=100)  # doctest: +SKIP
        >>> records = algo.train(10)  # doctest: +SKIP
    """

    name = "HG-DAgger"

    def __init__(
        self,
        env: EnvBase | Callable[[], EnvBase],
        oracle: Callable,
        learner: Learner,
        gamma: float | None = None,
        frames_per_iteration: int | None = None,
        norm: float = 1,
        mistake: Callable | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int = 0,
        progress: bool = True,
        *,
        workers: "int | RayWorkers" = 1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: "Backend | None" = None,
        gate: OracleIntervention | None = None,
    ) -> None:
        if gamma is None and gate is None:
            raise ValueError("gamma (the mistake threshold on ||a* - a_learn||) is required, e.g. gamma=0.1")
        if frames_per_iteration is None:
            raise ValueError("frames_per_iteration is required (the env steps of one iteration), e.g. 100")
        super().__init__(
            env,
            oracle,
            learner,
            frames_per_iteration,
            observation_key,
            action_key,
            seed,
            progress,
            workers=workers,
            safety_keys=safety_keys,
            monitor=monitor,
            backend=backend,
        )
        if gate is not None:
            check_given_gate(
                gate, OracleIntervention, self, options_set(dict(gamma=gamma, mistake=mistake), norm=(norm, 1))
            )
            if type(gate) is not OracleIntervention or gate.threshold is not None or gate.current_alpha() != 0:
                raise ValueError("gate: HG-DAgger's gate is an OracleIntervention that watches every step (alpha=0)")
            if gate.labels != "intervened" or gate.hold is not None:
                raise ValueError("gate: HG-DAgger labels the take-overs step by step (labels='intervened', no hold)")
        self.intervention = gate
        if gate is None:
            self.intervention = OracleIntervention(
                oracle,
                alpha=0.0,
                gamma=gamma,
                norm=norm,
                mistake=mistake,
                observation_key=observation_key,
                action_key=action_key,
            )

    def _fingerprint(self) -> dict:
        g = self.intervention
        return {
            **super()._fingerprint(),
            "gamma": g.gamma,
            "norm": g.norm,
            "mistake": None if g.mistake is None else identity(g.mistake),
        }

    def _iterate(self, i: int, label_budget: int | None):
        return self._gated_iteration(i, label_budget)


class BC(AggregateLoop):
    """Behaviour cloning: each iteration the oracle drives ``frames_per_iteration`` more steps (env seed
    ``seed + i``); ONE policy is refit on all its (s, a*) pairs. Same label counts as DAgger per iteration,
    none of them on the learner's own states.

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> records = BC(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(),
        ...              frames_per_iteration=100).train(5)  # doctest: +SKIP
    """

    name = "BC"
    watches = False

    def _iterate(self, i: int, label_budget: int | None):
        frames = self.frames_per_iteration if label_budget is None else min(self.frames_per_iteration, label_budget)
        if self.workers > 1 and frames >= self.workers:  # whole per-worker shares, never past the budget
            frames -= frames % self.workers
        oracle = oracle_driver(self.env, self.oracle, self.observation_key, self.action_key)
        batch = self._collect(PolicyChain(self.env, oracle), oracle, frames, i, None)
        self._absorb(batch.reshape(-1).select(self.observation_key, self.action_key))
        n = batch.batch_size.numel()
        return batch, {"queries": n, "labels": n, "interventions": n, "steps": n}
