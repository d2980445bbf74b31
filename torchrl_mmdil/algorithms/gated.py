"""Robot-gated DAgger: a novelty gate decides when to ask the oracle, ONE learner is refit on all labels.

The fair peer of MMD-IL. With ``novelty="mmd"`` it asks exactly where MMD-IL would (the familiarity
``min_k MMD(s, D_k)`` against every iteration's data) but trains a single policy on every label, so comparing
the two measures what the mixture adds apart from the gate. With ``"ensemble"`` (bootstrap-ensemble
disagreement: EnsembleDAgger, ThriftyDAgger's novelty half) or ``"knn"`` (distance to the k-th nearest labelled
state) it measures whether the MMD test is a good novelty test. HG-DAgger is the human-gated reference: it
watches every step.
"""

from __future__ import annotations

from typing import Callable, Sequence

from tensordict import NestedKey
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from .._checks import check_int
from ..collection import Backend
from ..learners import Learner
from ..mmd import MMDIndex
from ..novelty import MMDNovelty, NoveltyGate, make_novelty
from .inputs import check_given_gate, loop_arguments, options_set
from .loop import InteractiveLoop
from .updates import Aggregate

__all__ = ["RobotGatedDAgger"]


class RobotGatedDAgger(InteractiveLoop):
    """Ask where the state is novel, take over where the learner errs, refit one learner on all labels.

    Args:
        env, oracle, learner, frames_per_iteration, observation_key, action_key, seed, progress, workers,
            backend, safety_keys, monitor: as for ``MMDIL``.
        gamma, norm, mistake, labels: the take-over and label rules, as for ``OracleIntervention``.
        alpha / query_rate: the query threshold on the novelty score: fixed, or tracked for a target rate
            (give one).
        novelty: ``"ensemble"`` (default: the peer with the largest area under metric-vs-queries in most cells of
            the label-efficiency benchmark at r = 0.05 and 0.2), ``"mmd"``, ``"knn"`` or an object with
            ``fit(observations, actions)`` and ``score(states) -> [N]`` (``torchrl_mmdil.novelty``). With an
            ``EnsembleLearner`` as the learner, ``"ensemble"`` is the variance of the policy's own members
            (``MemberDisagreement``: ThriftyDAgger's design, one training per iteration); with any other learner
            it fits 5 bootstrap copies of the learner beside it (``EnsembleNovelty``).
        calibration: ``"online"`` or ``"conformal"`` (``"knn"`` only), as for ``NoveltyGate``.
        always_ask_novel, hold: the strict budget and the switch-back rule, as for ``MMDIL``.
        gate: instead of the gate's options (gamma, norm, mistake, labels, alpha / query_rate, novelty,
            calibration, always_ask_novel, hold, risk, risk_rate), the ``NoveltyGate`` itself, built with the
            loop's oracle and keys.
        risk, risk_rate: ThriftyDAgger's second signal (``torchrl_mmdil.risk.FailureRisk``): the gate also asks
            where the estimated risk of failure exceeds a threshold tracked for ``risk_rate`` (part of
            ``query_rate``; ``NoveltyGate``); every iteration's batch refits it (D_0 is pairs, not a rollout: the
            risk learns from the learner's iterations). The env must have
            the flags it reads (refused before the oracle is asked).

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> algo = RobotGatedDAgger(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(5),
        ...                         gamma=0.1, frames_per_iteration=100, novelty="knn", query_rate=0.2)  # doctest: +SKIP
        >>> records = algo.train(10)  # doctest: +SKIP
    """

    name = "robot-gated DAgger"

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
        novelty="ensemble",
        alpha: float | None = None,
        query_rate: float | None = None,
        calibration: str = "online",
        labels: str = "intervened",
        workers=1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: "Backend | None" = None,
        always_ask_novel: bool = True,
        hold: int | None = None,
        risk=None,
        risk_rate: float | None = None,
        gate: NoveltyGate | None = None,
    ) -> None:
        gate_options = options_set(
            dict(gamma=gamma, mistake=mistake, alpha=alpha, query_rate=query_rate, hold=hold, risk=risk),
            risk_rate=(risk_rate, None),
            norm=(norm, 1),
            novelty=(novelty, "ensemble"),
            calibration=(calibration, "online"),
            labels=(labels, "intervened"),
            always_ask_novel=(always_ask_novel, True),
        )
        if gamma is None and gate is None:
            raise ValueError("gamma (the mistake threshold on ||a* - a_learn||) is required, e.g. gamma=0.1")
        if frames_per_iteration is None:
            raise ValueError("frames_per_iteration is required (the env steps of one iteration), e.g. 100")
        if gate is not None:
            check_given_gate(gate, NoveltyGate, self, gate_options)
            novelty, risk = gate.novelty, gate.risk
        # the buffer's index: an MMD novelty's own (the buffer fills it; it must be empty), else a default one
        index = novelty.index if isinstance(novelty, MMDNovelty) else MMDIndex()
        update = Aggregate(learner, observation_key, action_key, index, fingerprint_index=True)
        if isinstance(novelty, str):
            novelty = make_novelty(novelty, update.learner, index, check_int("seed", seed))
        if gate is None:
            gate = NoveltyGate(
                oracle,
                novelty,
                alpha=alpha,
                gamma=gamma,
                norm=norm,
                mistake=mistake,
                labels=labels,
                observation_key=observation_key,
                action_key=action_key,
                query_rate=query_rate,
                calibration=calibration,
                always_ask_novel=always_ask_novel,
                hold=hold,
                risk=risk,
                risk_rate=risk_rate,
            )
        self.name = f"robot-gated DAgger ({type(novelty).__name__})"
        super().__init__(gate=gate, update=update, **loop_arguments(locals()))
