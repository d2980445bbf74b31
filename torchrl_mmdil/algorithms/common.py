"""What every interactive loop shares (``InteractiveLoop``): its arguments, D_0, the label budget, one record
per iteration, checkpoint commit and resume. Collection is in ``torchrl_mmdil.collection``, the oracle driver
and demonstrations in ``torchrl_mmdil.oracle``, records in ``records``, tests in ``evaluation``."""

from __future__ import annotations

import copy
import time
from typing import Callable, Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from .._checks import check_flag_keys, check_int, is_integer
from ..collection import (
    Backend,
    InProcess,
    PolicyChain,
    ProcessWorkers,
    collect,
    undeclared_keys,
)
from ..distributed import RayRounds, RayWorkers
from ..intervention import OracleIntervention, first_true
from ..keys import LABELLED
from ..learners import Learner
from ..modules import identity, oracle_identity
from ..oracle import (
    OperatorStop,
    OracleError,
    demonstration_pairs,
    oracle_driver,
    start_iteration,
)
from ..session import check_loggable
from .checkpointing import LoopCheckpoint
from .records import IterationRecord, context_switches, counts, labelled_pairs, safety_events

__all__ = ["InteractiveLoop"]


def _pairs(given: list, observation_key: NestedKey, action_key: NestedKey) -> TensorDict:
    obs = torch.cat([o for o, _ in given]) if given else torch.zeros(0)
    act = torch.cat([a for _, a in given]) if given else torch.zeros(0)
    return TensorDict({observation_key: obs, action_key: act}, batch_size=[obs.shape[0]])


def _with_keys(learner, observation_key: NestedKey, action_key: NestedKey):
    """The learner, given the loop's keys: a learner with ``observation_key`` / ``action_key`` attributes
    (``DecisionTreeLearner``, ``MLPLearner``) that differ is copied with the loop's (the user's object is
    left alone); any learner's modules are checked against them at every fit."""
    if not hasattr(learner, "fit"):
        raise ValueError(f"learner must have a fit(observations, actions) method, got {learner!r}")
    if not (hasattr(learner, "observation_key") and hasattr(learner, "action_key")):
        return learner
    if (unravel_key(learner.observation_key), unravel_key(learner.action_key)) == (
        unravel_key(observation_key),
        unravel_key(action_key),
    ):
        return learner
    learner = copy.copy(learner)
    learner.observation_key, learner.action_key = observation_key, action_key
    return learner


def _backend(env, workers, backend) -> Backend | None:
    """The collection backend ``backend=`` gives, or the one ``workers=`` names (its shorthand): 1 this process
    (None: the loop's ``InProcess``), an int > 1 local processes (``ProcessWorkers``), a ``RayWorkers`` of n > 1 Ray
    workers (``RayRounds``); these build their envs from ``env``, which must then be a callable making one."""
    if backend is not None:
        if workers != 1:
            raise ValueError(f"give workers= or backend=, not both (got workers={workers!r} and backend={backend!r})")
        missing = [m for m in ("batch", "probe", "close", "streams", "workers") if not hasattr(backend, m)]
        if missing or not (is_integer(backend.workers) and backend.workers >= 1):
            raise ValueError(
                "backend must be a collection backend (torchrl_mmdil.collection.InProcess, ProcessWorkers, "
                f"torchrl_mmdil.distributed.RayRounds or one with batch, probe, close, streams and workers >= 1), "
                f"got {backend!r}" + (f" (it has no {missing})" if missing else "")
            )
        return backend
    n = workers.n if isinstance(workers, RayWorkers) else workers
    if not (is_integer(n) and n >= 1):
        raise ValueError(f"workers must be an int >= 1 or a RayWorkers, got {workers!r}")
    if n == 1:
        return None
    if isinstance(env, EnvBase) or not callable(env):
        raise ValueError(
            f"workers > 1 needs env as a callable making one env (each worker builds its own), got {type(env).__name__}"
        )
    return RayRounds(env, workers) if isinstance(workers, RayWorkers) else ProcessWorkers(env, int(n))


def _env(env) -> EnvBase:
    if isinstance(env, EnvBase):
        return env
    if callable(env):
        return env()
    raise ValueError(f"env must be a torchrl EnvBase or a callable returning one, got {env!r}")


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
        chosen = _backend(env, workers, backend)  # None: in this process (checked before the env is made)
        self.make_env = None if isinstance(env, EnvBase) else env
        self.env = _env(env)
        self._here = InProcess(self.env)
        #: where every iteration's batch comes from, chosen once (``torchrl_mmdil.collection.Backend``)
        self.backend: Backend = self._here if chosen is None else chosen
        self.workers = int(self.backend.workers)
        if self.workers > 1 and int(frames_per_iteration) % self.workers:
            raise ValueError(
                f"frames_per_iteration ({frames_per_iteration}) must be a multiple of workers ({self.workers})"
            )
        self.oracle, self.learner = oracle, _with_keys(learner, observation_key, action_key)
        self.frames_per_iteration = int(frames_per_iteration)
        self.observation_key, self.action_key = observation_key, action_key
        self.seed = int(seed)
        self.progress = progress
        self.policy = None
        self.label_sink = None  # set by train(checkpoint_dir=...): called with every label as it is given
        #: the session log's D_0: the batch the oracle drove (its fresh part after kept answers), and where D_0's
        #: answers came from ("driven", "kept": all from an interrupted run's pending answers, "given")
        self._d0_rollout: TensorDictBase | None = None
        self._d0_source = "given"
        if monitor is not None and not isinstance(monitor, TensorDictModuleBase):
            raise ValueError(
                f"monitor must be a TensorDictModule (e.g. HumanOracle.monitor()) or None, got {monitor!r}"
            )
        if monitor is not None and not self.watches:
            raise ValueError(
                f"monitor: {self.name} has the oracle drive every step, there is no learner's step to watch"
            )
        if monitor is not None and self.workers > 1:  # refused here, not after a person has driven D_0
            raise ValueError("monitor (a person's window) runs in this process: use workers=1 with a monitor")
        undeclared = [] if monitor is None else undeclared_keys(self.env, monitor.out_keys, [monitor])
        if undeclared:  # found before D_0: the chain is built at iteration 1, after the oracle drove D_0
            raise ValueError(
                f"monitor writes {undeclared}, whose shapes and dtypes it does not declare: give it a spec "
                "(a torchrl Composite with those keys)"
            )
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
        if isinstance(module, TensorDictModuleBase):
            keys = (
                ("observation_key", self.observation_key, module.in_keys),
                ("action_key", self.action_key, module.out_keys),
            )
            for name, key, have in keys:
                if unravel_key(key) not in [unravel_key(k) for k in have]:
                    raise ValueError(
                        f"the learner {type(self.learner).__name__} returned a module with in_keys="
                        f"{list(module.in_keys)}, out_keys={list(module.out_keys)}: it does not use the "
                        f"loop's {name}={key!r}; give the learner the loop's keys"
                    )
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

    def _check_env_keys(self) -> None:
        """The env has the loop's observation and action keys, each with a feature dimension (checked when
        ``train`` starts)."""
        for name, key, spec in (
            ("observation", self.observation_key, self.env.full_observation_spec),
            ("action", self.action_key, self.env.full_action_spec),
        ):
            if key not in spec.keys(include_nested=True):
                raise ValueError(
                    f"the env has no {name} key {key!r} ({name}_key); its {name} keys: {list(spec.keys(True, True))}"
                )
            if len(spec[key].shape) <= len(self.env.batch_size):
                raise ValueError(
                    f"the env's {name} {key!r} has shape {tuple(spec[key].shape)}: no feature dimension "
                    f"(a scalar {name}); give it one, e.g. torchrl's UnsqueezeTransform(-1)"
                )

    def _check_demonstrations(self, demo: TensorDictBase) -> TensorDictBase:
        """Demonstrations and env agree on the observation and action widths, with one clear message; returns
        them with the env's floating dtypes (a float64 numpy demonstration for a float32 env is cast)."""
        if not isinstance(demo, TensorDictBase):
            from ..export import demonstrations_from, is_dataset

            if not is_dataset(demo):
                raise ValueError(
                    "demonstrations must be a TensorDict of (observation, action) pairs or a Minari dataset (the "
                    f"object or its directory), got {type(demo).__name__}"
                )
            demo = demonstrations_from(demo, self.observation_key, self.action_key)
        for name, key, spec in (
            ("observation", self.observation_key, self.env.full_observation_spec),
            ("action", self.action_key, self.env.full_action_spec),
        ):
            if key not in demo.keys(include_nested=True):
                raise ValueError(f"demonstrations have no {name} key {key!r}; keys: {list(demo.keys(True, True))}")
            want = spec[key].shape[-1:]
            got = demo.get(key).shape[-1:]
            if want != got:
                raise ValueError(f"demonstrations' {name} {key!r} has width {tuple(got)}, the env's is {tuple(want)}")
            if not demo.get(key).is_floating_point():
                raise ValueError(
                    f"demonstrations' {name} {key!r} has dtype {demo.get(key).dtype}; expected floating point"
                )
            if not torch.isfinite(demo.get(key)).all():
                raise ValueError(f"demonstrations' {name} {key!r} contain NaN or infinite values")
        if demo.batch_size.numel() == 0:
            raise ValueError("demonstrations are empty: D_0 needs at least one (observation, action) pair")
        out = demo.select(self.observation_key, self.action_key).reshape(-1)
        for key, spec in (
            (self.observation_key, self.env.full_observation_spec),
            (self.action_key, self.env.full_action_spec),
        ):
            dtype = spec[key].dtype
            if dtype.is_floating_point and out.get(key).dtype != dtype:
                out.set(key, out.get(key).to(dtype))
        return out

    # ---------------------------------------------------------------- checkpoints (what LoopCheckpoint asks)
    def _fingerprint(self) -> dict:
        """The arguments a checkpoint must have been written with (subclasses add theirs)."""
        widths = {}
        for name, key, spec in (
            ("observation", self.observation_key, self.env.full_observation_spec),
            ("action", self.action_key, self.env.full_action_spec),
        ):
            widths[f"{name}_width"] = int(spec[key].shape[-1]) if key in spec.keys(True) else None
        env_id = getattr(self.env, "env_name", None) or getattr(getattr(self.env, "_env", None), "spec", None)
        env_id = getattr(env_id, "id", env_id)
        return {
            "loop": type(self).__name__,
            "env": str(env_id) if env_id is not None else type(self.env).__name__,
            "learner": identity(self.learner),
            "oracle": oracle_identity(self.oracle),
            "frames_per_iteration": self.frames_per_iteration,
            "seed": self.seed,
            "observation_key": str(self.observation_key),
            "action_key": str(self.action_key),
            **widths,
        }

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
        return IterationRecord(
            iteration=i,
            queries=queries,
            labels=n,
            interventions=interventions,
            steps=steps,
            cumulative_labels=last.cumulative_labels + n,
            num_experts=self._num_experts(),
            policy=self._snapshot(),
            partial=True,
            num_partitions=len(self.buffer),
            alpha=self._alpha(),
            safety=self._no_events(),
            fit_s=self._take_fit_seconds(),
        ).follows(last)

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
        self._check_env_keys()
        demonstration_frames = check_int("demonstration_frames", demonstration_frames, 1, allow_none=True)
        if demonstrations is not None:  # checked (and cast to the env's dtypes) before anything else happens
            demonstrations = self._check_demonstrations(demonstrations)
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
            demonstrations = self._check_demonstrations(driven)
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
            IterationRecord(
                iteration=0,
                queries=n0,
                labels=n0,
                interventions=n0,
                steps=n0,
                cumulative_labels=n0,
                num_experts=self._num_experts(),
                policy=self._snapshot(),
                num_partitions=len(self.buffer),
                alpha=self._alpha(),
                cumulative_queries=n0,
                cumulative_interventions=n0,
                safety=self._no_events(),
                fit_s=self._take_fit_seconds(),
                partial=partial,
            )
        ]
        if ckpt is not None:
            ckpt.commit(records)
        return self._run(records, iterations, label_budget, ckpt, on_iteration)

    def _drive_demonstration(
        self, frames: int, ckpt: LoopCheckpoint | None, keep_partial: bool
    ) -> tuple[TensorDictBase, bool]:
        """D_0 driven by the oracle, every answer streamed to ``pending/iteration_0000`` as it is given; and
        whether it is partial (kept answers of an interrupted drive joined to a fresh one: record 0 says so).

        Interrupted (Ctrl-C, a crash), the answers stay there: ``keep_partial=True`` keeps them and the oracle
        drives only the frames still missing (from a fresh reset, env seed ``seed_generator(seed)``). An
        ``OperatorStop`` ends the demonstration with the answers given so far."""
        from torchrl._utils import seed_generator

        kept = ckpt.pending(0) if ckpt is not None and keep_partial else None
        parts = [] if kept is None else [kept]
        left = frames - (0 if kept is None else kept.shape[0])
        if left <= 0:  # every answer had been given: the same D_0 as an uninterrupted drive
            self._d0_source = "kept"
            return kept[:frames], False
        self._d0_source = "driven"
        given, writer = [], None if ckpt is None else ckpt.pending_writer(0, keep=kept is not None)

        def sink(obs, act):
            given.append((obs.clone(), act.clone()))
            if writer is not None:
                writer(obs, act)

        seed = self.seed if kept is None else seed_generator(self.seed)
        try:
            driver = oracle_driver(self.env, self.oracle, self.observation_key, self.action_key, label_sink=sink)
            self._d0_rollout = collect(self.env, driver, left, seed)  # the whole batch: the session log's D_0
            parts.append(demonstration_pairs(self._d0_rollout, self.observation_key, self.action_key))
        except OperatorStop:
            if given:
                parts.append(_pairs(given, self.observation_key, self.action_key))
            if not parts:
                raise ValueError("the operator stopped the demonstration before it had a single label") from None
        except BaseException as e:
            if ckpt is not None:
                e.add_note(
                    f"the demonstration's labels so far are in {ckpt.pending_dir(0)}; train again with the same "
                    "checkpoint_dir and keep_partial=True to keep them"
                )
            raise
        return (torch.cat(parts) if len(parts) > 1 else parts[0]), kept is not None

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
            given, writer = [], None if ckpt is None else ckpt.pending_writer(i)

            def sink(obs, act, given=given, writer=writer):  # every label as it is given: memory (and disk)
                given.append((obs.clone(), act.clone()))
                if writer is not None:
                    writer(obs, act)

            self.label_sink = sink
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
                    i, records[-1], _pairs(given, self.observation_key, self.action_key), **counted
                )
            else:
                record = IterationRecord(
                    iteration=i,
                    **c,
                    cumulative_labels=records[-1].cumulative_labels + c["labels"],
                    num_experts=self._num_experts(),
                    policy=self._snapshot(),
                    rollout=batch,
                    num_partitions=len(self.buffer),
                    context_switches=context_switches(batch),
                    alpha=self._alpha(),
                    safety=safety_events(batch, self.safety_keys),
                    fit_s=self._take_fit_seconds(),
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
