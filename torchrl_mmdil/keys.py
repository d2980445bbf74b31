"""Every ``("mmdil", ...)`` key a policy chain writes, what it holds (its spec), and the one helper that writes
them.

=================================  =======================  ================================================
key                                holds                    written by
=================================  =======================  ================================================
``("mmdil", "learner_action")``    the learner's proposal   ``MMDMixturePolicy``, the gates
``("mmdil", "oracle_action")``     a*, NaN where not asked  the gates, ``OracleDriver`` (= the action)
``("mmdil", "queried")``           bool, the oracle asked   the gates
``("mmdil", "intervened")``        bool, a* was executed    the gates
``("mmdil", "labelled")``          bool, (s, a*) is data    the gates
``("mmdil", "alpha")``             float32, the threshold   the gates
``("mmdil", "expert")``            int64, the routed k*     ``MMDMixturePolicy`` (0 from a gate without one)
``("mmdil", "mmd")``               float32, min_k MMD       ``MMDMixturePolicy`` (NaN from a gate without one)
``("mmdil", "novelty")``           float32, a novelty       ``NoveltyGate``
``("mmdil", "risk")``              float32, P(failure)      ``NoveltyGate`` with a ``risk``
``("mmdil", "iteration")``         int64, the pair's D_i    the loop, in the data a learner is handed (0: D_0)
=================================  =======================  ================================================

The two actions have the env's action spec; the others are one value per step (no feature dimension).
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from torchrl.data import TensorSpec, Unbounded

__all__ = [
    "ALPHA",
    "EXPERT",
    "INTERVENED",
    "ITERATION",
    "LABELLED",
    "LEARNER_ACTION",
    "MMD",
    "NOVELTY",
    "ORACLE_ACTION",
    "QUERIED",
    "RISK",
    "key_spec",
    "update_entries",
]

LEARNER_ACTION = ("mmdil", "learner_action")
ORACLE_ACTION = ("mmdil", "oracle_action")
QUERIED = ("mmdil", "queried")
INTERVENED = ("mmdil", "intervened")
LABELLED = ("mmdil", "labelled")
ALPHA = ("mmdil", "alpha")
EXPERT = ("mmdil", "expert")
MMD = ("mmdil", "mmd")
NOVELTY = ("mmdil", "novelty")
RISK = ("mmdil", "risk")
ITERATION = ("mmdil", "iteration")

#: the dtype of each one-value-per-step key; the actions (``_LIKE_ACTION``) take the env's action spec
_PER_STEP = {
    QUERIED: torch.bool,
    INTERVENED: torch.bool,
    LABELLED: torch.bool,
    ALPHA: torch.float32,
    EXPERT: torch.int64,
    MMD: torch.float32,
    NOVELTY: torch.float32,
    RISK: torch.float32,
}
_LIKE_ACTION = (LEARNER_ACTION, ORACLE_ACTION)


def key_spec(key: NestedKey, action_spec: TensorSpec, batch_size: torch.Size) -> TensorSpec | None:
    """The spec of an ``("mmdil", ...)`` key for an env with ``batch_size`` whose action has ``action_spec``
    (the actions: ``action_spec`` itself, unbounded); None for a key not in the table."""
    key = unravel_key(key)
    if key in _LIKE_ACTION:
        return Unbounded(shape=action_spec.shape, dtype=action_spec.dtype, device=action_spec.device)
    if key in _PER_STEP:
        return Unbounded(shape=batch_size, dtype=_PER_STEP[key], device=action_spec.device)
    return None


def update_entries(tensordict: TensorDictBase, entries: dict) -> None:
    """Writes ``{name: tensor}`` as the ``("mmdil", name)`` entries in one update of that sub-TensorDict (made
    here when absent): a nested ``set`` per entry costs more than a policy step's arithmetic."""
    sub = tensordict.get(LEARNER_ACTION[0], None)
    if sub is None:
        tensordict.set(LEARNER_ACTION[0], entries)
    else:
        sub.update(entries)
