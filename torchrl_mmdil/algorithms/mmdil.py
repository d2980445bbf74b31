"""MMD-IL (Kim & Pineau, RSS 2013, Algorithm 1) as a loop over torchrl collectors. Read top to bottom.

``variant="paper"`` is Algorithm 1 exactly: every non-empty iteration's take-over pairs become a dataset
D_{i+1}, an expert is trained on D_{i+1} alone, and states are routed to ``argmin_k MMD(s, D_k)``.
``variant="default"`` changes only the mixture (the gate, hence safety, is the same), with the settings the
label-efficiency benchmark found best across all its tasks (``benchmarks/label_efficiency.py``).
"""

from __future__ import annotations

from typing import Callable, Sequence

from tensordict import NestedKey, unravel_key
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..collection import Backend
from ..distributed import RayWorkers
from ..intervention import LABEL_RULES, OracleIntervention
from ..keys import MMD
from ..learners import Learner
from ..mmd import MMDIndex
from .inputs import check_given_gate, loop_arguments, options_set
from .loop import InteractiveLoop
from .updates import Mixture

__all__ = ["MMDIL", "VARIANTS"]

#: The named settings of the mixture. Arguments given explicitly override the variant's.
VARIANTS = {
    "paper": dict(routing="min", min_expert_size=1, expert_data="own", labels="intervened"),
    # the ablation's best across all tasks with one setting (benchmarks/results/label_efficiency_ablation*)
    "default": dict(routing="soft", min_expert_size=10, expert_data="cumulative", labels="intervened"),
}


class MMDIL(InteractiveLoop):
    """Train a mixture of experts on the oracle's corrections, routed by MMD.

    Args:
        env: a torchrl env (or a callable making one); batched envs collect several trajectories at once.
        oracle: pi*, a TensorDictModule or a callable ``observation -> action``.
        learner: has ``fit(observations, actions) -> TensorDictModule`` (``DecisionTreeLearner``, ...).
        alpha, gamma, norm: the query and mistake thresholds of ``OracleIntervention``; give ``alpha`` or
            ``query_rate=r`` (exactly one): with a rate the query threshold is tracked online so that a fraction r
            of the steps is queried. ``gamma`` and ``frames_per_iteration`` are required (keywords or in order).
        frames_per_iteration: environment steps per iteration (the paper: one trajectory of length T).
        variant: ``"default"`` or ``"paper"`` (Algorithm 1 exactly); presets of the four options below
            (``MMDIL.VARIANTS``); an option passed explicitly overrides the preset.
        routing: ``"min"``, ``"calibrated"`` or ``"soft"`` (see ``MMDMixturePolicy``); ``temperature`` for soft.
        min_expert_size: corrections accumulate in a *pending* dataset (stored, in the index, so they count
            for the gate's query test) until it holds this many pairs; only then is an expert trained on it.
            1 = the paper (every non-empty iteration makes an expert).
        expert_data: what an expert is trained on: ``"own"`` (its dataset D_k alone, the paper),
            ``"cumulative"`` (D_0 ... D_k: all pairs so far) or ``"with_d0"`` (D_0 and D_k). It is still
            routed by MMD to its own D_k.
        labels: ``"intervened"`` (the take-over pairs, the paper) or ``"queried"`` (every oracle answer).
        index: the ``MMDIndex`` to fill (bandwidth, method); default ``MMDIndex()`` (median heuristic).
        seed: env seeds are ``seed + iteration``.
        query_rate: the target query rate, instead of ``alpha`` (see ``torchrl_mmdil.threshold``).
        safety_keys: the env's boolean info keys (``("next", key)`` in the batch, e.g. ``["collision"]``) counted
            per iteration in the records, by who was driving (``IterationRecord.burden()``).
        monitor: a module run after the gate at every step, e.g. ``HumanOracle.monitor()`` (a person's window).
        workers: where the batches are collected: 1 here, n > 1 over n local processes, ``RayWorkers(n)`` over Ray
            workers (``env`` then a callable making one env: each worker builds its own).
        backend: instead of ``workers``, the collection backend itself (``torchrl_mmdil.collection.InProcess`` /
            ``ProcessWorkers``, ``torchrl_mmdil.distributed.RayRounds``, or any object with ``batch``, ``probe``,
            ``close``, ``streams`` and ``workers``: ``torchrl_mmdil.collection.Backend``).
        always_ask_novel: with ``query_rate``: ask a state more novel than the threshold's whole window whatever
            the rate (True) or hold the budget strictly (False); see ``torchrl_mmdil.threshold``.
        hold: ``None``, or k >= 1: after a take-over the oracle keeps control of the episode until the learner
            has agreed with it (within gamma) for k steps in a row (fewer hand-overs; ``OracleIntervention``).
        gate: instead of the gate's options (alpha / query_rate, gamma, norm, mistake, labels, always_ask_novel,
            hold), the ``OracleIntervention`` itself, built with the loop's oracle and keys (``score_key`` the
            mixture's MMD); its label rule is the mixture's.

    Example:
        >>> from torchrl.envs import GymEnv  # doctest: +SKIP
        >>> import mmdil_envs  # doctest: +SKIP
        >>> from torchrl_mmdil import MMDIL, DecisionTreeLearner  # doctest: +SKIP
        >>> algo = MMDIL(GymEnv("mmdil/CarPedal-v0"), mmdil_envs.car_oracle, DecisionTreeLearner(5),
        ...              alpha=0.3, gamma=0.1, frames_per_iteration=100)  # doctest: +SKIP
        >>> records = algo.train(iterations=10)  # doctest: +SKIP
        >>> policy = records[-1].policy  # doctest: +SKIP
    """

    name = "MMD-IL"
    VARIANTS = VARIANTS

    def __init__(
        self,
        env: EnvBase | Callable[[], EnvBase],
        oracle: Callable,
        learner: Learner,
        alpha: float | None = None,
        gamma: float | None = None,
        frames_per_iteration: int | None = None,
        norm: float = 1,
        index: MMDIndex | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int = 0,
        progress: bool = True,
        *,
        variant: str = "default",
        routing: str | None = None,
        temperature: float = 0.05,
        min_expert_size: int | None = None,
        expert_data: str | None = None,
        labels: str | None = None,
        mistake: Callable | None = None,
        workers: "int | RayWorkers" = 1,
        query_rate: float | None = None,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: "Backend | None" = None,
        always_ask_novel: bool = True,
        hold: int | None = None,
        gate: OracleIntervention | None = None,
    ) -> None:
        gate_options = options_set(
            dict(alpha=alpha, query_rate=query_rate, gamma=gamma, mistake=mistake, labels=labels, hold=hold),
            norm=(norm, 1),
            always_ask_novel=(always_ask_novel, True),
        )
        if gate is None and (alpha is None) == (query_rate is None):  # (a gate given: checked below)
            raise ValueError(
                "give alpha (a fixed MMD threshold; 0: the oracle watches every step) or query_rate (a target "
                f"fraction of queried steps), exactly one; got alpha={alpha!r}, query_rate={query_rate!r}"
            )
        if gamma is None and gate is None:
            raise ValueError("gamma (the mistake threshold on ||a* - a_learn||) is required, e.g. gamma=0.1")
        if frames_per_iteration is None:
            raise ValueError("frames_per_iteration is required (the env steps of one iteration), e.g. 100")
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {tuple(VARIANTS)}, got {variant!r}")
        opts = dict(VARIANTS[variant])
        if gate is not None:  # the gate's own label rule
            check_given_gate(gate, OracleIntervention, self, gate_options)
            if unravel_key(gate.score_key) != unravel_key(MMD):
                raise ValueError(
                    f"gate reads its score under {gate.score_key!r}: MMD-IL's gate compares the mixture's MMD, "
                    f"score_key={MMD!r}"
                )
            opts["labels"] = gate.labels
        self.name = f"MMD-IL ({variant})"
        for k, v in dict(
            routing=routing, min_expert_size=min_expert_size, expert_data=expert_data, labels=labels
        ).items():
            if v is not None:
                opts[k] = v
        update = Mixture(  # (it checks its options)
            learner,
            observation_key,
            action_key,
            index,
            routing=opts["routing"],
            temperature=temperature,
            min_expert_size=opts["min_expert_size"],
            expert_data=opts["expert_data"],
            options={"variant": variant},
        )
        if opts["labels"] not in LABEL_RULES:
            raise ValueError(f"labels must be one of {LABEL_RULES}, got {opts['labels']!r}")
        if gate is None:
            gate = OracleIntervention(
                oracle,
                alpha=alpha,
                gamma=gamma,
                norm=norm,
                mistake=mistake,
                labels=opts["labels"],
                observation_key=observation_key,
                action_key=action_key,
                query_rate=query_rate,
                always_ask_novel=always_ask_novel,
                hold=hold,
            )
        super().__init__(gate=gate, update=update, **loop_arguments(locals()))
        self.variant = variant

    # the mixture's settings, as the update holds them
    routing = property(lambda self: self.update.routing, doc="The mixture's routing (``Mixture.routing``).")
    temperature = property(lambda self: self.update.temperature, doc="Soft routing's temperature.")
    min_expert_size = property(lambda self: self.update.min_expert_size, doc="Pairs a new expert needs.")
    expert_data = property(lambda self: self.update.expert_data, doc="What an expert is trained on.")
    pending = property(lambda self: self.update.pending, doc=Mixture.pending.__doc__)

    @property
    def options(self) -> dict:
        """The mixture settings in effect (the variant's, with explicit overrides)."""
        return dict(
            routing=self.routing,
            min_expert_size=self.min_expert_size,
            expert_data=self.expert_data,
            labels=self.gate.labels,
        )
