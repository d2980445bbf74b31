"""Robot-gated peers of MMD-IL's gate: other novelty scores, in the same gate API.

A robot-gated gate asks the oracle where a state looks unlike the data; MMD-IL's test is the familiarity
``min_k MMD(s, D_k)``. The peers here score novelty their own way, write the score under
``("mmdil", "novelty")`` and then apply the same threshold (a fixed ``alpha`` or ``query_rate=r``), the same
take-over rule (``gamma`` or ``mistake=``) and the same label rule as :class:`OracleIntervention`:

- :class:`MMDNovelty`: MMD-IL's own familiarity, for a loop without the mixture (one learner on all labels).
- :class:`EnsembleNovelty`: the disagreement of an ensemble of learners fit on bootstrap resamples of the
  data (EnsembleDAgger, Menda et al. 2019; the novelty half of ThriftyDAgger, Hoque et al. 2021): the
  variance of their actions, averaged over the action's dimensions.
- :class:`MemberDisagreement`: the same variance, of the members of the policy an
  :class:`~torchrl_mmdil.learners.EnsembleLearner` fitted (ThriftyDAgger's design: one training serves the policy
  and the gate; ``RobotGatedDAgger(novelty="ensemble")`` uses it when its learner is an ``EnsembleLearner``).
- :class:`KNNNovelty`: the distance from the state to its k-th nearest labelled state (standardised by the
  data's mean and std); :meth:`KNNNovelty.conformal_threshold` gives the split-conformal (1 - r) quantile of
  held-out distances, a threshold calibrated on the data instead of tracked online.

Each has ``fit(observations, actions)`` (the loop calls it whenever the data grow) and ``score(states [N, d])
-> [N]``. :class:`NoveltyGate` puts one in front of the gate's rule.
"""

from __future__ import annotations

import copy
import math
from typing import Callable

import torch
from tensordict import NestedKey, TensorDictBase

from ._checks import check_int, is_integer, is_real
from .intervention import OracleIntervention
from .keys import NOVELTY, RISK
from .mmd import MMDIndex
from .modules import identity, tensor_function
from .threshold import QueryRateThreshold

__all__ = [
    "MMDNovelty",
    "EnsembleNovelty",
    "MemberDisagreement",
    "KNNNovelty",
    "NoveltyGate",
    "NOVELTIES",
    "make_novelty",
]


def _states(x) -> torch.Tensor:
    x = torch.as_tensor(x)
    return x.reshape(-1, x.shape[-1]).float()


class MMDNovelty:
    """``min_k MMD(s, D_k)`` over the partitions of ``index`` (kept up to date by its buffer): MMD-IL's
    familiarity without the mixture."""

    def __init__(self, index: MMDIndex) -> None:
        if not isinstance(index, MMDIndex):
            raise ValueError(f"index must be an MMDIndex, got {index!r}")
        self.index = index

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:  # the buffer fills the index
        return None

    def score(self, states: torch.Tensor) -> torch.Tensor:
        x = _states(states)
        if self.index.num_partitions == 0:
            return torch.full(x.shape[:1], float("nan"))
        return self.index.index(x).min(-1).values

    def config(self) -> dict:
        """What a checkpoint's fingerprint holds of it (the index's own configuration is fingerprinted with it)."""
        return {"type": type(self).__name__}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class EnsembleNovelty:
    """The variance of ``members`` learners' actions, each learner fit on a bootstrap resample of the data.

    Args:
        learner: has ``fit(observations, actions) -> module`` (each member is fit with a copy of it).
        members: the ensemble's size (>= 2).
        seed: seeds the bootstrap resamples: a fit on n pairs draws them from ``seed + n`` (the same data and
            seed give the same members, in a resumed run too).
        batched: with a ``LossLearner`` (an ``MLPLearner``, any TorchRL actor and loss), fit the members in one pass
            (``EnsembleLearner(learner, members, seed=seed)``: member k initialised with ``seed + k``); False, or
            any other learner: one copy of the learner per member, fit one after the other (each with the
            learner's own seed).
    """

    def __init__(self, learner, members: int = 5, seed: int = 0, batched: bool = True) -> None:
        if not hasattr(learner, "fit"):
            raise ValueError(f"learner must have a fit(observations, actions) method, got {learner!r}")
        if not (is_integer(members) and members >= 2):
            raise ValueError(f"members must be an int >= 2, got {members!r}")
        if not is_integer(seed):
            raise ValueError(f"seed must be an int, got {seed!r}")
        if not isinstance(batched, bool):
            raise ValueError(f"batched must be a bool, got {batched!r}")
        self.learner, self.members, self.seed = learner, int(members), int(seed)
        from .learners import LossLearner

        self.batched = batched and isinstance(learner, LossLearner)
        self.modules: list[Callable] = []

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        obs, act = (
            _states(observations),
            torch.as_tensor(actions).reshape(-1, torch.as_tensor(actions).shape[-1]).float(),
        )
        n = obs.shape[0]
        if self.batched:  # the members in one pass; rows drawn from seed + n as below
            from .learners import EnsembleLearner

            self.modules = [EnsembleLearner(self.learner, self.members, seed=self.seed).fit(obs, act)]
            return
        gen = torch.Generator().manual_seed(self.seed + n)
        self.modules = []
        for _ in range(self.members):
            rows = torch.randint(n, (n,), generator=gen)
            member = copy.deepcopy(self.learner).fit(obs[rows], act[rows])
            key = getattr(self.learner, "observation_key", "observation"), getattr(self.learner, "action_key", "action")
            self.modules.append(tensor_function(member, *key))

    def score(self, states: torch.Tensor) -> torch.Tensor:
        x = _states(states).cpu()  # the members were fit on the host (sklearn trees; MLPs on the data's device)
        if not self.modules:
            return torch.full(x.shape[:1], float("nan"))
        with torch.no_grad():
            if self.batched:
                from .learners import member_actions

                return disagreement(member_actions(self.modules[0], x).float())
            actions = torch.stack([torch.as_tensor(m(x)).reshape(x.shape[0], -1).float() for m in self.modules])
        return disagreement(actions)

    def config(self) -> dict:
        return {
            "type": type(self).__name__,
            "members": self.members,
            "seed": self.seed,
            "batched": self.batched,
            "learner": identity(self.learner),
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}(members={self.members}, learner={type(self.learner).__name__})"


def disagreement(actions: torch.Tensor) -> torch.Tensor:
    """``[K, N, k]`` members' actions -> ``[N]``: their variance, averaged over the action's dimensions."""
    return actions.var(0, correction=0).mean(-1)


class MemberDisagreement:
    """The variance of the members' actions of the policy an ``EnsembleLearner`` fitted (:meth:`attach`), averaged
    over the action's dimensions: :class:`EnsembleNovelty`'s score without a second training. ``fit`` does
    nothing; the loop attaches each new policy."""

    def __init__(self) -> None:
        self.policy = None

    def attach(self, policy) -> None:
        """Score with ``policy``'s members from now on (a module ``EnsembleLearner.fit`` returned)."""
        inner = getattr(policy, "module", policy)
        if not callable(getattr(inner, "members", None)):
            raise ValueError(f"policy must be a module an EnsembleLearner fitted, got {type(inner).__name__}")
        self.policy = policy

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        return None

    def score(self, states: torch.Tensor) -> torch.Tensor:
        from .learners import member_actions

        x = _states(states)
        if self.policy is None:
            return torch.full(x.shape[:1], float("nan"))
        with torch.no_grad():
            return disagreement(member_actions(self.policy, x).float())

    def config(self) -> dict:
        return {"type": type(self).__name__}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class KNNNovelty:
    """The Euclidean distance from a state to its ``k``-th nearest labelled state, in units of the data's
    per-feature std (features of zero spread are left unscaled).

    Args:
        k: which neighbour (1 = the nearest).
        calibration_fraction: the share of the data held out by :meth:`conformal_threshold`.
        seed: seeds that split.
    """

    def __init__(self, k: int = 5, calibration_fraction: float = 0.2, seed: int = 0) -> None:
        if not (is_integer(k) and k >= 1):
            raise ValueError(f"k must be an int >= 1, got {k!r}")
        if not (is_real(calibration_fraction) and 0 < calibration_fraction < 1):
            raise ValueError(f"calibration_fraction must be in (0, 1), got {calibration_fraction!r}")
        seed = check_int("seed", seed)  # 1.5 was truncated, 'x' a raw int() error
        self.k, self.calibration_fraction, self.seed = int(k), float(calibration_fraction), seed
        self.data = torch.zeros(0, 0)
        self.mean = self.std = None

    def fit(self, observations, actions=None) -> None:
        x = _states(observations).double()
        self.mean = x.mean(0)
        std = x.std(0, correction=0)
        self.std = torch.where(std > 0, std, torch.ones_like(std))
        self.data = (x - self.mean) / self.std

    def _kth(self, q: torch.Tensor, data: torch.Tensor) -> torch.Tensor:
        k = min(self.k, data.shape[0])
        d = torch.cdist(q, data)  # [N, n], float64
        return d.topk(k, dim=-1, largest=False).values[:, -1]

    def score(self, states: torch.Tensor) -> torch.Tensor:
        x = _states(states).cpu()  # the labelled states are kept on the host
        if self.data.shape[0] == 0:
            return torch.full(x.shape[:1], float("nan"))
        return self._kth((x.double() - self.mean) / self.std, self.data).float()

    def conformal_threshold(self, rate: float) -> float:
        """Split conformal: hold out ``calibration_fraction`` of the data, score it against the rest, and return
        the ``ceil((m + 1)(1 - rate))``-th smallest of its ``m`` distances: a new state drawn like the data
        exceeds it with probability at most ``rate``. With too few held out for that (``ceil(...) > m``) there is
        no such threshold: ``-inf``, every state is asked until the data are enough."""
        n = self.data.shape[0]
        m = int(math.floor(self.calibration_fraction * n))
        if m < 1 or n - m < 1:
            return -math.inf
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(self.seed))
        held, rest = self.data[perm[:m]], self.data[perm[m:]]
        dist = self._kth(held, rest).sort().values
        j = math.ceil((m + 1) * (1 - rate))
        return -math.inf if j > m else float(dist[j - 1])

    def config(self) -> dict:
        return {
            "type": type(self).__name__,
            "k": self.k,
            "calibration_fraction": self.calibration_fraction,
            "seed": self.seed,
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}(k={self.k})"


def _ensemble(learner, index: MMDIndex, seed: int):
    """An ``EnsembleLearner``'s own members (one training serves the policy and the gate), else 5 bootstrap copies
    of the learner fit beside it."""
    from .learners import EnsembleLearner  # (learners is the heavier module; a gate without it needs none of it)

    return MemberDisagreement() if isinstance(learner, EnsembleLearner) else EnsembleNovelty(learner, seed=seed)


#: the novelties a gate can be given by name (``RobotGatedDAgger(novelty=...)``, the recipes' ``gated_*`` methods):
#: name -> ``factory(learner, index, seed)``, the gate's learner, the ``MMDIndex`` its buffer fills and its seed
NOVELTIES: dict[str, Callable] = {
    "mmd": lambda learner, index, seed: MMDNovelty(index),
    "ensemble": _ensemble,
    "knn": lambda learner, index, seed: KNNNovelty(seed=seed),
}


def make_novelty(name: str, learner, index: MMDIndex, seed: int = 0):
    """The novelty ``name`` (one of ``NOVELTIES``) for a gate in front of ``learner``."""
    if name not in NOVELTIES:
        raise ValueError(f"novelty must be one of {tuple(NOVELTIES)} or a novelty object, got {name!r}")
    return NOVELTIES[name](learner, index, seed)


class NoveltyGate(OracleIntervention):
    """A robot-gated gate with its own novelty score: writes ``novelty.score(observation)`` under
    ``("mmdil", "novelty")`` and then decides as :class:`OracleIntervention` with that score (a fixed
    ``alpha`` or ``query_rate``; the same ``gamma`` / ``mistake`` take-over rule and label rule).

    ``calibration="online"`` (default) tracks the threshold for ``query_rate`` from the scores seen
    (:class:`~torchrl_mmdil.threshold.QueryRateThreshold`); ``"conformal"`` uses the novelty's own
    ``conformal_threshold(query_rate)`` (:class:`KNNNovelty`), re-computed at every :meth:`fit`.
    ``always_ask_novel`` and ``hold``: as :class:`OracleIntervention`'s.

    ``risk`` (ThriftyDAgger's second signal, e.g. :class:`~torchrl_mmdil.risk.FailureRisk`; with ``query_rate``):
    an object with ``fit``, ``observe(batch)`` and ``score(states) -> [N]`` in [0, 1]; its score is written under
    ``("mmdil", "risk")`` and a state is also asked where it exceeds a second threshold, tracked for
    ``risk_rate`` (at most ``query_rate``) with floor 0 (a state of no estimated risk is never asked for it).
    The steps asked for their risk count against ``query_rate`` too: the novelty's threshold hands out what
    is left, so the gate still asks at about ``query_rate`` in all, of which up to ``risk_rate`` for risk.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> novelty = KNNNovelty(k=1); novelty.fit(torch.zeros(4, 2))
        >>> gate = NoveltyGate(lambda obs: torch.ones(obs.shape[0], 1), novelty, alpha=0.5, gamma=0.1)
        >>> td = gate(TensorDict(observation=torch.tensor([[0.0, 0.0], [3.0, 0.0]]), action=torch.zeros(2, 1),
        ...                      batch_size=[2]))
        >>> td["mmdil", "novelty"].tolist(), td["mmdil", "queried"].tolist(), td["action"].squeeze(-1).tolist()
        ([0.0, 3.0], [False, True], [0.0, 1.0])
    """

    def __init__(
        self,
        oracle: Callable,
        novelty,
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
        calibration: str = "online",
        window: int = 2000,
        step_size: float = 0.05,
        always_ask_novel: bool = True,
        hold: int | None = None,
        risk=None,
        risk_rate: float | None = None,
    ) -> None:
        if not (hasattr(novelty, "score") and hasattr(novelty, "fit")):
            raise ValueError(f"novelty must have fit(observations, actions) and score(states) methods, got {novelty!r}")
        if calibration not in ("online", "conformal"):
            raise ValueError(f"calibration must be 'online' or 'conformal', got {calibration!r}")
        if calibration == "conformal" and (query_rate is None or not hasattr(novelty, "conformal_threshold")):
            raise ValueError(
                "calibration='conformal' needs query_rate and a novelty with conformal_threshold "
                f"(KNNNovelty), got query_rate={query_rate!r}, novelty={novelty!r}"
            )
        if alpha is None and query_rate is None:
            raise ValueError("a NoveltyGate needs alpha (a fixed threshold on its novelty) or query_rate")
        if calibration == "conformal" and always_ask_novel is not True:
            raise ValueError(
                "always_ask_novel is an option of the online threshold; calibration='conformal' uses the "
                f"novelty's own threshold (got always_ask_novel={always_ask_novel!r})"
            )
        super().__init__(
            oracle,
            alpha=alpha,
            gamma=gamma,
            norm=norm,
            observation_key=observation_key,
            action_key=action_key,
            mistake=mistake,
            labels=labels,
            label_budget=label_budget,
            query_rate=query_rate,
            score_key=NOVELTY,
            window=window,
            step_size=step_size,
            always_ask_novel=always_ask_novel,
            hold=hold,
        )
        self.in_keys = [k for k in self.in_keys if k != NOVELTY]  # it computes its score itself
        self.out_keys = [*self.out_keys, NOVELTY]
        self.novelty, self.calibration = novelty, calibration
        self.conformal_alpha = math.inf  # calibration="conformal": the threshold of the last fit
        self.risk, self.risk_threshold = risk, None
        if risk is not None:
            if not all(hasattr(risk, m) for m in ("fit", "observe", "score")):
                raise ValueError(f"risk must have fit, observe(batch) and score(states) methods, got {risk!r}")
            if query_rate is None or calibration != "online":
                raise ValueError("risk needs query_rate (its steps count against it) and calibration='online'")
            if not (is_real(risk_rate) and 0 < risk_rate <= query_rate):
                raise ValueError(f"risk_rate must be a number in (0, query_rate={query_rate}], got {risk_rate!r}")
            self.risk_threshold = QueryRateThreshold(
                risk_rate, window, step_size, always_ask_novel=always_ask_novel, floor=0.0
            )
            self.out_keys = [*self.out_keys, RISK]
        elif risk_rate is not None:
            raise ValueError(f"risk_rate is the rate of a risk= estimate; got risk_rate={risk_rate!r} without one")
        self._risk_asked = None

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> None:
        """Refit the novelty on the data so far (and, for ``calibration="conformal"``, its threshold); the risk is
        refit by :meth:`observe_batch`."""
        self.novelty.fit(observations, actions)
        if self.calibration == "conformal":
            self.conformal_alpha = self.novelty.conformal_threshold(self.query_rate)

    def check(self, loop) -> None:
        """:class:`OracleIntervention`'s check, and what the novelty and the risk need of the loop: an
        :class:`MMDNovelty` reads the index the update's buffer fills, :class:`MemberDisagreement` an
        ``EnsembleLearner``'s members; the risk runs in this process on the loop's states and the env's flags."""
        from ._checks import check_flag_keys
        from .learners import EnsembleLearner

        super().check(loop)
        if isinstance(self.novelty, MMDNovelty) and self.novelty.index is not loop.buffer.index:
            raise ValueError(
                "novelty: an MMDNovelty scores with the index the update's buffer fills; build the update with it, "
                "e.g. Aggregate(learner, index=novelty.index)"
            )
        if isinstance(self.novelty, MemberDisagreement) and not isinstance(loop.learner, EnsembleLearner):
            raise ValueError(
                "novelty: MemberDisagreement scores with the policy's own members and needs an EnsembleLearner as "
                f"the learner, got {type(loop.learner).__name__}; use novelty='ensemble' for bootstrap copies"
            )
        risk = self.risk
        if risk is not None and loop.workers > 1:  # each worker would decide on a copy nobody replays
            raise ValueError("risk: the risk threshold runs in this process; use workers=1 with a risk gate")
        if risk is not None and getattr(risk, "observation_key", loop.observation_key) != loop.observation_key:
            raise ValueError(
                f"risk reads the states under {risk.observation_key!r}, the loop's observation_key is "
                f"{loop.observation_key!r}: give FailureRisk(observation_key={loop.observation_key!r})"
            )
        if risk is not None:  # the flags it learns from: found now, not after D_0
            check_flag_keys("risk", getattr(risk, "keys", ()), loop.env)

    def learn(self, buffer, policy) -> None:
        """The data grew or was restored: :class:`MemberDisagreement` scores with ``policy``'s members; any other
        novelty is refit on ``buffer.all()`` (an :class:`MMDNovelty` reads ``buffer.index``, which the buffer fills)."""
        if isinstance(self.novelty, MemberDisagreement):  # the policy's members: nothing to fit
            self.novelty.attach(policy)
            return
        if isinstance(self.novelty, MMDNovelty):
            self.novelty.index = buffer.index  # (a resume's buffer: its index; else the same one, see check)
        data = buffer.all()
        self.fit(data[self.observation_key], data[self.action_key])

    def fingerprint(self) -> dict:
        novelty = self.novelty.config() if hasattr(self.novelty, "config") else identity(self.novelty)
        return {
            **super().fingerprint(),
            "query_rate": self.query_rate,
            "novelty": novelty,
            "calibration": self.calibration,
            **({} if self.risk is None else {"risk": self.risk.config(), "risk_rate": self.risk_threshold.rate}),
        }

    def step(self, window: TensorDictBase) -> None:
        super().step(window)
        if self.risk_threshold is not None:  # re-scored under the refit risk
            self.risk_threshold.refresh(self.risk.score(window.get(self.observation_key)))

    def get_extra_state(self) -> dict:
        state = super().get_extra_state()
        if self.risk is not None:  # the rollouts it learned from, and its threshold
            state["risk"], state["risk_threshold"] = self.risk.state_dict(), self.risk_threshold.state_dict()
        return state

    def set_extra_state(self, state: dict) -> None:
        super().set_extra_state(state)
        if self.risk is not None:
            self.risk.load_state_dict(state.get("risk", {}))  # (no step observed yet: an empty state)
            self.risk_threshold.load_state_dict(state["risk_threshold"], batch=self.rows_per_step)

    def observe_batch(self, batch: TensorDictBase) -> None:
        """A collected batch's steps join the risk's data and the risk is refit (no risk: nothing)."""
        if self.risk is not None:
            self.risk.observe(batch)
            self.risk.fit()

    def current_alpha(self) -> float:
        return self.conformal_alpha if self.calibration == "conformal" else super().current_alpha()

    def score(self, tensordict: TensorDictBase) -> torch.Tensor:
        obs = tensordict.get(self.observation_key)
        return self.novelty.score(obs).to(obs.device).reshape(obs.shape[:-1])

    def _queried(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        score = td.get(NOVELTY)
        if self.calibration == "conformal":
            return ~(score <= self.conformal_alpha)
        queried = super()._queried(td, batch, device)
        if self.risk_threshold is not None:  # the risky states too (a threshold of their own, floor 0)
            self._risk_asked = self.risk_threshold.decide(td.get(RISK)).to(queried.device)
            queried = queried | self._risk_asked
        return queried

    def _query_mask(self, td: TensorDictBase, batch: torch.Size, device) -> torch.Tensor:
        self._risk_asked = None
        queried = super()._query_mask(td, batch, device)  # the novelty's threshold counts every row asked
        if self.risk_threshold is not None and self.label_budget != 0 and self._risk_asked is not None:
            self.risk_threshold.observe(td.get(RISK), self._risk_asked & queried)
        return queried

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(NOVELTY, self.score(tensordict))
        if self.risk is not None:
            obs = tensordict.get(self.observation_key)
            tensordict.set(RISK, self.risk.score(obs).to(obs.device).reshape(obs.shape[:-1]))
        return super().forward(tensordict)

    def _threshold_repr(self) -> str:
        return (
            f"{self.novelty!r}, {super()._threshold_repr()}"
            + (", conformal" if self.calibration == "conformal" else "")
            + ("" if self.risk is None else f", risk={self.risk!r}, risk_rate={self.risk_threshold.rate}")
        )
