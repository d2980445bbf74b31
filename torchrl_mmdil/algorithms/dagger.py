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
from tensordict import NestedKey
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from .._checks import check_int
from ..collection import Backend
from ..distributed import RayWorkers
from ..intervention import BetaSchedule, DAggerMixture, OracleIntervention
from ..learners import Learner
from .inputs import check_given_gate, loop_arguments, options_set
from .loop import InteractiveLoop
from .updates import Aggregate

__all__ = ["DAgger", "HGDAgger", "BC"]


class DAgger(InteractiveLoop):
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
        if gate is not None:
            check_given_gate(gate, DAggerMixture, self, options_set({}, beta_schedule=(beta_schedule, "zero")))
        else:
            seed = check_int("seed", seed)  # (the coin's generator is seeded with it)
            gate = DAggerMixture(
                oracle,
                BetaSchedule(beta_schedule),
                observation_key=observation_key,
                action_key=action_key,
                generator=torch.Generator().manual_seed(int(seed)),
            )
        update = Aggregate(learner, observation_key, action_key)  # one learner on all labels
        super().__init__(gate=gate, update=update, **loop_arguments(locals()))

    schedule = property(lambda self: self.gate.schedule, doc="beta over the iterations (the gate's BetaSchedule).")


class HGDAgger(InteractiveLoop):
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
        if gate is not None:
            check_given_gate(
                gate, OracleIntervention, self, options_set(dict(gamma=gamma, mistake=mistake), norm=(norm, 1))
            )
            if type(gate) is not OracleIntervention or gate.threshold is not None or gate.current_alpha() != 0:
                raise ValueError("gate: HG-DAgger's gate is an OracleIntervention that watches every step (alpha=0)")
            if gate.labels != "intervened" or gate.hold is not None:
                raise ValueError("gate: HG-DAgger labels the take-overs step by step (labels='intervened', no hold)")
        else:
            gate = OracleIntervention(
                oracle,
                alpha=0.0,
                gamma=gamma,
                norm=norm,
                mistake=mistake,
                observation_key=observation_key,
                action_key=action_key,
            )
        update = Aggregate(learner, observation_key, action_key)  # one learner on all labels
        super().__init__(gate=gate, update=update, **loop_arguments(locals()))


class BC(InteractiveLoop):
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
        update = Aggregate(learner, observation_key, action_key)  # one learner on all labels
        super().__init__(gate=None, update=update, **loop_arguments(locals()))  # no gate: the oracle drives
