"""A loop's checkpoint: what a commit writes after every iteration, how a resume rebuilds the records, where
the labels of an interrupted iteration are.

The storage itself (atomic writes, manifests, verification, the lock) is ``torchrl_mmdil.checkpoint.Checkpoint``;
:class:`LoopCheckpoint` is the loop's side of it. It reads the loop's public parts only: ``loop.fingerprint()``
(the arguments a checkpoint must have been written with), the update's ``state_dict()`` and the gate's (its
``get_extra_state()``: threshold, counts, budget, a risk's data, DAgger's coin generator), ``loop.restore`` (data
and policies from a checkpoint) and ``loop.partial_record`` (an interrupted iteration's labels as its data).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable

import torch
from tensordict import TensorDict

from ..checkpoint import Checkpoint
from ..modules import identity, oracle_identity
from ..session import adopt_iteration, session_rows, tidy_steps, verify_steps, write_iteration
from .records import IterationRecord, check_records

if TYPE_CHECKING:  # annotations only: the loop imports this module
    from .loop import InteractiveLoop

__all__ = ["LoopCheckpoint", "loop_fingerprint"]

#: the record fields a commit stores beside the counts (``IterationRecord.COUNTS``)
META = (
    "partial",
    "num_partitions",
    "context_switches",
    "alpha",
    "safety",
    "cumulative_queries",
    "cumulative_interventions",
    "cumulative_context_switches",
)


def loop_fingerprint(loop: InteractiveLoop) -> dict:
    """What every loop's checkpoint must have been written with: the loop, env, learner, oracle, frames, seed, keys
    and the env's widths (``loop.fingerprint()`` adds its gate's and its update's options)."""
    widths = {}
    for name, key, spec in (
        ("observation", loop.observation_key, loop.env.full_observation_spec),
        ("action", loop.action_key, loop.env.full_action_spec),
    ):
        widths[f"{name}_width"] = int(spec[key].shape[-1]) if key in spec.keys(True) else None
    env_id = getattr(loop.env, "env_name", None) or getattr(getattr(loop.env, "_env", None), "spec", None)
    env_id = getattr(env_id, "id", env_id)
    return {
        "loop": type(loop).__name__,
        "env": str(env_id) if env_id is not None else type(loop.env).__name__,
        "learner": identity(loop.learner),
        "oracle": oracle_identity(loop.oracle),
        "frames_per_iteration": loop.frames_per_iteration,
        "seed": loop.seed,
        "observation_key": str(loop.observation_key),
        "action_key": str(loop.action_key),
        **widths,
    }


class LoopCheckpoint:
    """The checkpoint directory ``path`` of one ``loop`` run with ``label_budget``: lock it before the oracle is
    asked anything, :meth:`commit` after every iteration, :meth:`resume` a fresh loop after the last commit."""

    def __init__(
        self, loop: InteractiveLoop, path: str | Path, label_budget: int | None, record_steps: bool = False
    ) -> None:
        self.loop = loop
        self.store = Checkpoint(
            path,
            {
                **loop.fingerprint(),
                "gate": None if loop.gate is None else type(loop.gate).__qualname__,
                "label_budget": label_budget,
                "record_steps": record_steps,
            },
        )
        self.record_steps = record_steps
        self.steps: list[dict] = []  # the session log's entries, one per logged iteration (torchrl_mmdil.session)

    @property
    def path(self) -> Path:
        return self.store.path

    def lock(self) -> None:
        """An unwritable directory or another run in it: refused here, before the oracle is asked anything."""
        self.store.lock()

    def unlock(self) -> None:
        self.store.unlock()

    def exists(self) -> bool:
        return self.store.exists()

    # ------------------------------------------------------------------ labels in flight
    def pending_dir(self, i: int) -> Path:
        return self.store.pending_dir(i)

    def pending_writer(self, i: int, keep: bool = False) -> Callable:
        """A sink writing each of iteration i's labels to disk as it is given (``Checkpoint.pending_writer``)."""
        return self.store.pending_writer(i, self.loop.observation_key, self.loop.action_key, keep=keep)

    def pending(self, i: int) -> TensorDict | None:
        """Iteration i's labels on disk from before an interruption (None if there are none)."""
        return self.store.pending(i, self.loop.observation_key, self.loop.action_key)

    def pending_note(self, i: int) -> str:
        """Where iteration i's labels in flight are, as far as they reached the disk."""
        d = self.pending_dir(i)
        chunks = len(list(d.glob("*.pt"))) if d.is_dir() else 0
        if chunks:
            return (
                f"the {chunks} label chunks (one file per oracle answer) given in iteration {i} so far are in {d}; "
                "train again with the same "
                "checkpoint_dir to resume (keep_partial=True keeps them)"
            )
        if self.loop.workers > 1:
            return (
                f"no label of iteration {i} reached {d}: with workers > 1 an iteration's labels are written when "
                "its batch is back, so that iteration is run again on resume"
            )
        return f"no label of iteration {i} had been given yet; train again with the same checkpoint_dir to resume"

    # ------------------------------------------------------------------ commit and resume
    def _gate_state(self) -> dict:
        """The gate's own state (``gate.state_dict()``'s extra state: its threshold, counts, budget, a risk's data,
        a coin generator) and the states its threshold is re-estimated on (saved beside the generators)."""
        gate = self.loop.gate
        if gate is None:
            return {}
        # rng.pt holds tensors; the gate's "gate" (its class and options) is the fingerprint's to compare
        own = {k: v for k, v in gate.get_extra_state().items() if k != "gate"}
        flat = TensorDict(own, batch_size=[]).flatten_keys(".").to_dict()
        state = {f"gate.{k}": v for k, v in flat.items() if v is not None}  # (None: no label budget)
        if gate.threshold is not None and self.loop.window_states is not None:
            state["threshold.last_states"] = self.loop.window_states
        return state

    def _load_gate_state(self, rng: dict) -> None:
        loop, gate = self.loop, self.loop.gate
        if gate is None:
            return
        ours = {k[len("gate.") :]: v for k, v in rng.items() if k.startswith("gate.")}
        # (no gate state written: a gate that needs one refuses it below)
        state = TensorDict(ours, batch_size=[]).unflatten_keys(".").to_dict() if ours else {}
        gate.rows_per_step = max(gate.rows_per_step, max(1, loop.env.batch_size.numel()) * loop.workers)
        try:
            gate.set_extra_state(state)
        except (ValueError, KeyError) as e:
            raise ValueError(f"{self.store.latest() / 'rng.pt'}: {e}") from None
        if gate.threshold is not None:  # the states the threshold is re-estimated on: every commit writes them
            window = rng.get("threshold.last_states")
            width = self.store.fingerprint.get("observation_width")
            if (
                window is None
                or window.ndim != 2
                or window.shape[0] < 1
                or (width is not None and window.shape[1] != width)
                or not window.is_floating_point()
                or not bool(torch.isfinite(window).all())
            ):
                found = "none" if window is None else f"a {window.dtype} tensor of shape {tuple(window.shape)}"
                raise ValueError(
                    f"{self.store.latest() / 'rng.pt'}: the query-rate threshold's window (threshold.last_states) "
                    f"must be the last iteration's states, finite floats [n >= 1, {width}]; found {found}"
                )
            loop.window_states = window

    def commit(self, records: list[IterationRecord]) -> None:
        """The data, every record, the loop's state and its generators, as iteration ``records[-1]``'s commit (and,
        with ``record_steps``, its collected steps in the session log, written first)."""
        loop = self.loop
        metas = [{**r.as_dict(), **{k: getattr(r, k) for k in META}} for r in records]
        last = records[-1]
        try:
            self.store.commit(
                last.iteration,
                loop.buffer,
                metas,
                loop.update.state_dict(),
                self._gate_state(),
                steps=(lambda: self._log_steps(last)) if self.record_steps else None,
            )
        except OSError as e:  # disk full, a read-only directory: the labels are still in pending/
            e.add_note(f"committing iteration {last.iteration} failed; {self.pending_note(last.iteration)}")
            raise

    def _log_steps(self, record: IterationRecord) -> list[dict]:
        """Write ``record``'s collected steps to the session log (none for a record without them: a D_0 given as
        demonstrations, an iteration stopped or kept partial); every logged iteration's entry."""
        loop = self.loop
        if any(e["iteration"] == record.iteration for e in self.steps):
            return self.steps
        batch = loop.d0_rollout if record.iteration == 0 else record.rollout
        if batch is not None:
            first = self.steps[-1]["episodes"][1] if self.steps else 0
            rows = session_rows(batch, record.iteration, first, loop.observation_key, loop.action_key, loop.safety_keys)
            self.steps = [*self.steps, write_iteration(self.path, record.iteration, rows)]
        elif record.iteration == 0 and loop.d0_source == "kept":
            # every D_0 answer kept from a run killed while committing D_0: its steps are those it wrote whole, if
            # it did (they must hold exactly these labels); else the log says they were lost
            d0 = loop.buffer[0]
            self.steps = [
                *self.steps,
                adopt_iteration(self.path, 0, d0.get(loop.observation_key), d0.get(loop.action_key)),
            ]
        return self.steps

    def resume(self, keep_partial: bool, iterations: int | None = None) -> list[IterationRecord]:
        """The records of the last commit, the loop's data, policies and state restored from it; with
        ``keep_partial`` the interrupted iteration's labels on disk become that iteration's data (committed).
        ``iterations``: what the loop was asked to run (a checkpoint that holds more is refused)."""
        loop = self.loop
        state, buffer, rng = self.store.load()
        steps = state.get("steps")
        if self.record_steps and steps is None:
            raise ValueError(
                f"{self.path} was trained without record_steps: its steps so far were not logged, so the log "
                "cannot be started in a resumed run (train it on without record_steps, or start a new checkpoint_dir)"
            )
        where = self.store.latest() / "state.json"
        try:
            metas = state["records"]
            try:
                check_records(metas, buffer)
            except ValueError as e:
                raise ValueError(f"{where} disagrees with its data: {e}") from e
            policies = loop.restore(buffer, state["loop_state"], metas)
            loop.update.take_fit_seconds()  # the refits of a restore are no iteration's fitting time
            self._load_gate_state(rng)
            records = [
                IterationRecord(
                    **{k: m[k] for k in IterationRecord.COUNTS},
                    cumulative_labels=m["cumulative_labels"],
                    num_experts=m["num_experts"],
                    policy=pol,
                    **{k: m[k] for k in META if k in m},
                )
                for m, pol in zip(metas, policies)
            ]
        except (KeyError, TypeError, AttributeError, IndexError, RecursionError) as e:
            raise ValueError(f"{where} does not describe this loop's state: {type(e).__name__}: {e}") from e
        # every refusal above changed nothing on disk; from here the resume goes on, and tidies
        self.store.tidy()  # what an interrupted commit left, and the pending labels already committed
        self.steps = verify_steps(self.path, list(steps or []))  # a damaged entry is set aside (warned), not fatal
        tidy_steps(self.path, self.steps)  # steps of an iteration killed before its commit: it is run again
        i = records[-1].iteration + 1
        pending = self.pending(i) if keep_partial else None  # not read otherwise
        if pending is not None:  # the interrupted iteration's labels become its data
            records.append(loop.partial_record(i, records[-1], pending))
            self.commit(records)
        done = records[-1].iteration
        if iterations is not None and done > iterations:
            raise ValueError(
                f"{self.path} already holds iterations 0-{done}, more than iterations={iterations}: ask for at "
                f"least {done}"
            )
        if loop.progress:
            print(
                f"{loop.name}: resumed {self.path} after iteration {done} ({records[-1].cumulative_labels} labels kept)"
            )
        return records
