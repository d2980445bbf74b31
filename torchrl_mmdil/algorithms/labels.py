"""Where the oracle's answers go as they are given (:class:`LabelSink`: memory, and a checkpoint's pending files
at once) for an iteration's batch (:func:`collect_labels`) and for D_0 driven by the oracle
(:func:`drive_demonstration`), and what an iteration that fails says of them (:func:`labels_in_flight`)."""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Callable

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from ..collection import Backend, collect
from ..intervention import first_true
from ..keys import LABELLED
from ..oracle import OperatorStop, OracleError, demonstration_pairs, oracle_driver
from .records import labelled_pairs

if TYPE_CHECKING:  # annotations only
    from .checkpointing import LoopCheckpoint

__all__ = ["LabelSink", "collect_labels", "drive_demonstration", "label_pairs", "labels_in_flight"]


def label_pairs(given: list, observation_key: NestedKey, action_key: NestedKey) -> TensorDict:
    """``[(observations, actions), ...]`` as one TensorDict of pairs under the loop's keys."""
    obs = torch.cat([o for o, _ in given]) if given else torch.zeros(0)
    act = torch.cat([a for _, a in given]) if given else torch.zeros(0)
    return TensorDict({observation_key: obs, action_key: act}, batch_size=[obs.shape[0]])


class LabelSink:
    """A gate's ``label_sink``: every label as it is given is kept here (a copy) and, with ``writer`` (a
    checkpoint's ``pending_writer``), on disk before the step goes on."""

    def __init__(self, writer: Callable | None = None) -> None:
        self.given: list = []
        self.writer = writer

    def __call__(self, obs: torch.Tensor, act: torch.Tensor) -> None:
        self.given.append((obs.clone(), act.clone()))
        if self.writer is not None:
            self.writer(obs, act)

    def pairs(self, observation_key: NestedKey, action_key: NestedKey) -> TensorDict:
        """The labels given so far."""
        return label_pairs(self.given, observation_key, action_key)


def collect_labels(
    backend: Backend,
    policy,
    sink_holder,
    frames: int,
    seed: int,
    label_budget: int | None,
    label_sink: Callable | None,
    observation_key: NestedKey,
    action_key: NestedKey,
) -> TensorDictBase:
    """A batch of ``frames`` steps of ``policy`` from ``backend`` (env seed ``seed``), every label to ``label_sink``.

    A backend that runs the chain here streams: every label reaches the sink through the gate (``sink_holder``, the
    gate or an oracle driver) as it is given. Over workers each worker's gate holds a copy of the budget and no
    sink: the labels past ``label_budget`` (in batch order) are dropped here and the rest reach the sink when the
    batch is back, before anything else is done with it (a crash mid-iteration loses that iteration's labels)."""
    if backend.streams:
        sink_holder.label_sink = label_sink
        try:
            return backend.batch(policy, frames, seed)
        finally:
            sink_holder.label_sink = None
    sink_holder.label_sink = None
    batch = backend.batch(policy, frames, seed)
    gated = LABELLED in batch.keys(True)  # a gate ran (not the oracle driving: every step is a label)
    if gated and label_budget is not None:
        batch.set(LABELLED, first_true(batch.get(LABELLED), label_budget))
    if label_sink is not None:
        keys = (observation_key, action_key)
        pairs = labelled_pairs(batch, *keys) if gated else batch.reshape(-1).select(*keys)
        if pairs.shape[0]:
            label_sink(pairs[observation_key], pairs[action_key])
    return batch


def drive_demonstration(
    env: EnvBase,
    oracle: Callable,
    observation_key: NestedKey,
    action_key: NestedKey,
    seed: int,
    frames: int,
    ckpt: LoopCheckpoint | None,
    keep_partial: bool,
) -> tuple[TensorDictBase, bool, TensorDictBase | None, str]:
    """D_0 driven by the oracle for ``frames`` steps from env seed ``seed``, every answer streamed to
    ``pending/iteration_0000`` as it is given. Returns the pairs; whether they are partial (kept answers of an
    interrupted drive joined to a fresh one: record 0 says so); the batch the oracle drove (None if it did not
    finish), for the session log; and where the answers came from (``"driven"``, or ``"kept"``: all from an
    interrupted run's pending answers).

    Interrupted (Ctrl-C, a crash), the answers stay there: ``keep_partial=True`` keeps them and the oracle
    drives only the frames still missing (from a fresh reset, env seed ``seed_generator(seed)``). An
    ``OperatorStop`` ends the demonstration with the answers given so far."""
    from torchrl._utils import seed_generator

    kept = ckpt.pending(0) if ckpt is not None and keep_partial else None
    parts = [] if kept is None else [kept]
    left = frames - (0 if kept is None else kept.shape[0])
    if left <= 0:  # every answer had been given: the same D_0 as an uninterrupted drive
        return kept[:frames], False, None, "kept"
    sink = LabelSink(None if ckpt is None else ckpt.pending_writer(0, keep=kept is not None))
    rollout = None
    try:
        driver = oracle_driver(env, oracle, observation_key, action_key, label_sink=sink)
        rollout = collect(env, driver, left, seed if kept is None else seed_generator(seed))
        parts.append(demonstration_pairs(rollout, observation_key, action_key))
    except OperatorStop:
        if sink.given:
            parts.append(sink.pairs(observation_key, action_key))
        if not parts:
            raise ValueError("the operator stopped the demonstration before it had a single label") from None
    except BaseException as e:
        if ckpt is not None:
            e.add_note(
                f"the demonstration's labels so far are in {ckpt.pending_dir(0)}; train again with the same "
                "checkpoint_dir and keep_partial=True to keep them"
            )
        raise
    return (torch.cat(parts) if len(parts) > 1 else parts[0]), kept is not None, rollout, "driven"


@contextlib.contextmanager
def labels_in_flight(i: int, name: str, ckpt: LoopCheckpoint | None):
    """Around iteration i of loop ``name``: an ``OracleError`` is raised again naming the iteration, and any error
    (``KeyboardInterrupt`` too) says where the labels given so far are (``ckpt.pending_note``). An
    ``OperatorStop`` passes as it is: the loop keeps those labels."""
    try:
        yield
    except OperatorStop:
        raise
    except OracleError as e:
        err = OracleError(f"iteration {i} of {name}: {e}")
        if ckpt is not None:
            err.add_note(ckpt.pending_note(i))
        raise err from e
    except BaseException as e:
        if ckpt is not None:
            e.add_note(ckpt.pending_note(i))
        raise
