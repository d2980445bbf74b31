"""The session log: every step a loop collects — the robot's as well as the oracle's — kept on disk in the checkpoint
directory as TorchRL replay-buffer storage (``LazyMemmapStorage``), one directory per committed iteration.

``loop.train(..., checkpoint_dir=ck, record_steps=True)`` writes, with every commit, the steps of the iteration it
commits to ``ck/steps/iteration_0003/`` (a tensordict memmap directory, written under a temporary name and renamed),
and the commit's ``state.json`` lists them with the sha256 and size of every file: a kill loses no committed step,
a step directory no commit lists is removed on resume, one whose files are damaged is moved whole to
``ck/quarantine/steps/`` (:func:`verify_steps`), and the resumed run goes on writing the same log.
:func:`read_session` reads it back (every file verified first), :func:`session_buffer` as a ``ReplayBuffer``.

Columns (one row per collected step; flat names, the actions with the env's action shape):

======================  =====================================================================================
``observation``         the loop's observation (``observation_key``) at the step
``next_observation``    the observation after it
``action``              the executed action
``learner_action``      the learner's proposal (NaN where none was made: D_0, BC)
``oracle_action``       the oracle's answer where it was asked, NaN elsewhere
``queried``             the oracle was asked (bool)
``intervened``          the oracle's action was executed: the oracle drove this step (bool; LeRobot's
                        ``intervention``)
``labelled``            (observation, oracle action) became training data (bool)
``novelty``             the gate's score: a novelty gate's novelty, else MMD-IL's min_k MMD (NaN without a score)
``threshold``           the gate's threshold α in effect (0 for HG-DAgger and DAgger, which ask at every step;
                        NaN where no gate ran: D_0, BC)
``reward``              the env's reward
``done`` / ``terminated`` / ``truncated``  the env's flags after the step
``cut``                 the episode was cut by the end of the iteration's steps (neither flag set)
``<flag>``              each of the loop's ``safety_keys`` and the env's ``success`` where it has them (bool;
                        ``env_<flag>`` where the flag's name is one of these columns: the wheelchair's ``env_cut``)
``episode``             the episode's index in the session (from 0; an episode never spans iterations)
``frame``               the step's index in its episode (from 0)
``iteration``           the loop iteration (0: D_0, the oracle driving)
======================  =====================================================================================

What is not logged: a D_0 given as ``demonstrations=`` (no steps were collected), and an iteration ended by the
operator's "stop this run" or kept with ``keep_partial=True`` (its labels are kept, its steps were not whole); of a
D_0 completed with ``keep_partial=True``, only the fresh drive's steps (the kept answers are pairs). A D_0 whose
answers were all kept from a run killed while committing it is logged if that run had written its steps whole
(they must hold exactly those labels), else its entry says ``lost``. The log cannot be started in a resumed run.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, ReplayBuffer, RoundRobinWriter

from .keys import ALPHA, INTERVENED, LABELLED, LEARNER_ACTION, MMD, NOVELTY, ORACLE_ACTION, QUERIED
from .partition import extend_quietly
from .storage import read_regular, remove_path, sha256

__all__ = [
    "COLUMNS",
    "QUARANTINE",
    "STEPS",
    "adopt_iteration",
    "check_loggable",
    "flag_column",
    "read_session",
    "session_buffer",
    "session_gaps",
    "session_rows",
    "tidy_steps",
    "verify_steps",
    "write_iteration",
]

#: the session log's directory inside a checkpoint directory
STEPS = "steps"
#: where a resume moves what it finds damaged, inside a checkpoint directory (``quarantine/steps/iteration_0001``)
QUARANTINE = "quarantine"


def _flat(batch: TensorDictBase, key: NestedKey, n: int) -> torch.Tensor | None:
    value = batch.get(key, None)
    return None if value is None else value.reshape(n, *value.shape[batch.ndim :])


def _one(batch: TensorDictBase, key: NestedKey, n: int, dtype: torch.dtype, default) -> torch.Tensor:
    """One value per step (a trailing feature dimension of 1 dropped), ``default`` where ``batch`` has no ``key``."""
    value = _flat(batch, key, n)
    if value is None:
        return torch.full((n,), default, dtype=dtype)
    return value.reshape(n, -1)[:, 0].to(dtype)


def session_rows(
    batch: TensorDictBase,
    iteration: int,
    first_episode: int,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    flag_keys: tuple = (),
) -> TensorDict:
    """A collected batch (``[T]``, or ``[*workers_or_envs, T]``: each leading index one stream of steps) as log rows,
    streams one after the other; episodes numbered from ``first_episode``, a new one at each stream's start and after
    every ``done``. A batch without the gate's keys (``queried``) was driven by the oracle (D_0, BC)."""
    if batch.ndim == 0:
        raise ValueError("batch must have a time dimension")
    T = batch.shape[-1]
    n = batch.numel()
    action = _flat(batch, action_key, n)
    done = _one(batch, ("next", "done"), n, torch.bool, False)
    driven_by_oracle = batch.get(QUERIED, None) is None
    starts = torch.zeros(n, dtype=torch.bool)
    starts[::T] = True  # each stream starts an episode (every iteration's collection resets its envs)
    starts[1:] |= done[:-1]
    episode = first_episode + starts.cumsum(0) - 1
    begin = torch.nonzero(starts).squeeze(-1)
    frame = torch.arange(n) - begin[episode - first_episode]
    ends = torch.roll(starts, -1)
    ends[-1] = True
    # a novelty gate's score, else the mixture's MMD (a RobotGatedDAgger batch carries the mixture key as NaN)
    novelty = _one(batch, NOVELTY if batch.get(NOVELTY, None) is not None else MMD, n, torch.float32, float("nan"))
    oracle_action = _flat(batch, ORACLE_ACTION, n)
    learner_action = None if driven_by_oracle else _flat(batch, LEARNER_ACTION, n)

    def gate(key: NestedKey) -> torch.Tensor:  # a gate's flag; all True where the oracle drove every step
        return torch.ones(n, dtype=torch.bool) if driven_by_oracle else _one(batch, key, n, torch.bool, False)

    rows = {
        "observation": _flat(batch, observation_key, n),
        "next_observation": _flat(batch, unravel_key(("next", observation_key)), n),
        "action": action,
        "learner_action": torch.full_like(action, float("nan")) if learner_action is None else learner_action,
        "oracle_action": action if oracle_action is None else oracle_action,
        "queried": gate(QUERIED),
        "intervened": gate(INTERVENED),
        "labelled": gate(LABELLED),
        "novelty": novelty,
        "threshold": _one(batch, ALPHA, n, torch.float32, float("nan")),
        "reward": _one(batch, ("next", "reward"), n, torch.float32, float("nan")),
        "done": done,
        "terminated": _one(batch, ("next", "terminated"), n, torch.bool, False),
        "truncated": _one(batch, ("next", "truncated"), n, torch.bool, False),
        "cut": ends & ~done,
        "episode": episode.to(torch.int64),
        "frame": frame.to(torch.int64),
        "iteration": torch.full((n,), int(iteration), dtype=torch.int64),
    }
    for key in flag_keys:
        rows[flag_column(key)] = _one(batch, unravel_key(("next", key)), n, torch.bool, False)
    if ("next", "success") in batch.keys(True) and "success" not in rows:
        rows["success"] = _one(batch, ("next", "success"), n, torch.bool, False)
    return TensorDict(rows, batch_size=[n])


#: the log's own columns (a flag column must not take one of these names)
COLUMNS = (
    "observation", "next_observation", "action", "learner_action", "oracle_action", "queried", "intervened",
    "labelled", "novelty", "threshold", "reward", "done", "terminated", "truncated", "cut", "episode", "frame",
    "iteration", "success",
)  # fmt: skip


def flag_column(key: NestedKey) -> str:
    """The log's column of a flag key: its name (a nested key's parts joined with ``_``), or ``env_<name>`` where the
    name is one of the log's own :data:`COLUMNS` (the wheelchair's ``cut``, the operator's cut before a collision,
    is ``env_cut``: the log's ``cut`` is the iteration's end); ``success`` stays ``success``."""
    name = key if isinstance(key, str) else "_".join(key)
    return f"env_{name}" if name in COLUMNS and name != "success" else name


def check_loggable(env, flag_keys: tuple) -> None:
    """Before the oracle is asked anything: one reward per step, and no two flags logged as one column
    (``ValueError`` naming them)."""
    columns: dict[str, NestedKey] = {}
    for key in flag_keys:
        column = flag_column(key)
        if column in columns and columns[column] != key:
            raise ValueError(f"safety_keys: {columns[column]!r} and {key!r} would both be logged as {column!r}")
        columns[column] = key
    reward = env.full_reward_spec
    for key in reward.keys(True, True):
        per_step = reward[key].shape[len(env.batch_size) :].numel()
        if per_step != 1:
            raise ValueError(
                f"record_steps: the env's reward {key!r} has {per_step} values per step; the log keeps one"
            )


# ---------------------------------------------------------------------------------------------- on disk
def _files(d: Path) -> dict:
    """``{relative path: {sha256, size}}`` of every file under ``d`` (a tensordict memmap directory)."""
    out = {}
    for root, _, names in os.walk(d):
        for name in sorted(names):
            f = Path(root) / name
            data = read_regular(f)
            out[str(f.relative_to(d))] = {"sha256": sha256(data), "size": len(data)}
    return out


def _fsync_tree(d: Path) -> None:
    """Every file under ``d``, and the directories, flushed to the disk (the memmaps are written without it)."""
    for root, _dirs, names in os.walk(d):
        for name in names:
            fd = os.open(Path(root) / name, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        fd = os.open(root, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_iteration(checkpoint_dir: str | Path, iteration: int, rows: TensorDictBase) -> dict:
    """Write one iteration's rows to ``<checkpoint_dir>/steps/iteration_XXXX/`` through a TorchRL replay buffer
    with a ``LazyMemmapStorage`` in a fresh temporary directory, flushed to the disk, then renamed there (a
    previous, uncommitted attempt at that iteration replaced); returns the entry the commit lists: iteration, rows,
    episodes, files."""
    steps = Path(checkpoint_dir) / STEPS
    steps.mkdir(parents=True, exist_ok=True)
    name = f"iteration_{int(iteration):04d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=steps))
    try:
        rb = ReplayBuffer(storage=LazyMemmapStorage(rows.shape[0], scratch_dir=tmp / "rows"), batch_size=None)
        extend_quietly(rb, rows)
        del rb  # the memmaps closed before they are read back and renamed
        _fsync_tree(tmp / "rows")
        files = _files(tmp / "rows")
        if odd := [n for n in files if not _readable_kind(n)]:  # found now, not when a resume reads the log
            raise ValueError(f"the step log's storage wrote {odd}: only .memmap and meta.json files are read back")
        final = steps / name
        if final.exists() or final.is_symlink():
            remove_path(final)
        os.replace(tmp / "rows", final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    first = int(rows["episode"][0]) if rows.shape[0] else 0
    last = int(rows["episode"][-1]) + 1 if rows.shape[0] else first
    return {"iteration": int(iteration), "rows": int(rows.shape[0]), "episodes": [first, last], "files": files}


def adopt_iteration(
    checkpoint_dir: str | Path, iteration: int, observations: torch.Tensor, labels: torch.Tensor
) -> dict:
    """The entry of a step directory written whole by a run killed before it committed, if its labelled rows are
    exactly ``(observations, labels)`` (the answers the resume kept); else an entry saying the steps were lost."""
    d = Path(checkpoint_dir) / STEPS / f"iteration_{int(iteration):04d}"
    lost = {"iteration": int(iteration), "rows": 0, "episodes": [0, 0], "files": {}, "lost": True}
    if d.is_symlink() or not d.is_dir():
        return lost
    try:
        files = _files(d)  # read once: the kinds checked here, the digests kept for the entry
        if not all(_readable_kind(n) for n in files):
            return lost
        rows = TensorDict.load_memmap(d).clone()
    except (ValueError, OSError, RuntimeError, KeyError):
        return lost
    labelled = rows[rows["labelled"]]
    if not (
        labelled.shape[0] == observations.shape[0]
        and torch.equal(labelled["observation"], observations)
        and torch.equal(labelled["oracle_action"], labels)
    ):
        return lost
    first, last = int(rows["episode"][0]), int(rows["episode"][-1]) + 1
    return {"iteration": int(iteration), "rows": int(rows.shape[0]), "episodes": [first, last], "files": files}


def tidy_steps(checkpoint_dir: str | Path, entries: list[dict]) -> None:
    """Remove the step directories no commit lists (written by an iteration killed before its commit) and the
    temporary ones an interrupted write left; nothing else in ``steps/`` is touched."""
    steps = Path(checkpoint_dir) / STEPS
    if not steps.is_dir() or steps.is_symlink():
        return
    listed = {f"iteration_{e['iteration']:04d}" for e in entries if not e.get("lost")}
    for d in steps.iterdir():
        ours = d.name.startswith("iteration_") or d.name.startswith(".iteration_")
        if ours and d.name not in listed:
            with contextlib.suppress(OSError):
                remove_path(d)


def verify_steps(checkpoint_dir: str | Path, entries: list[dict]) -> list[dict]:
    """Every logged iteration's files against its entry; returns the entries with each damaged one marked ``lost``:
    its directory is moved, whole, to ``<checkpoint_dir>/quarantine/steps/`` (the oracle answers that were asked but
    did not become labels live only there) and a warning names both. The log is a by-product, so a damaged step file
    never keeps a run's labels from being resumed. A file its commit does not list is not damage (it is never read)."""
    out = []
    for e in entries:
        if not e.get("lost"):
            d = Path(checkpoint_dir) / STEPS / f"iteration_{int(e['iteration']):04d}"
            try:
                _verified(d, e["files"])
            except (ValueError, OSError) as err:
                aside = _set_aside(Path(checkpoint_dir), d)
                where = f"set aside in {aside}" if aside is not None else "nothing there to set aside"
                warnings.warn(
                    f"the session log's steps of iteration {e['iteration']} are damaged and left out of the log "
                    f"({where}): {err}",
                    stacklevel=2,
                )
                e = {**e, "rows": 0, "files": {}, "lost": True, "damaged": str(err)}
                if aside is not None:
                    e["set_aside"] = str(aside.relative_to(checkpoint_dir))
        out.append(e)
    return out


def _set_aside(checkpoint_dir: Path, d: Path) -> Path | None:
    """Move the step directory ``d`` to ``quarantine/steps/`` under a name not taken yet (``iteration_0001``,
    ``iteration_0001.2``, ...); None if there is nothing to move (missing, or a symlink: removed, never followed)."""
    aside = checkpoint_dir / QUARANTINE / STEPS
    for planted in (checkpoint_dir / QUARANTINE, aside):
        if planted.is_symlink() or (planted.exists() and not planted.is_dir()):
            raise ValueError(f"{planted} is not a directory: a checkpoint writes its own (remove it)")
    if d.is_symlink():
        d.unlink()
        return None
    if not d.exists():  # set aside by a resume that died before its commit said so: point to it
        earlier = sorted(aside.glob(f"{d.name}*")) if aside.is_dir() else []
        return earlier[-1] if earlier else None
    aside.mkdir(parents=True, exist_ok=True)
    target, n = aside / d.name, 1
    while target.exists() or target.is_symlink():
        n += 1
        target = aside / f"{d.name}.{n}"
    os.replace(d, target)
    return target


def _verified(d: Path, files: dict) -> None:
    """The files ``files`` lists are in ``d`` as the commit wrote them (sha256 and size); a file it does not list is
    left alone (never read: the memmap directory's ``meta.json`` names what is read)."""
    if d.is_symlink() or not d.is_dir():
        raise ValueError(f"{d} is missing (or a symlink): the session log's steps of a committed iteration")
    for name, entry in files.items():
        relative = Path(name)
        if relative.is_absolute() or ".." in relative.parts:
            raise ValueError(f"the commit lists {name!r} in {d}: not a file inside it")
        if not _readable_kind(name):
            raise ValueError(f"{d / name} is not a memmap or meta.json file: it is not read")
        try:
            data = read_regular(d / name)
        except ValueError as err:
            raise ValueError(f"{d} lacks {[name]}, which its commit lists ({err})") from None
        if {"sha256": sha256(data), "size": len(data)} != entry:
            raise ValueError(f"{d / name} does not match its sha256 and size in the commit (altered or truncated)")


def _readable_kind(name: str) -> bool:
    return name.endswith(".memmap") or name.endswith("meta.json")


def _log_entries(checkpoint_dir: str | Path) -> tuple[dict, list[dict]]:
    from .checkpoint import Checkpoint

    if not Path(checkpoint_dir).is_dir():
        raise ValueError(f"checkpoint_dir={str(checkpoint_dir)!r} does not exist (or is not a directory)")
    ck = Checkpoint(checkpoint_dir, {})
    if not ck.exists():
        raise ValueError(f"{checkpoint_dir} holds no committed checkpoint (no LATEST)")
    state = ck.read_state()
    entries = state.get("steps")
    if entries is None:
        raise ValueError(
            f"{checkpoint_dir} has no session log: train with record_steps=True (and this checkpoint_dir) to keep one"
        )
    return state, entries


def session_gaps(checkpoint_dir: str | Path) -> dict[int, str]:
    """The committed iterations whose steps the session log of ``checkpoint_dir`` does not hold, each with why:
    damaged (and where its files were set aside), lost (a D_0 killed while its steps were written), or not logged
    (a D_0 given as ``demonstrations=``, an iteration stopped by the operator or kept with ``keep_partial``)."""
    return {i: why for i, (_, why) in _gaps(checkpoint_dir, *_log_entries(checkpoint_dir)).items()}


def _gaps(checkpoint_dir: str | Path, state: dict, entries: list[dict]) -> dict[int, tuple[str, str]]:
    """:func:`session_gaps` of the commit ``state`` (its log ``entries``), with each gap's kind: ``"not logged"``,
    ``"damaged"`` or ``"lost"``."""
    by_iteration = {e["iteration"]: e for e in entries}  # (integers: the commit's entries are checked on read)
    gaps = {}
    for record in state["records"]:
        i = record.get("iteration") if isinstance(record, dict) else None
        e = by_iteration.get(i)
        if not isinstance(i, int) or (e is not None and not e.get("lost")):
            continue
        if e is None:
            gaps[i] = (
                "not logged",
                "not logged (a D_0 given as demonstrations=, or an iteration stopped or kept partial)",
            )
        elif "damaged" in e:
            where = f"; its files are in {Path(checkpoint_dir) / e['set_aside']}" if e.get("set_aside") else ""
            gaps[i] = ("damaged", f"damaged and left out on a resume ({e['damaged']}){where}")
        else:
            gaps[i] = ("lost", "lost (the run was killed while its steps were written)")
    return gaps


def read_session(checkpoint_dir: str | Path) -> TensorDict:
    """Every logged step of the run in ``checkpoint_dir`` (its last commit), in order, as one TensorDict in memory;
    every file checked against the commit first (``ValueError`` naming it). Iterations whose steps were damaged or
    lost are named in a warning (:func:`session_gaps` says which and why)."""
    state, entries = _log_entries(checkpoint_dir)
    if missing := {i: why for i, (kind, why) in _gaps(checkpoint_dir, state, entries).items() if kind != "not logged"}:
        warnings.warn(
            f"the session log of {checkpoint_dir} lacks the steps of iterations {sorted(missing)}: "
            + "; ".join(f"{i}: {why}" for i, why in sorted(missing.items())),
            stacklevel=2,
        )
    entries = [e for e in entries if e["rows"]]  # a lost entry holds none
    if not entries:
        raise ValueError(
            f"the session log of {checkpoint_dir} is empty: no step was collected yet (a D_0 given as "
            "demonstrations= is not logged)"
        )
    parts = []
    for e in entries:
        d = Path(checkpoint_dir) / STEPS / f"iteration_{int(e['iteration']):04d}"
        _verified(d, e["files"])
        rows = TensorDict.load_memmap(d)
        if rows.shape[0] != e["rows"]:
            raise ValueError(f"{d} holds {rows.shape[0]} rows, its commit says {e['rows']}")
        parts.append(rows.clone())  # in memory: the files stay the checkpoint's
    return torch.cat(parts) if len(parts) > 1 else parts[0]


def session_buffer(checkpoint_dir: str | Path, scratch_dir: str | Path | None = None) -> ReplayBuffer:
    """:func:`read_session` as a TorchRL ``ReplayBuffer`` (``LazyMemmapStorage`` in ``scratch_dir`` if given, else
    in memory), rows in session order: ``buffer[:]`` is the whole log, ``buffer.sample(n)`` draws steps. The log is
    read into memory first (``scratch_dir`` keeps the buffer's own copy on disk, not the reading). Its length and
    cursor are this process's (``compilable=True``: a forked child's writes stay in the child)."""
    rows = read_session(checkpoint_dir)
    storage = (
        LazyMemmapStorage(rows.shape[0], scratch_dir=scratch_dir, compilable=True)
        if scratch_dir is not None
        else LazyTensorStorage(rows.shape[0], compilable=True)
    )
    rb = ReplayBuffer(storage=storage, writer=RoundRobinWriter(compilable=True), batch_size=None)
    extend_quietly(rb, rows)
    return rb
