"""What one iteration cost and produced (``IterationRecord``), counted from its collected batch: queries,
take-overs, labels, context switches, safety events; and the check of a checkpoint's records against its data."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .._checks import is_integer
from ..intervention import OracleIntervention
from ..keys import INTERVENED, LABELLED, ORACLE_ACTION, QUERIED

__all__ = [
    "IterationRecord",
    "check_records",
    "context_switches",
    "counts",
    "labelled_pairs",
    "no_events",
    "record_of",
    "safety_events",
]


@dataclass
class IterationRecord:
    """What one iteration cost and produced. Iteration 0 is the initial oracle demonstration."""

    iteration: int
    queries: int  # calls to the oracle (one per queried state)
    labels: int  # (s, a*) pairs added to the data
    interventions: int  # steps where the oracle's action was executed
    steps: int  # environment steps taken
    cumulative_labels: int
    num_experts: int
    policy: TensorDictModuleBase = field(repr=False)  # the policy after this iteration
    rollout: TensorDictBase | None = field(default=None, repr=False)  # the collected batch (None when resumed)
    partial: bool = False  # an interrupted iteration whose labels were kept (train(keep_partial=True))
    num_partitions: int = field(default=0, repr=False)  # datasets stored after this iteration
    # the oracle's burden beyond the counts above, and the training safety events (see ``burden()``)
    context_switches: int = 0  # robot -> oracle hand-overs: taken-over steps whose previous step was not
    alpha: float | None = None  # the query threshold in effect at the iteration's end (None: no threshold, or D_0
    # under a query rate: the oracle drove, no threshold estimated yet)
    safety: dict = field(default_factory=dict)  # {info key: {"learner": n, "oracle": m}} events by who drove
    cumulative_queries: int = 0
    cumulative_interventions: int = 0
    cumulative_context_switches: int = 0
    fit_s: float = 0.0  # seconds spent fitting in this iteration (learner, and a gate's novelty); 0 when resumed

    COUNTS = ("iteration", "queries", "labels", "interventions", "steps")
    BURDEN = ("context_switches", "cumulative_queries", "cumulative_interventions", "cumulative_context_switches")

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in (*self.COUNTS, "cumulative_labels", "num_experts")}

    def burden(self) -> dict:
        """The oracle's burden and the training safety events: queries, take-over steps (interventions),
        context switches and labels with their cumulative sums, the realised query rate, the threshold in
        effect, and ``<key>_learner`` / ``<key>_oracle`` for every safety key (who was driving)."""
        out = {
            "queries": self.queries,
            "interventions": self.interventions,
            "labels": self.labels,
            **{k: getattr(self, k) for k in self.BURDEN},
            "cumulative_labels": self.cumulative_labels,
            "query_rate": self.queries / self.steps if self.steps else None,
            "alpha": self.alpha,
        }
        for key, by in self.safety.items():
            out[f"{key}_learner"], out[f"{key}_oracle"] = by["learner"], by["oracle"]
        return out

    def follows(self, last: "IterationRecord") -> "IterationRecord":
        """This record with its cumulative counts continued from ``last``'s."""
        self.cumulative_queries = last.cumulative_queries + self.queries
        self.cumulative_interventions = last.cumulative_interventions + self.interventions
        self.cumulative_context_switches = last.cumulative_context_switches + self.context_switches
        return self


def record_of(i: int, update, gate, **fields) -> IterationRecord:
    """Iteration i's record with ``fields`` (its counts) and a loop's ``update`` and ``gate`` as they are now: the
    experts, the policy (a snapshot), the data's partitions, the query threshold in effect (None where no threshold
    gate runs: DAgger, BC) and the fitting time since the last record."""
    # D_0 under a query rate: no threshold estimated yet (its level starts at -inf): none, the oracle drove
    estimating = i == 0 and isinstance(gate, OracleIntervention) and gate.threshold is not None
    return IterationRecord(
        iteration=i,
        **fields,
        num_experts=update.num_experts,
        policy=update.snapshot(),
        num_partitions=len(update.buffer),
        alpha=gate.current_alpha() if isinstance(gate, OracleIntervention) and not estimating else None,
        fit_s=update.take_fit_seconds(),
    )


def no_events(keys) -> dict:
    """The safety counts of a record without a batch (D_0, an interrupted iteration's labels)."""
    return {k: {"learner": 0, "oracle": 0} for k in keys}


def labelled_pairs(batch: TensorDictBase, observation_key: NestedKey, action_key: NestedKey) -> TensorDict:
    """The (s, a*) pairs of a collected batch that the intervention marked as labels."""
    flat = batch.reshape(-1)
    mask = flat.get(LABELLED)
    return TensorDict(
        {observation_key: flat.get(observation_key)[mask], action_key: flat.get(ORACLE_ACTION)[mask]},
        batch_size=[int(mask.sum())],
    )


def counts(batch: TensorDictBase) -> dict:
    return {
        "queries": int(batch.get(QUERIED).sum()),
        "labels": int(batch.get(LABELLED).sum()),
        "interventions": int(batch.get(INTERVENED).sum()),
        "steps": batch.batch_size.numel(),
    }


def _step_done(batch: TensorDictBase) -> torch.Tensor:
    """``[*B, T]``: the step ended its episode (False where the batch has no done flag)."""
    done = batch.get(("next", "done"), None)
    if done is None:
        return torch.zeros(batch.batch_size, dtype=torch.bool)
    return done.reshape(batch.batch_size).bool()


def context_switches(batch: TensorDictBase) -> int:
    """Robot -> oracle hand-overs in a collected batch ``[*B, T]`` (time last): taken-over steps whose
    previous step in the same episode was not taken over (an episode's first step counts when taken over)."""
    if INTERVENED not in batch.keys(True):
        return 0
    iv = batch.get(INTERVENED).bool()
    if iv.ndim == 0 or iv.numel() == 0:
        return int(iv.sum())
    before = torch.zeros_like(iv)
    before[..., 1:] = iv[..., :-1] & ~_step_done(batch)[..., :-1]  # the previous step, if it was this episode's
    return int((iv & ~before).sum())


def safety_events(batch: TensorDictBase, keys) -> dict:
    """``{key: {"learner": n, "oracle": m}}``: the steps of ``batch`` whose ``("next", key)`` flag is set,
    split by who was driving (the oracle where the step was taken over, or where no gate ran: an oracle
    drive). A key the batch does not have counts 0."""
    if not keys:
        return {}
    oracle = (
        batch.get(INTERVENED).bool()
        if INTERVENED in batch.keys(True)
        else torch.ones(batch.batch_size, dtype=torch.bool)
    )
    out = {}
    for key in keys:
        flag = batch.get(("next", key), None)
        if flag is None:
            out[key] = {"learner": 0, "oracle": 0}
            continue
        flag = flag.reshape(batch.batch_size).bool()
        out[key] = {"learner": int((flag & ~oracle).sum()), "oracle": int((flag & oracle).sum())}
    return out


def check_records(metas, buffer) -> None:
    """A checkpoint's records agree with its data: iterations 0..n in order, non-negative integer counts whose
    labels sum to the cumulative ones, and the last cumulative count is the number of stored pairs."""
    if not (isinstance(metas, list) and metas):
        raise ValueError("no records")
    total = 0
    for j, m in enumerate(metas):
        counts = [m[k] for k in (*IterationRecord.COUNTS, "cumulative_labels", "num_experts")]
        if not all(is_integer(c) and c >= 0 for c in counts) or m["iteration"] != j:
            raise ValueError(f"record {j} is not iteration {j} with counts >= 0: {m!r}")
        total += m["labels"]
        if m["cumulative_labels"] != total:
            raise ValueError(
                f"record {j}'s cumulative_labels {m['cumulative_labels']} is not the sum of the labels, {total}"
            )
    if total != sum(buffer.sizes):
        raise ValueError(f"the records count {total} labels, the data hold {sum(buffer.sizes)} pairs")
