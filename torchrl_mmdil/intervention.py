"""The collector transform: ask the oracle where the state is unfamiliar, take over where the learner errs.

The MMD-IL rule (Kim & Pineau 2013, Algorithm 1), for every state s of the batch:

    queried    = MMD(s, D_{k*}) > alpha              (alpha = 0: the oracle watches every step)
    intervened = queried and ||pi*(s) - a_learn||_p > gamma     (p = 1 in the paper)
    executed   = pi*(s) where intervened, a_learn elsewhere;  labels = the intervened (s, pi*(s))

``labels="queried"`` keeps every answer the oracle gave as a label (where it was asked, its answer is data
even when the learner was within gamma); what is executed still follows the gamma rule, so safety is the
same. ``label_budget`` caps the labels this transform may still hand out.

DAgger's labelling is the same transform with ``beta`` set: every step is queried and labelled, and the
executed action is the oracle's with probability beta (per step), the learner's otherwise.

Where it sits: after the policy, ``TensorDictSequential(policy, OracleIntervention(...))``, passed to a
torchrl collector as its policy. The oracle therefore runs where the policy runs: in the collector's
process for ``Collector`` (over one env or a batched ``SerialEnv``/``ParallelEnv``: one oracle call per
step for all envs), and inside each worker process for ``MultiSyncCollector`` / ``MultiaSyncCollector``
(the oracle must then be picklable, and the labels come back with the batch).
"""

from __future__ import annotations

import contextlib
import math
from typing import Callable

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.transforms import Transform

from ._checks import is_integer, is_real
from .policy import EXPERT, LEARNER_ACTION, MMD

__all__ = ["OracleIntervention", "DryRun", "OracleError", "check_oracle_answer", "ORACLE_ACTION", "QUERIED", "INTERVENED",
           "LABELLED", "LABEL_RULES"]

ORACLE_ACTION = ("mmdil", "oracle_action")
QUERIED = ("mmdil", "queried")
INTERVENED = ("mmdil", "intervened")
LABELLED = ("mmdil", "labelled")
LABEL_RULES = ("intervened", "queried")


class DryRun:
    """A module that can run *dry*: within ``dry_run()`` it writes its keys but asks no oracle, counts no
    label and leaves its state alone. A torchrl ``Collector`` runs its policy once when it is built, to learn
    the output keys, and that call must not cost an oracle query; ``collect`` enters every such module's
    ``dry_run()`` around the collector's construction."""

    dry = False

    @contextlib.contextmanager
    def dry_run(self):
        self.dry = True
        try:
            yield self
        finally:
            self.dry = False


class OracleIntervention(DryRun, Transform):
    """The alpha/gamma gate of MMD-IL (or DAgger's beta-mixture) as a policy-chain transform.

    Args:
        oracle: a callable ``observation [N, d] -> action [N, k]``, or a TensorDictModule writing
            ``action_key``, which receives the queried rows of the batch whole (so a privileged oracle can
            read other keys than the observation). It is only called on the queried rows.
        alpha: query threshold on ``("mmdil", "mmd")`` (written by ``MMDMixturePolicy``); 0 queries every
            step and then needs no MMD key.
        gamma: mistake threshold on ``||a* - a_learn||_norm``.
        norm: the order p of the mistake norm (1 as in the paper; 2, ``math.inf``, ...).
        beta: ``None`` for MMD-IL. A number in [0, 1] switches to DAgger: query and label every step,
            execute the oracle's action with probability beta. Can be changed between iterations.
        generator: the ``torch.Generator`` of the beta coin flips (seed it for reproducible runs).
        mistake: ``None`` for the norm rule above. Otherwise a callable ``(tensordict, oracle_action,
            learner_action) -> bool [*B]`` that replaces ``||a* - a|| > gamma`` as the definition of a mistake
            (e.g. "this action makes a collision imminent", as in the paper's navigation test runs); it sees
            the whole batch, and its answer is only used where the oracle was queried.
        labels: ``"intervened"`` (Algorithm 1: the take-over pairs) or ``"queried"`` (every answer of the
            oracle). DAgger mode (``beta``) always labels every queried step.
        label_budget: ``None`` (no cap) or the number of labels still allowed; decremented as labels are
            handed out. Once it is 0 the oracle is not asked any more (the learner drives). At the step that
            spends it, the labelled rows past the budget (in batch order) are neither labelled nor executed;
            where every queried row is labelled (DAgger, ``labels="queried"``) the oracle is not even asked
            for them.

    Keys written (docs/algorithm.md): the executed action under ``action_key``; ``("mmdil","learner_action")``,
    ``("mmdil","oracle_action")`` (NaN where not queried), ``("mmdil","queried")``,
    ``("mmdil","intervened")`` (the oracle's action was executed), ``("mmdil","labelled")`` (the pair
    goes to the dataset: == intervened for MMD-IL, == queried for DAgger), and, when the policy is not an
    ``MMDMixturePolicy``, ``("mmdil","expert")`` = 0 and ``("mmdil","mmd")`` = NaN.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> gate = OracleIntervention(lambda obs: torch.ones(obs.shape[0], 1), alpha=0.0, gamma=0.5)
        >>> td = TensorDict(observation=torch.zeros(2, 3), action=torch.tensor([[0.9], [0.0]]), batch_size=[2])
        >>> gate(td)["action"].squeeze(-1).tolist(), td["mmdil", "intervened"].tolist()
        ([0.8999999761581421, 1.0], [False, True])
    """

    def __init__(self, oracle: Callable, alpha: float = 0.0, gamma: float = 0.0, norm: float = 1,
                 beta: float | None = None, observation_key: NestedKey = "observation",
                 action_key: NestedKey = "action", generator: torch.Generator | None = None,
                 mistake: Callable | None = None, labels: str = "intervened", label_budget: int | None = None) -> None:
        super().__init__(in_keys=[], out_keys=[])
        if oracle is None or not callable(oracle):
            raise ValueError(f"oracle must be a TensorDictModule or a callable, got {oracle!r}")
        _check_nonneg("alpha", alpha)
        _check_nonneg("gamma", gamma)
        if not (is_real(norm) and norm > 0):
            raise ValueError(f"norm must be a positive order (1, 2, math.inf, ...), got {norm!r}")
        self.oracle = oracle
        self.alpha, self.gamma, self.norm = float(alpha), float(gamma), float(norm)
        self.beta = beta
        self.observation_key, self.action_key = observation_key, action_key
        self.generator = generator
        if mistake is not None and not callable(mistake):
            raise ValueError(f"mistake must be None or a callable (tensordict, oracle_action, learner_action) -> mask, got {mistake!r}")
        if mistake is not None and beta is not None:
            raise ValueError("mistake and beta exclude each other: DAgger (beta) executes a coin flip, not a mistake rule")
        self.mistake = mistake
        if labels not in LABEL_RULES:
            raise ValueError(f"labels must be one of {LABEL_RULES}, got {labels!r}")
        self.labels = labels
        self.label_budget = label_budget
        self.label_sink = None  # a callable (observations, actions) called with each step's new labels


    @property
    def label_budget(self) -> int | None:
        return self._label_budget

    @label_budget.setter
    def label_budget(self, value: int | None) -> None:
        if value is not None and not (is_integer(value) and value >= 0):
            raise ValueError(f"label_budget must be None or an int >= 0, got {value!r}")
        self._label_budget = None if value is None else int(value)

    @property
    def beta(self) -> float | None:
        return self._beta

    @beta.setter
    def beta(self, value: float | None) -> None:
        if value is not None and not (is_real(value) and 0.0 <= value <= 1.0):
            raise ValueError(f"beta must be None or in [0, 1], got {value!r}")
        self._beta = None if value is None else float(value)

    @classmethod
    def dagger(cls, oracle: Callable, beta: float = 0.0, **kwargs) -> "OracleIntervention":
        """DAgger's labelling: every step queried and labelled, oracle executed with probability beta."""
        return cls(oracle, alpha=0.0, beta=beta, **kwargs)

    def _query_mask(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        if self.label_budget == 0 or self.dry:  # spent (or a dry run): the oracle is not asked
            return torch.zeros(batch, dtype=torch.bool, device=device)
        if self.beta is not None or self.alpha == 0.0:
            queried = torch.ones(batch, dtype=torch.bool, device=device)
        else:
            mmd = td.get(MMD, None)
            if mmd is None:
                raise KeyError(f"alpha={self.alpha} > 0 needs {MMD} from an MMDMixturePolicy placed before the transform")
            queried = mmd > self.alpha
        if self.label_budget is not None and self._labels_every_query:
            queried = _first(queried, self.label_budget)  # every answer is a label: ask for no more than allowed
        return queried

    @property
    def _labels_every_query(self) -> bool:
        return self.beta is not None or self.labels == "queried"

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        learner = tensordict.get(self.action_key)
        batch = obs.shape[:-1]
        device = obs.device
        queried = self._query_mask(tensordict, batch, device)
        oracle_action = torch.full_like(learner, float("nan"))
        flat_q = queried.reshape(-1)
        rows = flat_q.nonzero().squeeze(-1)
        if rows.numel():
            if isinstance(self.oracle, TensorDictModuleBase):
                # a module oracle sees the queried rows whole, so it can read privileged keys (true poses)
                sub = tensordict.reshape(-1)[rows].exclude(self.action_key, ("mmdil",))
                a_star = self.oracle(sub).get(self.action_key)
            else:
                a_star = self.oracle(obs.reshape(-1, obs.shape[-1])[rows])
            a_star = check_oracle_answer(self.oracle, a_star, (rows.numel(), learner.shape[-1]), learner.dtype)
            oracle_action.view(-1, learner.shape[-1])[rows] = a_star.to(device)
        if self.beta is None:
            if self.dry:
                wrong = torch.zeros(batch, dtype=torch.bool, device=device)
            elif self.mistake is None:
                err = torch.linalg.vector_norm(oracle_action - learner, ord=self.norm, dim=-1)
                wrong = err > self.gamma  # NaN (not queried) compares False
            else:
                wrong = torch.as_tensor(self.mistake(tensordict, oracle_action, learner), device=device)
                if wrong.shape != batch:
                    raise ValueError(f"mistake must return a mask of shape {tuple(batch)}, got {tuple(wrong.shape)}")
                wrong = wrong.bool()
            intervened = queried & wrong
            labelled = queried if self.labels == "queried" else intervened
        else:
            coin = torch.rand(batch, generator=self.generator, device="cpu" if self.generator is None else self.generator.device)
            intervened = queried & (coin.to(device) < self.beta)
            labelled = queried
        if self.label_budget is not None:
            kept = _first(labelled, self.label_budget)
            intervened = intervened & (kept | ~labelled)  # a take-over past the budget is not executed either
            labelled = kept
            self.label_budget -= int(labelled.sum())
        if self.label_sink is not None and not self.dry and labelled.any():  # on disk before the step goes on
            flat = labelled.reshape(-1)
            self.label_sink(obs.reshape(-1, obs.shape[-1])[flat], oracle_action.reshape(-1, learner.shape[-1])[flat])
        executed = torch.where(intervened.unsqueeze(-1), oracle_action, learner)
        tensordict.set(LEARNER_ACTION, learner.clone())
        tensordict.set(self.action_key, executed)
        tensordict.set(ORACLE_ACTION, oracle_action)
        tensordict.set(QUERIED, queried)
        tensordict.set(INTERVENED, intervened)
        tensordict.set(LABELLED, labelled)
        if tensordict.get(EXPERT, None) is None:
            tensordict.set(EXPERT, torch.zeros(batch, dtype=torch.long, device=device))
        if tensordict.get(MMD, None) is None:
            tensordict.set(MMD, torch.full(batch, float("nan"), device=device))
        return tensordict

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:  # appended to an env: not its place
        raise RuntimeError("OracleIntervention belongs in the policy chain: TensorDictSequential(policy, OracleIntervention(...))")

    @property
    def mistake_name(self) -> str | None:
        """The mistake rule's name (None for the norm rule), for reprs and checkpoint fingerprints."""
        return None if self.mistake is None else getattr(self.mistake, "__name__", type(self.mistake).__name__)

    def __repr__(self) -> str:
        mode = f"beta={self.beta}" if self.beta is not None else f"alpha={self.alpha}, gamma={self.gamma}, norm={self.norm}, labels={self.labels!r}"
        if self.mistake is not None:
            mode = f"alpha={self.alpha}, mistake={self.mistake_name}"
        return f"{type(self).__name__}({mode})"


class OracleError(ValueError):
    """The oracle's answer broke its contract (shape, finiteness, dtype)."""


def check_oracle_answer(oracle, answer, shape: tuple, dtype: torch.dtype) -> torch.Tensor:
    """The oracle's answer for ``shape[0]`` queried states as a tensor of exactly ``shape``: no broadcasting
    of a scalar, an unbatched ``[k]`` or a ``[n, 1]`` answer, finite, castable to ``dtype``; otherwise an
    :class:`OracleError` naming the oracle and what it returned."""
    name = getattr(oracle, "__name__", type(oracle).__name__)
    try:
        answer = torch.as_tensor(answer)
    except (TypeError, ValueError, RuntimeError) as e:
        raise OracleError(f"oracle {name} returned {type(answer).__name__}, not an array of actions: {e}") from e
    if tuple(answer.shape) != tuple(shape):
        raise OracleError(f"oracle {name} returned an action of shape {tuple(answer.shape)}; expected exactly "
                          f"{tuple(shape)} (one row per queried state, no broadcasting)")
    if answer.dtype == torch.bool or answer.is_complex():
        raise OracleError(f"oracle {name} returned {answer.dtype} actions, expected numbers castable to {dtype}")
    if answer.is_floating_point() and not torch.isfinite(answer).all():
        bad = (~torch.isfinite(answer)).reshape(-1, shape[-1]).any(-1).nonzero().squeeze(-1)[:5].tolist()
        raise OracleError(f"oracle {name} returned non-finite actions (NaN or inf), rows {bad}")
    return answer.to(dtype)


def _first(mask: torch.Tensor, n: int) -> torch.Tensor:
    """``mask`` with only its first ``n`` True entries (in flattened order) kept."""
    flat = mask.reshape(-1)
    return (flat & (flat.cumsum(0) <= n)).reshape(mask.shape)


def _check_nonneg(name: str, value) -> None:
    if not (is_real(value) and (math.isfinite(value) or value == math.inf) and value >= 0):
        raise ValueError(f"{name} must be a number >= 0, got {value!r}")
