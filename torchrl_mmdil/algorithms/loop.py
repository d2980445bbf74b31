"""The one loop: ``InteractiveLoop(env, oracle, gate, update, ...)``. Per iteration i the policy runs with the
``gate`` after it (who is asked, who drives, which pairs are labels) for ``frames_per_iteration`` steps on the
``backend``; the labels go to the ``update`` (``updates``: how data is absorbed and the policy rebuilt). ``MMDIL``,
``HGDAgger``, ``DAgger``, ``RobotGatedDAgger`` and ``BC`` only choose a gate and an update."""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from .._checks import check_flag_keys, check_int
from ..collection import Backend, InProcess, PolicyChain
from ..distributed import RayWorkers
from ..intervention import OracleGate
from ..keys import LABELLED
from ..oracle import OperatorStop, oracle_driver, start_iteration
from .checkpointing import LoopCheckpoint, loop_fingerprint
from .inputs import (
    check_demonstrations,
    check_gate,
    check_monitor,
    check_train_arguments,
    choose_backend,
    env_from,
)
from .labels import LabelSink, collect_labels, drive_demonstration, labels_in_flight
from .records import IterationRecord, context_switches, counts, labelled_pairs, no_events, record_of, safety_events
from .updates import Update, check_update

__all__ = ["InteractiveLoop"]


class InteractiveLoop:
    """Train a policy from an oracle: D_0, then iterations of gated collection and updates.

    Args:
        env: a torchrl env (or a callable making one; a backend over workers builds one per worker from it).
        oracle: pi*, a TensorDictModule or a callable ``observation -> action``; it drives D_0.
        gate: the ``OracleGate`` run after the policy at every step, built with ``oracle`` and the loop's keys;
            ``None``: the oracle drives every step (behaviour cloning).
        update: the ``Update`` holding the data and the policy (``Aggregate``, ``Mixture``).
        frames_per_iteration: env steps per iteration. ``seed``: env seeds are ``seed + iteration``.
        workers / backend: where batches are collected (``inputs.choose_backend``). ``safety_keys``: the env's
            boolean flags counted per record by who drove. ``monitor``: a module run after the gate (a person's
            window).
    """

    name = "loop"

    def __init__(
        self,
        env: EnvBase | Callable[[], EnvBase],
        oracle: Callable,
        gate: OracleGate | None,
        update: Update,
        frames_per_iteration: int,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int = 0,
        progress: bool = True,
        *,
        workers: int | RayWorkers = 1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: Backend | None = None,
    ) -> None:
        self.frames_per_iteration = check_int("frames_per_iteration", frames_per_iteration, 1)
        self.seed = check_int("seed", seed)
        if oracle is None or not callable(oracle):
            raise ValueError(f"oracle must be a TensorDictModule or a callable, got {oracle!r}")
        self.oracle, self.gate, self.update = oracle, gate, update
        self.observation_key, self.action_key = observation_key, action_key
        check_gate(gate, self)
        check_update(update, observation_key, action_key)
        chosen = choose_backend(env, workers, backend)  # None: in this process (checked before the env is made)
        self.workers = 1 if chosen is None else int(chosen.workers)
        if self.workers > 1 and self.frames_per_iteration % self.workers:
            raise ValueError(
                f"frames_per_iteration ({frames_per_iteration}) must be a multiple of workers ({self.workers})"
            )
        self.make_env = None if isinstance(env, EnvBase) else env
        self.env = env_from(env)
        self._here = InProcess(self.env)
        #: where every iteration's batch comes from, chosen once (``torchrl_mmdil.collection.Backend``)
        self.backend: Backend = self._here if chosen is None else chosen
        self.progress = progress
        self.label_sink = None  # set for each iteration (labels.LabelSink): called with every label as it is given
        #: the session log's D_0: the batch the oracle drove; its answers' source ("driven", "kept" pending, "given")
        self.d0_rollout: TensorDictBase | None = None
        self.d0_source = "given"
        check_monitor(monitor, self)
        self.monitor = monitor
        self.safety_keys = tuple(check_flag_keys("safety_keys", safety_keys, self.env))  # a typo would count 0
        #: the last iteration's states (D_0's first): a query_rate threshold is re-estimated on them (``gate.step``)
        self.window_states: torch.Tensor | None = None
        if gate is not None:
            gate.check(self)  # what the gate needs of the env, the update and the backend

    intervention = property(lambda self: self.gate, doc="The gate (``gate``): its threshold, counts, novelty.")
    policy = property(lambda self: self.update.policy, doc="The policy now (``update.policy``).")
    buffer = property(lambda self: self.update.buffer, doc="The labelled data (``update.buffer``).")
    learner = property(lambda self: self.update.learner, doc="Train(D) (``update.learner``).")
    fit_seconds = property(lambda self: self.update.fit_seconds, doc="Fitting time since the last record.")
    #: whether learner-driven steps exist for a ``monitor`` to watch (not when the oracle drives them all)
    watches = property(lambda self: self.gate is not None)

    def fingerprint(self) -> dict:
        """The arguments a checkpoint must have been written with: the loop's, its gate's, its update's."""
        gate = {} if self.gate is None else self.gate.fingerprint()
        return {**loop_fingerprint(self), **gate, **self.update.fingerprint()}

    # ---------------------------------------------------------------- one iteration
    def _gate_learns(self, method: Callable, *args) -> None:
        """``gate.learn`` / ``gate.observe_batch``, its time counted as fitting time."""
        start = time.perf_counter()
        method(*args)
        self.update.fit_seconds += time.perf_counter() - start

    def _absorb(self, pairs: TensorDictBase) -> None:
        self.update.absorb(pairs)
        if pairs.shape[0] and self.gate is not None:
            self._gate_learns(self.gate.learn, self.buffer, self.policy)

    def _iterate(self, i: int, label_budget: int | None) -> tuple[TensorDictBase, dict]:
        """Iteration i (at most ``label_budget`` new labels): its batch, absorbed, and its counts."""
        if self.gate is None:  # the oracle drives every step: every (s, a*) is a label
            frames = self.frames_per_iteration if label_budget is None else min(self.frames_per_iteration, label_budget)
            if self.workers > 1 and frames >= self.workers:  # whole per-worker shares, never past the budget
                frames -= frames % self.workers
            oracle = oracle_driver(self.env, self.oracle, self.observation_key, self.action_key)
            batch = self._collect(PolicyChain(self.env, oracle), oracle, frames, i, None)
            self._absorb(batch.reshape(-1).select(self.observation_key, self.action_key))
            n = batch.batch_size.numel()
            return batch, {"queries": n, "labels": n, "interventions": n, "steps": n}
        gate = self.gate
        gate.new_batch(label_budget, iteration=i)  # this iteration's budget and counts, no episode held over
        if gate.threshold is not None and self.window_states is not None:  # query_rate: re-estimated on the window
            with torch.no_grad():
                window = TensorDict({self.observation_key: self.window_states}, batch_size=self.window_states.shape[:1])
                gate.step(self.policy(window))
        chain = PolicyChain(self.env, self.policy, gate, *([self.monitor] if self.monitor is not None else []))
        batch = self._collect(chain, gate, self.frames_per_iteration, i, label_budget)
        self._absorb(labelled_pairs(batch, self.observation_key, self.action_key))
        obs = batch.get(self.observation_key)
        self.window_states = obs.reshape(-1, obs.shape[-1]).clone()
        self._gate_learns(gate.observe_batch, batch)
        return batch, counts(batch)

    def _collect(self, policy, sink_holder, frames: int, i: int, label_budget: int | None) -> TensorDictBase:
        """One iteration's batch (env seed ``seed + i``), every label to ``self.label_sink`` (``labels.collect_labels``);
        a batch collected over workers reaches the gate (``account``: its copies decided it)."""
        backend = self.backend if frames % self.workers == 0 else self._here  # a last share smaller: here
        keys = (self.observation_key, self.action_key)
        batch = collect_labels(
            backend, policy, sink_holder, frames, self.seed + i, label_budget, self.label_sink, *keys
        )
        if not backend.streams and LABELLED in batch.keys(True):  # a gate ran (not the oracle driving)
            self.gate.account(batch)
        return batch

    # ---------------------------------------------------------------- records
    def _record(self, i: int, **fields) -> IterationRecord:
        return record_of(i, self.update, self.gate, **fields)

    def partial_record(self, i: int, last: IterationRecord, pairs: TensorDictBase, **gate_counts) -> IterationRecord:
        """Iteration i cut short (resumed, or stopped by the operator): its labelled pairs become its data. The
        gate's counts where it kept them (``queries``, ``interventions``, ``steps``: an operator stop here); else
        each label counts as one query and one take-over (a resumed iteration's batch was lost): a lower bound."""
        self._absorb(pairs)
        n = pairs.shape[0]
        c = {"queries": n, "interventions": n, "steps": 0, **gate_counts, "labels": n, "partial": True}
        c.update(cumulative_labels=last.cumulative_labels + n, safety=no_events(self.safety_keys))
        return self._record(i, **c).follows(last)

    def restore(self, buffer, state: dict, records: list[dict]) -> list:
        """A checkpoint's data and update state: the update's policies for ``records``; the gate learns again."""
        policies = self.update.restore(buffer, state, records)
        if self.gate is not None:
            self.gate.learn(self.buffer, self.policy)
        return policies

    # ---------------------------------------------------------------- the loop
    def train(
        self,
        iterations: int,
        demonstrations: TensorDictBase | None = None,
        demonstration_frames: int | None = None,
        label_budget: int | None = None,
        checkpoint_dir: str | None = None,
        keep_partial: bool = False,
        on_iteration: Callable[[IterationRecord], None] | None = None,
        record_steps: bool = False,
    ) -> list[IterationRecord]:
        """Run up to N iterations; returns one record per iteration run, record 0 being D_0 and pi_0.

        ``demonstrations``: D* as a TensorDict of (observation, action); if None, the oracle drives
        ``demonstration_frames`` (default ``frames_per_iteration``) steps with env seed ``seed``.
        ``label_budget``: labels (D_0 included) never exceed it; once it is spent the oracle is not asked
        any more and the loop ends after that iteration.
        ``checkpoint_dir``: commit data, records and states after every iteration (``torchrl_mmdil.checkpoint``);
        every label is written there the moment the oracle gives it. A fresh loop with the same arguments and
        ``checkpoint_dir`` resumes after the last commit (records restored, ``rollout`` None); arguments that
        differ raise ``ValueError``. An interrupted iteration is run again, or, with ``keep_partial=True``, its
        labels on disk become its data (``partial=True``).
        ``on_iteration``: called with each new record (iteration 1 on) once it is committed — a progress
        counter, a logger, an early stop that raises.
        ``record_steps``: keep every collected step (the robot's too: who drove, what was asked, the novelty and
        threshold in effect) in ``checkpoint_dir/steps``, written with each commit (``torchrl_mmdil.session``;
        ``torchrl_mmdil.export`` writes it as a Minari dataset). A resume must say it too.
        """
        flags = dict(keep_partial=keep_partial, on_iteration=on_iteration, record_steps=record_steps)
        iterations, label_budget, demonstration_frames = check_train_arguments(
            self, iterations, label_budget, demonstration_frames, checkpoint_dir, **flags
        )
        self.d0_rollout, self.d0_source = None, "given"  # this train()'s D_0 (a second call must not reuse one)
        if demonstrations is not None:  # checked (and cast to the env's dtypes) before anything else happens
            demonstrations = check_demonstrations(demonstrations, self.env, self.observation_key, self.action_key)
        self.backend.probe(self.oracle)  # a worker (a process, a Ray actor) that cannot start: found before D_0
        ckpt = None if checkpoint_dir is None else LoopCheckpoint(self, checkpoint_dir, label_budget, record_steps)
        with contextlib.ExitStack() as cleanup:  # (each callback runs, the last registered first, whatever raised)
            if ckpt is not None:
                ckpt.lock()  # an unwritable directory or another run in it: refused before the oracle is asked
                cleanup.callback(ckpt.unlock)
            cleanup.callback(self.backend.close)  # e.g. the Ray workers, which live for one train()
            if ckpt is not None and ckpt.exists():
                records = ckpt.resume(keep_partial, iterations)  # (it says so, with progress)
            else:
                records = [self._start(demonstrations, demonstration_frames, label_budget, ckpt, keep_partial)]
            return self._run(records, iterations, label_budget, ckpt, on_iteration)

    def _start(self, demonstrations, demonstration_frames, label_budget, ckpt, keep_partial) -> IterationRecord:
        """D_0 (given, or driven by the oracle), pi_0, and record 0 (committed)."""
        if len(self.buffer):  # found before D_0 is driven: its labels would go to the last run's data
            raise ValueError(
                f"this loop's update holds {len(self.buffer)} datasets from an earlier train(): a loop (and its "
                "update) trains once; build a new one, or train with checkpoint_dir to resume"
            )
        partial = False  # D_0 made of an interrupted drive's kept answers and a fresh drive of the rest
        if demonstrations is None:
            frames = demonstration_frames or self.frames_per_iteration
            frames = frames if label_budget is None else min(frames, label_budget)
            self.d0_source = "driven"
            driven, partial, self.d0_rollout, self.d0_source = drive_demonstration(
                self.env, self.oracle, self.observation_key, self.action_key, self.seed, frames, ckpt, keep_partial
            )
            demonstrations = check_demonstrations(driven, self.env, self.observation_key, self.action_key)
        n0 = demonstrations.batch_size.numel()
        if label_budget is not None and n0 > label_budget:
            raise ValueError(f"label_budget={label_budget} is smaller than the demonstration's {n0} labels")
        self.update.start(demonstrations)
        if self.gate is not None:
            self._gate_learns(self.gate.learn, self.buffer, self.policy)
        obs = demonstrations.get(self.observation_key)
        self.window_states = obs.reshape(-1, obs.shape[-1]).clone()
        c = dict.fromkeys(("queries", "labels", "interventions", "steps", "cumulative_labels"), n0)
        c.update(cumulative_queries=n0, cumulative_interventions=n0, safety=no_events(self.safety_keys))
        record = self._record(0, **c, partial=partial)
        if ckpt is not None:
            ckpt.commit([record])
        return record

    def _run(self, records, iterations: int, label_budget, ckpt, on_iteration) -> list[IterationRecord]:
        bar = tqdm(range(records[-1].iteration + 1, iterations + 1), desc=self.name, disable=not self.progress)
        for i in bar:
            left = None if label_budget is None else label_budget - records[-1].cumulative_labels
            if left == 0:
                break
            self.label_sink = sink = LabelSink(None if ckpt is None else ckpt.pending_writer(i))
            start_iteration(self.oracle, i)  # e.g. a person's window shows it
            stopped = False
            try:
                with labels_in_flight(i, self.name, ckpt):  # an error says where they are
                    batch, c = self._iterate(i, left)
            except OperatorStop:  # "stop this run": the iteration ends here, its labels become its data
                stopped = True
            finally:
                self.label_sink = None
            if stopped:
                gate = self.gate if self.workers == 1 else None  # its counts (over workers: its copies')
                kept = {} if gate is None else dict(queries=gate.asked, interventions=gate.took_over, steps=gate.steps)
                record = self.partial_record(i, records[-1], sink.pairs(self.observation_key, self.action_key), **kept)
            else:
                c.update(cumulative_labels=records[-1].cumulative_labels + c["labels"], rollout=batch)
                c.update(context_switches=context_switches(batch), safety=safety_events(batch, self.safety_keys))
                record = self._record(i, **c).follows(records[-1])
            records.append(record)
            if ckpt is not None:
                ckpt.commit(records)
            bar.set_postfix(labels=record.cumulative_labels, experts=record.num_experts)
            if on_iteration is not None:
                on_iteration(record)
        bar.close()
        return records
