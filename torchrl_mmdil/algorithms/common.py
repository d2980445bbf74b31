"""What every interactive loop shares (``InteractiveLoop``): its arguments, D_0, the label budget, one record
per iteration, checkpoint commit and resume. Collection is in ``torchrl_mmdil.collection``, the oracle driver
and demonstrations in ``torchrl_mmdil.oracle``, records in ``records``, tests in ``evaluation``."""

from __future__ import annotations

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
from ..intervention import OracleIntervention, first_true
from ..keys import LABELLED
from ..learners import Learner
from ..oracle import OperatorStop, OracleError, start_iteration
from ..session import check_loggable
from .checkpointing import LoopCheckpoint, loop_fingerprint
from .inputs import (
    check_demonstrations,
    check_env_keys,
    check_module_keys,
    check_monitor,
    choose_backend,
    env_from,
    with_keys,
)
from .labels import LabelSink, drive_demonstration
from .records import IterationRecord, context_switches, counts, labelled_pairs, safety_events

__all__ = ["InteractiveLoop"]


class InteractiveLoop:
    """What every loop shares: its arguments, D_0, the label budget, one record per iteration, a progress bar.

    A loop is built once and trained with :meth:`train`. Subclasses say how the first policy comes from the
    demonstration (``_start``) and what one iteration does (``_iterate``); the rest is here, so a reader of
    ``mmdil.py`` or ``dagger.py`` sees only the algorithm.
    """

    name = "loop"
    #: whether the loop runs a gated learner's steps a ``monitor`` can watch (BC: the oracle drives them all)
    watches = True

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
        workers: int | RayWorkers = 1,
        safety_keys: Sequence[str] = (),
        monitor: TensorDictModuleBase | None = None,
        backend: Backend | None = None,
    ) -> None:
        frames_per_iteration = check_int("frames_per_iteration", frames_per_iteration, 1)
        seed = check_int("seed", seed)
        if oracle is None or not callable(oracle):
            raise ValueError(f"oracle must be a TensorDictModule or a callable, got {oracle!r}")
        chosen = choose_backend(env, workers, backend)  # None: in this process (checked before the env is made)
        self.workers = 1 if chosen is None else int(chosen.workers)
        if self.workers > 1 and int(frames_per_iteration) % self.workers:
            raise ValueError(
                f"frames_per_iteration ({frames_per_iteration}) must be a multiple of workers ({self.workers})"
            )
        self.make_env = None if isinstance(env, EnvBase) else env
        self.env = env_from(env)
        self._here = InProcess(self.env)
        #: where every iteration's batch comes from, chosen once (``torchrl_mmdil.collection.Backend``)
        self.backend: Backend = self._here if chosen is None else chosen
        self.oracle, self.learner = oracle, with_keys(learner, observation_key, action_key)
        self.frames_per_iteration = int(frames_per_iteration)
        self.observation_key, self.action_key = observation_key, action_key
        self.seed = int(seed)
        self.progress = progress
        self.policy = None
        self.label_sink = None  # set for each iteration (labels.LabelSink): called with every label as it is given
        #: the session log's D_0: the batch the oracle drove (its fresh part after kept answers), and where D_0's
        #: answers came from ("driven", "kept": all from an interrupted run's pending answers, "given")
        self._d0_rollout: TensorDictBase | None = None
        self._d0_source = "given"
        check_monitor(monitor, self)
        #: a module run after the gate at every step (e.g. ``HumanOracle.monitor()``: a person's window)
        self.monitor = monitor
        safety_keys = check_flag_keys("safety_keys", safety_keys, self.env)  # a typo would count 0, silently
        self.safety_keys = tuple(safety_keys)
        self.intervention = None  # the gate (subclasses that run one set it)
        self.buffer = None  # the labelled data, a PartitionedReplayBuffer (every subclass sets it)
        #: the states of the last iteration (D_0's first): a query_rate threshold is re-estimated on them
        self._last_states: torch.Tensor | None = None
        #: seconds spent fitting (learners, and a gate's novelty) since the last record: its ``fit_s``
        self.fit_seconds = 0.0

    def _gated_iteration(self, i: int, label_budget: int | None):
        """Run ``self.policy`` with ``self.intervention`` (and the monitor) after it for one iteration
        (env seed ``seed + i``) and absorb its labelled pairs; returns the batch and its counts."""
        self.intervention.new_batch(label_budget)  # this iteration's budget and counts, no episode held over
        self._refresh_threshold()
        chain = PolicyChain(
            self.env, self.policy, self.intervention, *([self.monitor] if self.monitor is not None else [])
        )
        batch = self._collect(chain, self.intervention, self.frames_per_iteration, i, label_budget)
        self._absorb(labelled_pairs(batch, self.observation_key, self.action_key))
        self._last_states = (
            batch.get(self.observation_key).reshape(-1, batch.get(self.observation_key).shape[-1]).clone()
        )
        return batch, counts(batch)

    def _refresh_threshold(self) -> None:
        """query_rate: the gate's ``step`` with the last iteration's states as the policy scores them now."""
        if getattr(self.intervention, "threshold", None) is None or self._last_states is None:
            return
        with torch.no_grad():
            td = TensorDict({self.observation_key: self._last_states}, batch_size=self._last_states.shape[:1])
            self.intervention.step(self.policy(td))

    def _collect(self, policy, sink_holder, frames: int, i: int, label_budget: int | None) -> TensorDictBase:
        """One iteration's batch from the loop's collection backend (env seed ``seed + i``).

        A backend that runs the chain here streams: every label reaches ``self.label_sink`` through the gate
        (``sink_holder``) as it is given. Over workers each worker's gate holds a copy of the budget and no
        sink: the labels past the budget (in batch order) are dropped here and the rest reach the sink when
        the batch is back (a crash mid-iteration loses that iteration's labels)."""
        backend = self.backend if frames % self.workers == 0 else self._here  # a last share smaller: here
        if backend.streams:
            sink_holder.label_sink = self.label_sink
            try:
                return backend.batch(policy, frames, self.seed + i)
            finally:
                sink_holder.label_sink = None
        sink_holder.label_sink = None
        batch = backend.batch(policy, frames, self.seed + i)
        if label_budget is not None:
            batch.set(LABELLED, first_true(batch.get(LABELLED), label_budget))
        if self.label_sink is not None:  # the labels reach the disk before anything else is done with the batch
            pairs = (
                labelled_pairs(batch, self.observation_key, self.action_key)
                if LABELLED in batch.keys(True)
                else batch.reshape(-1).select(self.observation_key, self.action_key)
            )  # the oracle drove
            if pairs.shape[0]:
                self.label_sink(pairs[self.observation_key], pairs[self.action_key])
        if LABELLED in batch.keys(True):  # a gate ran (not the oracle driving): its copies' steps reach it
            self.intervention.account(batch)
        return batch

    def _groups(self, parts) -> torch.Tensor:
        """``[n]`` the partition each row of ``torch.cat([self.buffer[k] for k in parts])`` comes from (0: D_0)."""
        sizes = self.buffer.sizes
        return torch.cat([torch.full((sizes[k],), k, dtype=torch.long) for k in parts])

    def _fit(self, data: TensorDictBase, init: TensorDictModuleBase | None = None, groups: torch.Tensor | None = None):
        """Train(D) on ``data``. ``init``: the previous fit, which a ``warm_start`` learner starts from;
        ``groups``: each row's partition (0 = D_0), given to a learner with an ``intervention_weight``."""
        start = time.perf_counter()
        kwargs = {}
        if init is not None and getattr(self.learner, "warm_start", False):
            kwargs["init"] = init
        if groups is not None and getattr(self.learner, "intervention_weight", None) is not None:
            kwargs["groups"] = groups
        module = self.learner.fit(data[self.observation_key], data[self.action_key], **kwargs)
        self.fit_seconds += time.perf_counter() - start
        check_module_keys(module, self.learner, self.observation_key, self.action_key)
        return module

    def _take_fit_seconds(self) -> float:
        """The fitting time since the last record (and restart the count)."""
        out, self.fit_seconds = self.fit_seconds, 0.0
        return out

    # ---------------------------------------------------------------- what a loop defines
    def _start(self, demonstrations: TensorDictBase) -> TensorDictModuleBase:
        """Store D_0 and return pi_0."""
        raise NotImplementedError

    def _iterate(self, i: int, label_budget: int | None) -> tuple[TensorDictBase, dict]:
        """Run iteration i (at most ``label_budget`` new labels) and update ``self.policy``;
        returns the collected batch and its counts (queries, labels, interventions, steps)."""
        raise NotImplementedError

    def _num_experts(self) -> int:
        return 1

    def _no_events(self) -> dict:
        """The safety counts of a record without a batch (D_0 given or driven, an interrupted iteration's labels)."""
        return {k: {"learner": 0, "oracle": 0} for k in self.safety_keys}

    def _alpha(self) -> float | None:
        """The gate's query threshold in effect now (None where no threshold gate runs: DAgger, BC)."""
        gate = self.intervention
        return gate.current_alpha() if isinstance(gate, OracleIntervention) else None

    def _snapshot(self) -> TensorDictModuleBase:
        return self.policy

    def _demonstrations(self, demo) -> TensorDictBase:
        """D_0 as the loop's pairs, checked against the env (``inputs.check_demonstrations``)."""
        return check_demonstrations(demo, self.env, self.observation_key, self.action_key)

    # ---------------------------------------------------------------- checkpoints (what LoopCheckpoint asks)
    def _fingerprint(self) -> dict:
        """The arguments a checkpoint must have been written with (subclasses add theirs)."""
        return loop_fingerprint(self)

    def _loop_state(self) -> dict:
        return {}

    def _rng_state(self) -> dict:
        return {}

    def _restore(self, buffer, loop_state: dict, rng: dict, records: list[dict]) -> list:
        """Rebuild the data, the policy and the snapshot policy of each record from a checkpoint."""
        raise NotImplementedError

    def _absorb(self, new: TensorDictBase) -> None:
        """Add an iteration's labelled pairs to the data and update the policy."""
        raise NotImplementedError

    def _after_resume(self, records: list[IterationRecord]) -> None:
        """Called with the records a resume restored (e.g. DAgger's schedule moves to the next iteration)."""

    def _partial_record(
        self,
        i: int,
        last: IterationRecord,
        pairs: TensorDictBase,
        queries: int | None = None,
        interventions: int | None = None,
        steps: int = 0,
    ) -> IterationRecord:
        """Iteration i cut short (resumed, or stopped by the operator): its labelled pairs become its data. The
        gate's own counts where it kept them (an operator stop in this process); otherwise (a resumed iteration,
        whose batch was lost with the crash) each label counts as one query and one take-over: a lower bound."""
        self._absorb(pairs)
        n = pairs.shape[0]
        queries, interventions = (n if queries is None else queries), (n if interventions is None else interventions)
        return self._record(
            i,
            queries=queries,
            labels=n,
            interventions=interventions,
            steps=steps,
            cumulative_labels=last.cumulative_labels + n,
            partial=True,
            safety=self._no_events(),
        ).follows(last)

    def _record(self, i: int, **counts) -> IterationRecord:
        """Iteration i's record with ``counts`` and the loop as it is now: its experts, the policy, the data's
        partitions, the threshold in effect and the fitting time since the last record."""
        return IterationRecord(
            iteration=i,
            **counts,
            num_experts=self._num_experts(),
            policy=self._snapshot(),
            num_partitions=len(self.buffer),
            alpha=self._alpha(),
            fit_s=self._take_fit_seconds(),
        )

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
        ``checkpoint_dir``: commit data, records and generator states after every iteration (see
        ``torchrl_mmdil.checkpoint``); every label is written there the moment the oracle gives it. A fresh
        loop with the same arguments and the same ``checkpoint_dir`` resumes after the last committed
        iteration (records restored; their ``rollout`` is None); arguments that differ raise ``ValueError``.
        An interrupted iteration is run again from its start, or, with ``keep_partial=True``, its labels
        on disk become that iteration's data (a record with ``partial=True``).
        ``on_iteration``: called with each new record (iteration 1 on) once it is committed — a progress
        counter, a logger, an early stop that raises.
        ``record_steps``: keep every collected step (the robot's too: who drove, what was asked, the novelty and
        threshold in effect) in ``checkpoint_dir/steps``, written with each commit (``torchrl_mmdil.session``;
        ``torchrl_mmdil.export`` writes it as a Minari dataset). A resume must say it too.
        """
        if on_iteration is not None and not callable(on_iteration):
            raise ValueError(f"on_iteration must be a callable or None, got {on_iteration!r}")
        iterations = check_int("iterations", iterations, 0)
        label_budget = check_int("label_budget", label_budget, 1, allow_none=True)
        if not isinstance(keep_partial, bool):
            raise ValueError(f"keep_partial must be True or False, got {keep_partial!r}")
        if not isinstance(record_steps, bool):
            raise ValueError(f"record_steps must be True or False, got {record_steps!r}")
        if record_steps and checkpoint_dir is None:
            raise ValueError("record_steps=True keeps the steps in checkpoint_dir: give one")
        if record_steps:
            check_loggable(self.env, self.safety_keys)
        self._d0_rollout, self._d0_source = None, "given"  # this train()'s D_0 (a second call must not reuse one)
        check_env_keys(self.env, self.observation_key, self.action_key)
        demonstration_frames = check_int("demonstration_frames", demonstration_frames, 1, allow_none=True)
        if demonstrations is not None:  # checked (and cast to the env's dtypes) before anything else happens
            demonstrations = self._demonstrations(demonstrations)
        self.backend.probe(self.oracle)  # a worker (a process, a Ray actor) that cannot start: found before D_0
        ckpt = None
        if checkpoint_dir is not None:
            ckpt = LoopCheckpoint(self, checkpoint_dir, label_budget, record_steps)
            ckpt.lock()  # an unwritable directory or another run in it: refused before the oracle is asked anything
        try:
            return self._train(
                int(iterations), demonstrations, demonstration_frames, label_budget, ckpt, keep_partial, on_iteration
            )
        finally:
            if ckpt is not None:
                ckpt.unlock()

    def _train(
        self,
        iterations: int,
        demonstrations: TensorDictBase | None,
        demonstration_frames: int | None,
        label_budget: int | None,
        ckpt: LoopCheckpoint | None,
        keep_partial: bool,
        on_iteration: Callable | None,
    ) -> list[IterationRecord]:
        if ckpt is not None and ckpt.exists():
            records = ckpt.resume(keep_partial)
            if records[-1].iteration > iterations:
                raise ValueError(
                    f"{ckpt.path} already holds iterations 0-{records[-1].iteration}, more than "
                    f"iterations={iterations}: ask for at least {records[-1].iteration}"
                )
            if self.progress:
                print(
                    f"{self.name}: resumed {ckpt.path} after iteration {records[-1].iteration} "
                    f"({records[-1].cumulative_labels} labels kept)"
                )
            return self._run(records, iterations, label_budget, ckpt, on_iteration)
        partial = False  # D_0 made of an interrupted drive's kept answers and a fresh drive of the rest
        if demonstrations is None:
            frames = demonstration_frames or self.frames_per_iteration
            if label_budget is not None:
                frames = min(frames, label_budget)
            driven, partial = self._drive_demonstration(frames, ckpt, keep_partial)
            demonstrations = self._demonstrations(driven)
        n0 = demonstrations.batch_size.numel()
        if label_budget is not None and n0 > label_budget:
            raise ValueError(f"label_budget={label_budget} is smaller than the demonstration's {n0} labels")
        self.policy = self._start(demonstrations)
        self._last_states = (
            demonstrations.get(self.observation_key)
            .reshape(-1, demonstrations.get(self.observation_key).shape[-1])
            .clone()
        )
        records = [
            self._record(
                0,
                queries=n0,
                labels=n0,
                interventions=n0,
                steps=n0,
                cumulative_labels=n0,
                cumulative_queries=n0,
                cumulative_interventions=n0,
                safety=self._no_events(),
                partial=partial,
            )
        ]
        if ckpt is not None:
            ckpt.commit(records)
        return self._run(records, iterations, label_budget, ckpt, on_iteration)

    def _drive_demonstration(
        self, frames: int, ckpt: LoopCheckpoint | None, keep_partial: bool
    ) -> tuple[TensorDictBase, bool]:
        """D_0 driven by the oracle (``labels.drive_demonstration``); the session log keeps its batch."""
        self._d0_source = "driven"
        pairs, partial, self._d0_rollout, self._d0_source = drive_demonstration(
            self.env, self.oracle, self.observation_key, self.action_key, self.seed, frames, ckpt, keep_partial
        )
        return pairs, partial

    def _run(
        self,
        records: list[IterationRecord],
        iterations: int,
        label_budget: int | None,
        ckpt: LoopCheckpoint | None,
        on_iteration: Callable | None,
    ) -> list[IterationRecord]:
        try:
            return self._run_iterations(records, iterations, label_budget, ckpt, on_iteration)
        finally:
            self.backend.close()  # e.g. the Ray workers, which live for one train()

    def _run_iterations(
        self,
        records: list[IterationRecord],
        iterations: int,
        label_budget: int | None,
        ckpt: LoopCheckpoint | None,
        on_iteration: Callable | None,
    ) -> list[IterationRecord]:
        bar = tqdm(range(records[-1].iteration + 1, iterations + 1), desc=self.name, disable=not self.progress)
        for i in bar:
            left = None if label_budget is None else label_budget - records[-1].cumulative_labels
            if left == 0:
                break
            self.label_sink = sink = LabelSink(None if ckpt is None else ckpt.pending_writer(i))
            start_iteration(self.oracle, i)  # e.g. a person's window shows it
            stopped = False
            try:
                batch, c = self._iterate(i, left)
            except OperatorStop:  # "stop this run": the iteration ends here, its labels become its data
                stopped = True
            except OracleError as e:
                err = OracleError(f"iteration {i} of {self.name}: {e}")
                if ckpt is not None:
                    err.add_note(ckpt.pending_note(i))
                raise err from e
            except BaseException as e:  # KeyboardInterrupt too: say where the labels in flight are
                if ckpt is not None:
                    e.add_note(ckpt.pending_note(i))
                raise
            finally:
                self.label_sink = None
            if stopped:
                gate = self.intervention if self.workers == 1 and self.intervention is not None else None  # its counts
                counted = (
                    dict(queries=gate.asked, interventions=gate.took_over, steps=gate.steps) if gate is not None else {}
                )
                record = self._partial_record(
                    i, records[-1], sink.pairs(self.observation_key, self.action_key), **counted
                )
            else:
                record = self._record(
                    i,
                    **c,
                    cumulative_labels=records[-1].cumulative_labels + c["labels"],
                    rollout=batch,
                    context_switches=context_switches(batch),
                    safety=safety_events(batch, self.safety_keys),
                ).follows(records[-1])
            records.append(record)
            if ckpt is not None:
                try:
                    ckpt.commit(records)
                except OSError as e:  # disk full, a read-only directory: the labels are still in pending/
                    e.add_note(f"committing iteration {i} failed; {ckpt.pending_note(i)}")
                    raise
            bar.set_postfix(labels=record.cumulative_labels, experts=record.num_experts)
            if on_iteration is not None:
                on_iteration(record)
        bar.close()
        return records
