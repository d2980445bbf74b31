"""The gate of the collector's policy chain: ask the oracle where the state is unfamiliar, take over where the
learner errs.

The MMD-IL rule (Kim & Pineau 2013, Algorithm 1), for every state s of the batch:

    queried    = MMD(s, D_{k*}) > alpha              (alpha = 0: the oracle watches every step; a NaN MMD
                                                    counts as unfamiliar, so it is queried)
    intervened = queried and ||pi*(s) - a_learn||_p > gamma     (p = 1 in the paper)
    executed   = pi*(s) where intervened, a_learn elsewhere;  labels = the intervened (s, pi*(s))

Instead of a fixed ``alpha`` a gate can be given ``query_rate=r``: alpha is then a threshold tracked online
(:class:`~torchrl_mmdil.threshold.QueryRateThreshold`) so that a fraction r of the steps is queried. Every gate
writes the threshold in effect at each step under ``("mmdil", "alpha")``. The score compared with it is read
from ``score_key``: the mixture's ``("mmdil", "mmd")`` for MMD-IL, a peer's own novelty score otherwise
(``torchrl_mmdil.novelty``).

``labels="queried"`` keeps every answer the oracle gave as a label (where it was asked, its answer is data
even when the learner was within gamma); what is executed still follows the gamma rule, so safety is the
same. ``label_budget`` caps the labels this gate may still hand out.

DAgger's labelling is its own gate, :class:`DAggerMixture`: every step is queried and labelled, and
the executed action is the oracle's with probability beta (per step), the learner's otherwise; beta follows a
:class:`BetaSchedule`, which a loop sets to iteration i's with ``new_batch(budget, iteration=i)`` (``step()``
advances it by hand, as torchrl's exploration modules anneal with ``step()``).
Both gates share one base, :class:`OracleGate`: it asks the oracle on the queried rows, checks its answers,
spends the label budget, streams labels to a sink and writes the keys below, which it declares in
``in_keys`` / ``out_keys``.

Where it sits: after the policy, ``PolicyChain(env, policy, OracleIntervention(...))`` (a
``TensorDictSequential`` that declares what it writes, ``torchrl_mmdil.collection``), passed to a torchrl
collector as its policy. The oracle therefore runs where the policy runs: in the collector's
process for ``Collector`` (over one env or a batched ``SerialEnv``/``ParallelEnv``: one oracle call per
step for all envs), and inside each worker process for ``MultiSyncCollector`` / ``MultiaSyncCollector``
(the oracle must then be picklable, and the labels come back with the batch).
"""

from __future__ import annotations

import functools
import json
import math
from typing import Callable

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase

from ._checks import is_integer, is_real
from .keys import ALPHA, EXPERT, INTERVENED, LABELLED, LEARNER_ACTION, MMD, ORACLE_ACTION, QUERIED, update_entries
from .modules import as_module, callable_name, identity, other_pythons, tensor_function, without_code_digests
from .oracle import check_oracle_answer
from .threshold import QueryRateThreshold

__all__ = [
    "OracleGate",
    "OracleIntervention",
    "DAggerMixture",
    "BetaSchedule",
    "beta_schedule",
    "LABEL_RULES",
    "first_true",
]

LABEL_RULES = ("intervened", "queried")


_WRITTEN = [LEARNER_ACTION, ORACLE_ACTION, QUERIED, INTERVENED, LABELLED, ALPHA, EXPERT, MMD]


class OracleGate(TensorDictModuleBase):
    """What every oracle gate shares (subclasses say which rows are queried, intervened and labelled).

    The oracle becomes a TensorDictModule once, here: a callable ``observation [N, d] -> action [N, k]`` is
    wrapped to read ``observation_key``; a TensorDictModule writing ``action_key`` is used as is and receives
    the queried rows of the batch whole (so a privileged oracle can read other keys than the observation),
    with the learner's proposal under ``("mmdil", "learner_action")`` (a human oracle's window shows it).
    It is only called on the queried rows, and its answer is checked (:func:`check_oracle_answer`).

    Keys read (``in_keys``): ``observation_key`` and ``action_key`` (the learner's proposal), plus those the
    subclass needs. Keys written (``out_keys``): the executed action under ``action_key``;
    ``("mmdil","learner_action")``, ``("mmdil","oracle_action")`` (NaN where not queried),
    ``("mmdil","queried")``, ``("mmdil","intervened")`` (the oracle's action was executed),
    ``("mmdil","labelled")`` (the pair goes to the dataset), ``("mmdil","alpha")`` (the query threshold in
    effect: 0 for a gate that asks every step), and, when no ``MMDMixturePolicy`` wrote them
    before, ``("mmdil","expert")`` = 0 and ``("mmdil","mmd")`` = NaN.

    ``label_budget``: ``None`` (no cap) or the number of labels still allowed; decremented as labels are
    handed out. Once it is 0 the oracle is not asked any more (the learner drives). At the step that spends
    it, the labelled rows past the budget (in batch order) are neither labelled nor executed; where every
    queried row is labelled the oracle is not even asked for them. ``label_sink``: ``None`` or a callable
    ``(observations, actions)`` called with each step's new labels before the step goes on.
    """

    #: it calls the oracle (``collection.PolicyChain`` runs no module from here on to learn shapes)
    asks_oracle = True

    def __init__(
        self,
        oracle,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        label_budget: int | None = None,
        extra_in_keys: tuple = (),
    ) -> None:
        super().__init__()
        self.in_keys = [observation_key, action_key, *extra_in_keys]
        self.out_keys = [action_key, *_WRITTEN]
        self.oracle_name = callable_name(oracle)
        self._given_oracle = (oracle,)  # the object itself (a tuple: a module oracle is not registered twice)
        self.oracle = as_module(oracle, observation_key, action_key, name="oracle")
        self._oracle_reads_obs_only = not isinstance(oracle, TensorDictModuleBase)
        self.observation_key, self.action_key = observation_key, action_key
        self.label_budget = label_budget
        self.label_sink = None
        #: rows asked, taken over and seen since the counters were last zeroed (the loops zero them every iteration;
        #: an iteration the operator stops is counted from them)
        self.asked = self.took_over = self.steps = 0

    @property
    def label_budget(self) -> int | None:
        return self._label_budget

    @label_budget.setter
    def label_budget(self, value: int | None) -> None:
        if value is not None and not (is_integer(value) and value >= 0):
            raise ValueError(f"label_budget must be None or an int >= 0, got {value!r}")
        self._label_budget = None if value is None else int(value)

    # ------------------------------------------------------------------ between batches, and its state
    def asks(self, oracle) -> bool:
        """Whether ``oracle`` is the very object this gate was built with."""
        return self._given_oracle[0] is oracle

    #: the most rows one step has decided (a batched env, collector workers): a loaded threshold state is checked
    #: against it (its level stays within the clip's reach of such steps); kept in the gate's state
    rows_per_step = 1

    #: a query threshold tracked for a target rate (``torchrl_mmdil.threshold``), which the gate's ``step(window)``
    #: re-estimates between iterations; None: nothing to re-estimate (the loop then scores no window)
    threshold = None

    def new_batch(self, label_budget: int | None, iteration: int | None = None) -> None:
        """Before each batch (the loop calls it): the labels still allowed, and this batch's counts from 0;
        ``iteration``: the loop's iteration the batch is for (DAgger's beta is beta_i)."""
        self.label_budget = label_budget
        self.asked = self.took_over = self.steps = 0

    def account(self, batch: TensorDictBase) -> None:
        """A batch collected elsewhere (collector workers, each deciding on a copy of this gate) reaches this one:
        what the gate tracks observes its steps (nothing here; a tracked threshold in :class:`OracleIntervention`)."""

    def check(self, loop) -> None:
        """When a loop is built with this gate (its env made, its update and backend chosen): what this gate needs of
        them, refused before the oracle is asked anything — here, a score it reads (``in_keys`` beyond the
        observation and action) that neither the env nor the update's policy writes (``update.writes``)."""
        own = {unravel_key(k) for k in (loop.observation_key, loop.action_key, *loop.update.writes)}
        own |= {unravel_key(k) for k in loop.env.full_observation_spec.keys(True, True)}
        missing = [k for k in self.in_keys if unravel_key(k) not in own]
        if missing:
            hint = (
                "MMD-IL's gate reads the mixture's MMD: use the Mixture update (with one learner, a robot-gated gate is "
                "a NoveltyGate, e.g. NoveltyGate(oracle, MMDNovelty(index), ...) with Aggregate(learner, index=index))"
                if unravel_key(MMD) in missing
                else "give the env or the update's policy that key"
            )
            raise ValueError(
                f"gate: {type(self).__name__} reads {missing}, which neither the env nor the update's policy writes; "
                + hint
            )

    def learn(self, buffer, policy) -> None:
        """After the loop's data or policy changed (D_0, an iteration's labels, a resume): what the gate learns from
        the labelled data (a ``PartitionedReplayBuffer``) and the policy (nothing here; a novelty in
        ``torchrl_mmdil.novelty.NoveltyGate``)."""

    def observe_batch(self, batch: TensorDictBase) -> None:
        """After each iteration, its whole batch (nothing here; a failure-risk estimate in ``NoveltyGate``)."""

    def fingerprint(self) -> dict:
        """The gate's options a checkpoint must have been written with (JSON-able)."""
        return {}

    def _built_as(self) -> str:
        """The gate's class and options (its :meth:`fingerprint`), as JSON: what its state may be loaded into."""
        return json.dumps({"class": type(self).__qualname__, **self.fingerprint()}, sort_keys=True, default=str)

    def _refuse_other_gates(self, state: dict) -> None:
        """``ValueError`` naming what differs when ``state`` was written by a gate of another class or options
        (checked before any of it is set)."""
        written_by, built_as = state.get("gate"), self._built_as()
        if written_by is not None and other_pythons(written_by):  # written on another Python
            written_by, built_as = without_code_digests(written_by), without_code_digests(built_as)
        if written_by is not None and written_by != built_as:
            theirs, mine = json.loads(written_by), json.loads(built_as)
            differs = ", ".join(
                f"{k}: state {theirs.get(k)!r} vs this gate {mine.get(k)!r}"
                for k in sorted(set(theirs) | set(mine))
                if theirs.get(k) != mine.get(k)
            )
            raise ValueError(
                f"the gate state was written by another gate ({differs}): load it into a gate built the same way"
            )

    def get_extra_state(self) -> dict:
        """The gate's own state, in ``state_dict()`` (``"_extra_state"``; a checkpoint stores it): the gate it was
        written by (``"gate"``: class and options), the label budget and the counts of the last batch (subclasses
        add their threshold's)."""
        return {
            "gate": self._built_as(),
            "label_budget": self.label_budget,
            "counts": torch.tensor([self.asked, self.took_over, self.steps]),
            "rows_per_step": self.rows_per_step,
        }

    def set_extra_state(self, state: dict) -> None:
        """Restore :meth:`get_extra_state`'s (a key it leaves out: its default — no budget, zero counts). A state
        written by another kind of gate, or by one with other options, is refused naming what differs (a checkpoint
        compares the same options in its fingerprint and leaves ``"gate"`` out)."""
        self._refuse_other_gates(state)
        counts = state.get("counts", torch.zeros(3, dtype=torch.long))
        if not (torch.is_tensor(counts) and counts.shape == (3,) and not counts.is_floating_point()):
            raise ValueError(f"the gate's counts must be three integers (asked, took over, steps), got {counts!r}")
        budget = state.get("label_budget")
        self.label_budget = None if budget is None else int(budget)
        self.asked, self.took_over, self.steps = (int(v) for v in counts)

    # ------------------------------------------------------------------ what a gate defines
    _labels_every_query = False  # every oracle answer becomes a label (DAgger, labels="queried")
    _decides_every_step = False  # _decide runs even when nobody was asked (DAgger: its coin stream stays per step)

    def _queried(self, tensordict: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        raise NotImplementedError

    def _decide(self, tensordict, queried, oracle_action, learner) -> tuple[torch.Tensor, torch.Tensor]:
        """``(intervened, labelled)`` masks of the batch."""
        raise NotImplementedError

    def current_alpha(self) -> float:
        """The query threshold in effect (written under ``("mmdil", "alpha")``); 0: every step is asked."""
        return 0.0

    # ------------------------------------------------------------------ the shared step
    def _query_mask(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        if self.label_budget == 0:  # spent: the oracle is not asked
            return torch.zeros(batch, dtype=torch.bool, device=device)
        queried = self._queried(td, batch, device)
        if self.label_budget is not None and self._labels_every_query:
            queried = first_true(queried, self.label_budget)  # every answer is a label: ask for no more than allowed
        return queried

    def _ask(
        self, tensordict: TensorDictBase, obs: torch.Tensor, queried: torch.Tensor, n: int, learner: torch.Tensor
    ) -> torch.Tensor:
        """The oracle's actions at the ``n`` >= 1 queried rows (NaN elsewhere)."""
        every = n == queried.numel()  # the whole batch asked (alpha = 0, DAgger): no row gather or scatter
        rows = None if every else queried.reshape(-1).nonzero().squeeze(-1)
        width = learner.shape[-1]
        if self._oracle_reads_obs_only:  # a wrapped callable: called on the tensor, its answer checked below
            if getattr(self, "_oracle_fn_of", None) is not self.oracle:
                self._oracle_fn = tensor_function(self.oracle, self.observation_key, self.action_key)
                self._oracle_fn_of = self.oracle
            obs = obs.reshape(-1, obs.shape[-1])
            a_star = self._oracle_fn(
                obs.clone() if every else obs[rows]
            )  # a copy: the batch's states are not the oracle's to change
        else:
            sub = tensordict.reshape(-1)
            sub = (sub.clone() if every else sub[rows]).exclude(self.action_key, "mmdil")  # a copy, as above
            proposal = learner.reshape(-1, width)
            sub.set(LEARNER_ACTION, proposal if every else proposal[rows])  # the proposal, to show or use
            a_star = self.oracle(sub).get(self.action_key)
        a_star = check_oracle_answer(self.oracle_name, a_star, (n, width), learner.dtype)
        if every:  # a copy: the oracle may hand out a buffer it reuses
            return a_star.to(learner.device, copy=True).reshape(learner.shape)
        oracle_action = torch.full_like(learner, float("nan"))
        oracle_action.view(-1, width)[rows] = a_star.to(learner.device)
        return oracle_action

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        learner = tensordict.get(self.action_key, None)
        if learner is None:  # e.g. appended to an env: no policy proposed an action
            raise RuntimeError(
                f"{type(self).__name__} belongs in the policy chain after the policy, "
                f"PolicyChain(env, policy, {type(self).__name__}(...)), not on an env: the tensordict it got has no "
                f"proposed action under {self.action_key!r}"
            )
        batch, device = obs.shape[:-1], obs.device
        alpha = self.current_alpha()  # before the step: a tracked threshold moves once the step is decided
        queried = self._query_mask(tensordict, batch, device)
        if queried.numel() > self.rows_per_step:
            self.rows_per_step = queried.numel()
        n = int(np.count_nonzero(queried.numpy())) if queried.device.type == "cpu" else int(queried.sum())
        if n or self._decides_every_step:
            oracle_action = (
                self._ask(tensordict, obs, queried, n, learner) if n else torch.full_like(learner, float("nan"))
            )
            intervened, labelled = self._decide(tensordict, queried, oracle_action, learner)
            if self.label_budget is not None:
                kept = first_true(labelled, self.label_budget)
                intervened = intervened & (kept | ~labelled)  # a take-over past the budget is not executed either
                labelled = kept
                self.label_budget -= int(labelled.sum())
            if self.label_sink is not None and labelled.any():  # on disk before the step goes on
                flat = labelled.reshape(-1)
                self.label_sink(
                    obs.reshape(-1, obs.shape[-1])[flat], oracle_action.reshape(-1, learner.shape[-1])[flat]
                )
            executed = torch.where(
                intervened.unsqueeze(-1), oracle_action, learner
            )  # a new tensor: learner is not aliased
        else:  # nobody asked: nothing to judge, label or spend; the learner's action (a copy) is executed
            oracle_action = torch.full_like(learner, float("nan"))
            intervened = labelled = torch.zeros_like(queried)
            executed = learner.clone()
        tensordict.set(self.action_key, executed)
        self.asked, self.steps = self.asked + n, self.steps + queried.numel()
        if n or self._decides_every_step:
            self.took_over += int(intervened.sum())
        entries = {
            LEARNER_ACTION[1]: learner,
            ORACLE_ACTION[1]: oracle_action,
            QUERIED[1]: queried,
            INTERVENED[1]: intervened,
            LABELLED[1]: labelled,
        }
        entries[ALPHA[1]] = torch.full(batch, alpha, dtype=torch.float32, device=device)
        if tensordict.get(EXPERT, None) is None:  # no MMDMixturePolicy before this gate
            entries[EXPERT[1]] = torch.zeros(batch, dtype=torch.long, device=device)
        if tensordict.get(MMD, None) is None:
            entries[MMD[1]] = torch.full(batch, float("nan"), device=device)
        update_entries(tensordict, entries)
        return tensordict


class OracleIntervention(OracleGate):
    """The alpha/gamma gate of MMD-IL as a policy-chain module (see :class:`OracleGate` for the oracle,
    the keys, ``label_budget`` and ``label_sink``).

    Args:
        oracle: a callable ``observation [N, d] -> action [N, k]``, or a TensorDictModule writing
            ``action_key`` (it receives the queried rows whole).
        alpha: fixed query threshold on the score at ``score_key`` (``("mmdil", "mmd")``, written by
            ``MMDMixturePolicy``); 0 queries every step and then needs no score (it is then not in
            ``in_keys``). ``None`` with no ``query_rate``: 0.
        gamma: mistake threshold on ``||a* - a_learn||_norm``.
        norm: the order p of the mistake norm (1 as in the paper; 2, ``math.inf``, ...).
        mistake: ``None`` for the norm rule above. Otherwise a callable ``(tensordict, oracle_action,
            learner_action) -> bool [*B]`` that replaces ``||a* - a|| > gamma`` as the definition of a mistake
            (e.g. "this action makes a collision imminent", as in the paper's navigation test runs); it sees
            the whole batch, and its answer is only used where the oracle was queried.
        labels: ``"intervened"`` (Algorithm 1: the take-over pairs) or ``"queried"`` (every answer of the
            oracle; what is executed still follows the gamma rule).
        label_budget: see :class:`OracleGate`.
        query_rate: instead of ``alpha`` (give one of the two): the target fraction of queried steps; the
            threshold is then tracked online by :attr:`threshold`, a
            :class:`~torchrl_mmdil.threshold.QueryRateThreshold` (``window``, ``step_size``: its arguments).
        score_key: where the novelty score compared with the threshold is read (a NaN score is queried).
        always_ask_novel: with ``query_rate``: whether a state more novel than every score in the threshold's
            window is asked whatever the rate (True) or the budget is strict (False; see
            :class:`~torchrl_mmdil.threshold.QueryRateThreshold`).
        hold: ``None`` (each step decided alone) or k >= 1: after a take-over the oracle keeps control of that
            episode — it is asked and its action executed (and labelled) at every step — until the learner's
            proposal has been within gamma of its action (not a ``mistake``) for k steps in a row; the k-th such
            step is the learner's again (LazyDAgger's switch-back rule: fewer robot -> oracle hand-overs). An
            episode's end releases it: a new trajectory id under ``("collector", "traj_ids")`` (torchrl's
            collectors write it) or ``is_init`` (torchrl's ``InitTracker``); a tensordict with neither (a plain
            ``env.rollout``) cannot show where an episode ends, so a hold then lasts across resets until the
            learner agrees. :meth:`release` releases every row (the loops call it before each iteration's
            batch). The rows held count as queried, so a ``query_rate`` threshold takes them out of the rate it
            hands to new states, and once its level reaches 1 (over budget) every held episode is handed back:
            the budget holds with a hold too.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> gate = OracleIntervention(lambda obs: torch.ones(obs.shape[0], 1), alpha=0.0, gamma=0.5)
        >>> td = TensorDict(observation=torch.zeros(2, 3), action=torch.tensor([[0.9], [0.0]]), batch_size=[2])
        >>> gate(td)["action"].squeeze(-1).tolist(), td["mmdil", "intervened"].tolist()
        ([0.8999999761581421, 1.0], [False, True])
    """

    def __init__(
        self,
        oracle: Callable,
        alpha: float | None = None,
        gamma: float = 0.0,
        norm: float = 1,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        mistake: Callable | None = None,
        labels: str = "intervened",
        label_budget: int | None = None,
        *,
        query_rate: float | None = None,
        score_key: NestedKey = MMD,
        window: int = 2000,
        step_size: float = 0.05,
        always_ask_novel: bool = True,
        hold: int | None = None,
    ) -> None:
        if alpha is not None and query_rate is not None:
            raise ValueError(f"give alpha or query_rate, not both (got alpha={alpha!r}, query_rate={query_rate!r})")
        if hold is not None and not (is_integer(hold) and hold >= 1):
            raise ValueError(
                f"hold must be None or an int >= 1 (steps of agreement before the robot drives again), got {hold!r}"
            )
        threshold = (
            None
            if query_rate is None
            else QueryRateThreshold(query_rate, window, step_size, always_ask_novel=always_ask_novel)
        )
        if threshold is None and always_ask_novel is not True:
            raise ValueError(
                f"always_ask_novel is an option of query_rate (a tracked threshold), got {always_ask_novel!r} with alpha"
            )
        if threshold is None:
            alpha = 0.0 if alpha is None else alpha
            _check_nonneg("alpha", alpha)
        _check_nonneg("gamma", gamma)
        if not (is_real(norm) and norm > 0):
            raise ValueError(f"norm must be a positive order (1, 2, math.inf, ...), got {norm!r}")
        if mistake is not None and not callable(mistake):
            raise ValueError(
                f"mistake must be None or a callable (tensordict, oracle_action, learner_action) -> mask, got {mistake!r}"
            )
        if labels not in LABEL_RULES:
            raise ValueError(f"labels must be one of {LABEL_RULES}, got {labels!r}")
        scored = threshold is not None or alpha > 0
        super().__init__(
            oracle, observation_key, action_key, label_budget, extra_in_keys=(score_key,) if scored else ()
        )
        self.alpha = None if threshold is not None else float(alpha)  # None: tracked (current_alpha())
        self.threshold = threshold
        self.score_key = score_key
        self.gamma, self.norm = float(gamma), float(norm)
        self.mistake = mistake
        self.labels = labels
        self.hold = None if hold is None else int(hold)
        self.release()

    def release(self) -> None:
        """Hand every held episode back to the learner (``hold``): :meth:`new_batch` calls it."""
        self._held = self._agreed = self._traj = self._step_traj = None

    def new_batch(self, label_budget: int | None, iteration: int | None = None) -> None:
        super().new_batch(label_budget, iteration)
        self.release()  # a new batch: no episode is held over from the last one

    def step(self, window: TensorDictBase) -> None:
        """Between iterations (``query_rate``; as torchrl's exploration modules ``step()``): the tracked threshold's
        window becomes ``window``'s scores, the last iteration's states as the policy now scores them (a
        TensorDict the policy wrote). A fixed alpha: nothing."""
        if self.threshold is not None:
            self.threshold.refresh(self.score(window))

    def account(self, batch: TensorDictBase) -> None:
        """A batch collected elsewhere (collector workers, each deciding on a copy of this threshold): the tracked
        threshold observes its steps in time order, all the rows of a step together."""
        if self.threshold is None:
            return
        scores, queried = batch.get(self.score_key), batch.get(QUERIED)
        for t in range(scores.shape[-1]):
            self.threshold.observe(scores[..., t], queried[..., t])

    def get_extra_state(self) -> dict:
        state = super().get_extra_state()
        if self.threshold is not None:
            state["threshold"] = self.threshold.state_dict()
        return state

    def set_extra_state(self, state: dict) -> None:
        self._refuse_other_gates(state)
        self.rows_per_step = max(self.rows_per_step, int(state.get("rows_per_step", 1)))
        if self.threshold is not None:
            if "threshold" not in state:
                raise ValueError(
                    "the gate state has no query-rate threshold: it was not written by a gate with query_rate"
                )
            self.threshold.load_state_dict(state["threshold"], batch=self.rows_per_step)
        super().set_extra_state(state)

    def fingerprint(self) -> dict:
        return {
            "alpha": self.alpha,
            **({"query_rate": self.query_rate} if self.query_rate else {}),
            "gamma": self.gamma,
            "norm": self.norm,
            "mistake": None if self.mistake is None else identity(self.mistake),
            "always_ask_novel": self.always_ask_novel,
            "hold": self.hold,
            "labels": self.labels,
        }

    @property
    def always_ask_novel(self) -> bool:
        return True if self.threshold is None else self.threshold.always_ask_novel

    @property
    def query_rate(self) -> float | None:
        """The target query rate (None for a fixed alpha)."""
        return None if self.threshold is None else self.threshold.rate

    @property
    def _labels_every_query(self) -> bool:
        return self.labels == "queried"

    def current_alpha(self) -> float:
        return self.alpha if self.threshold is None else self.threshold.threshold()

    def score(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The novelty score of each row (what is compared with alpha), read from ``score_key``."""
        score = tensordict.get(self.score_key, None)
        if score is None:
            what = f"alpha={self.alpha} > 0" if self.threshold is None else f"query_rate={self.query_rate}"
            raise KeyError(
                f"{what} needs the score {self.score_key} (for {MMD}: an MMDMixturePolicy placed before the gate)"
            )
        return score

    def _queried(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        if self.threshold is None and self.alpha == 0.0:
            return torch.ones(batch, dtype=torch.bool, device=device)
        score = self.score(td)
        if self.threshold is not None:
            return self.threshold.decide(score)
        return ~(score <= self.alpha)  # score > alpha, and a NaN score (nothing known) counts as unfamiliar

    def _held_rows(self, td: TensorDictBase, batch: torch.Size) -> torch.Tensor | None:
        """The rows the oracle still holds (``hold``), an ended episode's released; None when none is held."""
        traj = td.get(("collector", "traj_ids"), None)
        traj = None if traj is None else traj.reshape(batch).clone()
        held, self._step_traj = self._held, traj
        if held is None or held.shape != batch:
            self._held = self._agreed = self._traj = None
            return None
        if traj is not None and self._traj is not None:
            held = held & (traj.to(held.device) == self._traj.to(held.device))  # another trajectory: a new episode
        init = td.get("is_init", None)
        if init is not None:
            held = held & ~init.reshape(batch).bool().to(held.device)
        self._held = held
        return held if bool(held.any()) else None

    def _query_mask(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        queried = super()._query_mask(td, batch, device)
        if self.hold is not None:
            held = self._held_rows(td, batch)
            if held is not None and self.threshold is not None and self.threshold.level >= 1.0:
                self._held = held = None  # over budget (the level at its top): every held episode is handed back
            if held is not None and self.label_budget != 0:
                queried = queried | held.to(queried.device)
                if self.label_budget is not None and self._labels_every_query:
                    queried = first_true(queried, self.label_budget)  # every answer is a label: no more than allowed
        if self.threshold is not None and self.label_budget != 0:  # the rows finally asked
            self.threshold.observe(td.get(self.score_key), queried)
        return queried

    def _decide(self, tensordict, queried, oracle_action, learner):
        batch = queried.shape  # called only with some row asked
        if self.mistake is None:
            err = torch.linalg.vector_norm(oracle_action - learner, ord=self.norm, dim=-1)
            wrong = err > self.gamma  # NaN (not queried) compares False
        else:
            wrong = torch.as_tensor(self.mistake(tensordict, oracle_action, learner), device=queried.device)
            if wrong.shape != batch:
                raise ValueError(f"mistake must return a mask of shape {tuple(batch)}, got {tuple(wrong.shape)}")
            wrong = wrong.bool()
        intervened = queried & wrong
        if self.hold is not None:
            intervened = self._hold_decision(queried, wrong, intervened)
        return intervened, (queried if self.labels == "queried" else intervened)

    def _hold_decision(self, queried, wrong, intervened) -> torch.Tensor:
        """``hold``: a held row stays the oracle's until its k-th agreeing step in a row; every row the oracle
        drives at this step is held at the next."""
        held = self._held if self._held is not None and self._held.shape == queried.shape else None
        agreed = torch.zeros(queried.shape, dtype=torch.long, device=queried.device)
        if held is not None:
            held = held.to(queried.device) & queried
            agreed = torch.where(held & ~wrong, self._agreed.to(queried.device) + 1, agreed)
            intervened = intervened | (held & (agreed < self.hold))  # agreeing, not yet k times: still the oracle's
        self._held, self._agreed = intervened.clone(), torch.where(intervened, agreed, 0)
        self._traj = self._step_traj  # the episodes these rows were in
        return intervened

    @property
    def mistake_name(self) -> str | None:
        """The mistake rule's name (None for the norm rule), for reprs and checkpoint fingerprints."""
        return None if self.mistake is None else callable_name(self.mistake)

    def _threshold_repr(self) -> str:
        out = f"alpha={self.alpha}" if self.threshold is None else f"query_rate={self.query_rate}"
        out += "" if self.always_ask_novel else ", always_ask_novel=False"
        return out + ("" if self.hold is None else f", hold={self.hold}")

    def __repr__(self) -> str:
        rule = f"gamma={self.gamma}, norm={self.norm}" if self.mistake is None else f"mistake={self.mistake_name}"
        return f"{type(self).__name__}({self._threshold_repr()}, {rule}, labels={self.labels!r}, oracle={self.oracle_name})"


def beta_schedule(spec) -> Callable[[int], float]:
    """beta_i for iteration i >= 1 (beta_0 = 1 is the demonstration) as a function of i.

    ``"zero"`` (default): beta_i = 0; a float p in [0, 1]: beta_i = p**i; a callable i -> beta is used as is.
    """
    if isinstance(spec, BetaSchedule):
        return spec.fn
    if callable(spec):
        return spec
    if spec is None or spec == "zero":
        return _zero
    if is_real(spec) and 0.0 <= spec <= 1.0:
        return functools.partial(_power, float(spec))  # picklable: collector workers get a copy
    raise ValueError(f"beta_schedule must be 'zero', a float in [0, 1] or a callable, got {spec!r}")


def _zero(i: int) -> float:
    return 0.0


def _power(p: float, i: int) -> float:
    return p**i


class BetaSchedule:
    """DAgger's beta over iterations, advanced with :meth:`step` (one call per iteration).

    ``spec`` as in :func:`beta_schedule`; ``iteration`` is the iteration whose beta :attr:`value` gives
    (1 at the start: beta_0 = 1 is the demonstration itself).

    Example:
        >>> s = BetaSchedule(0.5)
        >>> s.value, s.step().value, s.step().value
        (0.5, 0.25, 0.125)
    """

    def __init__(self, spec="zero", iteration: int = 1) -> None:
        self.fn = beta_schedule(spec)
        self.name = spec if isinstance(spec, (str, int, float, type(None))) else callable_name(spec)
        if not (is_integer(iteration) and iteration >= 1):
            raise ValueError(f"iteration must be an int >= 1, got {iteration!r}")
        self.iteration = int(iteration)

    @property
    def value(self) -> float:
        beta = self.fn(self.iteration)
        if not (is_real(beta) and 0.0 <= beta <= 1.0):
            raise ValueError(
                f"beta_schedule returned {beta!r} for iteration {self.iteration}; expected a number in [0, 1]"
            )
        return float(beta)

    def step(self, iterations: int = 1) -> "BetaSchedule":
        self.iteration += int(iterations)
        return self

    def state_dict(self) -> dict:
        return {"iteration": self.iteration}

    def load_state_dict(self, state: dict) -> None:
        self.iteration = int(state["iteration"])

    def __repr__(self) -> str:
        return f"BetaSchedule({self.name!r}, iteration={self.iteration})"


class DAggerMixture(OracleGate):
    """DAgger's labelling (Ross et al. 2011) as a policy-chain module: every step is queried and labelled
    (within ``label_budget``), and the executed action is the oracle's with probability beta per step,
    the learner's otherwise (see :class:`OracleGate` for the oracle and the keys).

    Args:
        oracle: as for :class:`OracleIntervention`.
        schedule: a :class:`BetaSchedule`, or its spec (``"zero"``, a float p for p**i, a callable i -> beta).
            :meth:`step` advances it; the loop sets it to iteration i's with ``new_batch(budget, iteration=i)``.
        generator: the ``torch.Generator`` of the coin flips (seed it for reproducible runs).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mix = DAggerMixture(lambda obs: torch.ones(obs.shape[0], 1), schedule=lambda i: 1.0)
        >>> td = mix(TensorDict(observation=torch.zeros(2, 3), action=torch.zeros(2, 1), batch_size=[2]))
        >>> td["action"].squeeze(-1).tolist(), td["mmdil", "labelled"].tolist()
        ([1.0, 1.0], [True, True])
    """

    _labels_every_query = True
    _decides_every_step = True

    def __init__(
        self,
        oracle: Callable,
        schedule="zero",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        generator: torch.Generator | None = None,
        label_budget: int | None = None,
    ) -> None:
        super().__init__(oracle, observation_key, action_key, label_budget)
        self.schedule = schedule if isinstance(schedule, BetaSchedule) else BetaSchedule(schedule)
        self.generator = generator

    @property
    def beta(self) -> float:
        return self.schedule.value

    def __getstate__(self):  # to collector workers: the generator as its state (a torch.Generator is not sent)
        state = dict(self.__dict__)
        gen = state.get("generator")
        if isinstance(gen, torch.Generator):
            state["generator"] = ("torch.Generator", gen.get_state().numpy().tobytes(), str(gen.device))
        return state

    def __setstate__(self, state):
        gen = state.get("generator")
        if isinstance(gen, tuple) and gen and gen[0] == "torch.Generator":
            g = torch.Generator(device=gen[2])
            g.set_state(torch.frombuffer(bytearray(gen[1]), dtype=torch.uint8))
            state = {**state, "generator": g}
        self.__dict__.update(state)

    def step(self, iterations: int = 1) -> None:
        """Advance beta to the next iteration's."""
        self.schedule.step(iterations)

    def new_batch(self, label_budget: int | None, iteration: int | None = None) -> None:
        """As :class:`OracleGate`'s; with ``iteration`` beta is that iteration's (the loop gives it)."""
        super().new_batch(label_budget, iteration)
        if iteration is not None:
            self.schedule.load_state_dict({"iteration": iteration})

    def get_extra_state(self) -> dict:
        """:class:`OracleGate`'s, and the coin flips' generator state (``"generator"``, where it has one)."""
        state = super().get_extra_state()
        if isinstance(self.generator, torch.Generator):
            state["generator"] = self.generator.get_state()
        return state

    def set_extra_state(self, state: dict) -> None:
        super().set_extra_state(state)
        if isinstance(self.generator, torch.Generator) != ("generator" in state):
            raise ValueError(
                "the gate state and this DAggerMixture disagree on the coin generator: "
                + ("the state has none" if isinstance(self.generator, torch.Generator) else "this gate has none")
            )
        if "generator" in state:
            self.generator.set_state(state["generator"])

    def check(self, loop) -> None:
        super().check(loop)
        if not isinstance(self.generator, torch.Generator):
            raise ValueError(
                "gate: give the DAggerMixture its coins' generator, e.g. generator=torch.Generator().manual_seed(0) "
                "(a checkpoint keeps its state, so a resume draws the coins the run would have)"
            )

    def fingerprint(self) -> dict:
        return {"beta_schedule": self.schedule.name}

    def _queried(self, td, batch, device):
        return torch.ones(batch, dtype=torch.bool, device=device)

    def _decide(self, tensordict, queried, oracle_action, learner):
        gen_device = "cpu" if self.generator is None else self.generator.device
        coin = torch.rand(queried.shape, generator=self.generator, device=gen_device)
        return queried & (coin.to(queried.device) < self.beta), queried

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.schedule!r}, oracle={self.oracle_name})"


def first_true(mask: torch.Tensor, n: int) -> torch.Tensor:
    """``mask`` with only its first ``n`` True entries (in flattened order) kept."""
    flat = mask.reshape(-1)
    return (flat & (flat.cumsum(0) <= n)).reshape(mask.shape)


def _check_nonneg(name: str, value) -> None:
    if not (is_real(value) and (math.isfinite(value) or value == math.inf) and value >= 0):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
