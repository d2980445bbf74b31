"""A session's steps as a dataset other libraries read, and such a dataset back as D_0.

    python -m torchrl_mmdil.export CKPT --format lerobot|minari --out DIR [--dataset-id ID] [--fps 10]

writes the session log of the checkpoint directory ``CKPT`` (``train(..., record_steps=True)``;
``torchrl_mmdil.session``) as a dataset under ``DIR``:

- ``--format lerobot``: the LeRobot dataset ``DIR/<dataset id>`` (default ``torchrl_mmdil/session``; LeRobot's
  on-disk format v3.0, written with pyarrow: ``torchrl_mmdil.lerobot_format`` says what is in it). Read it with
  lerobot's ``LeRobotDataset(<id>, root=DIR/<id>)``, with torchrl's ``LeRobotExperienceReplay(<id>)`` once it is on
  the Hugging Face hub (or in its cache), or with :func:`~torchrl_mmdil.lerobot_format.read_lerobot`. Needs the
  ``[lerobot]`` extra.
- ``--format minari``: the Minari dataset ``DIR/<dataset id>`` (default ``torchrl_mmdil/session-v0``),
  one Minari episode per episode of the session: ``observations`` (the episode's observations and the one after
  its last step), ``actions`` (the executed actions), ``rewards``, ``terminations``, ``truncations`` (the env's, or
  the iteration's end for an episode it cut), and every other column of the log as step data in ``infos``
  (``oracle_action``, ``learner_action``, ``queried``, ``intervened``, ``labelled``, ``novelty``, ``threshold``,
  the flags, ``episode``, ``frame``, ``iteration``; one value per observation, the last one a filler: False, NaN or
  -1). Read it with ``minari.load_dataset`` (``MINARI_DATASETS_PATH=DIR``) or ``minari.MinariDataset(DIR/<id>/data)``
  (torchrl 0.15's ``MinariExperienceReplay(<id>, load_from_local_minari=True)`` finds every step and column but
  returns zeros: it fills its storage with ``memmap_like``, which copies no content). The dataset has no env spec
  (the spaces are unbounded boxes of the logged shapes), so ``recover_environment`` is not available. Needs the
  ``[minari]`` extra.

:func:`demonstrations_from` reads a LeRobot dataset (its directory, lerobot's ``LeRobotDataset`` or torchrl's
``LeRobotExperienceReplay``: ``observation.state`` and ``action``) or a Minari dataset (a ``MinariDataset`` or its
directory) as (observation, action) pairs for ``train(demonstrations=...)``; for a dataset exported here, the pairs
are the session's labels (the oracle's answers where they became data), not the executed actions.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from tensordict import NestedKey, TensorDict

from ._checks import is_integer
from .lerobot_format import (
    DEFAULT_REPO_ID,
    check_name_lengths,
    check_repo_id,
    is_lerobot_dir,
    read_lerobot,
    read_table,
    require_arrow,
    write_lerobot,
)
from .session import read_session, session_gaps

__all__ = ["FORMATS", "demonstrations_from", "export", "to_lerobot", "to_minari"]

FORMATS = ("lerobot", "minari")
DEFAULT_ID = "torchrl_mmdil/session-v0"
#: the ``algorithm_name`` a dataset written by :func:`to_minari` carries (how :func:`demonstrations_from` knows one)
ALGORITHM = "torchrl_mmdil session log"
#: the log's columns that are Minari's own fields; every other column is step data (infos)
_OWN = ("observation", "next_observation", "action", "reward", "terminated", "truncated", "done")
_EXTRA = "pip install 'torchrl-mmdil[minari]'"


def _minari(purpose: str = "exporting to Minari"):
    try:
        import minari
    except ImportError as e:
        raise ImportError(f"{purpose} needs minari: {_EXTRA}") from e
    return minari


@contextlib.contextmanager
def _datasets_root(root: Path):
    """Minari writes and finds datasets under ``MINARI_DATASETS_PATH``: set for the block, restored after."""
    before = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = before


def _filler(column: torch.Tensor) -> torch.Tensor:
    """The value after an episode's last step in a step-data column (Minari keeps one per observation)."""
    shape = (1, *column.shape[1:])
    if column.dtype == torch.bool:
        return torch.zeros(shape, dtype=torch.bool)
    if column.is_floating_point():
        return torch.full(shape, float("nan"), dtype=column.dtype)
    return torch.full(shape, -1, dtype=column.dtype)


def _box(example: torch.Tensor):
    import gymnasium as gym

    return gym.spaces.Box(-np.inf, np.inf, tuple(example.shape[1:]), np.dtype(str(example.dtype).split(".")[-1]))


def _check_out(out, dataset_id: str) -> tuple[Path, Path]:
    """``out`` (absolute: Minari finds datasets through an environment variable) and the dataset's directory under
    it; ``ValueError`` if ``out`` is not a path, is a file, or already holds the dataset."""
    if not isinstance(out, (str, os.PathLike)):
        raise ValueError(f"out must be a path (the datasets' root directory), got {type(out).__name__}")
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise ValueError(f"out={str(out)!r} is not a directory: export writes the dataset under it")
    target = out / dataset_id
    if target.exists() or target.is_symlink():
        raise ValueError(f"{target} exists: export writes a new dataset (remove it, or give another --out)")
    return out, target


def _make(directory: Path) -> list[Path]:
    """Create ``directory`` and its missing parents; returns those it created, deepest first (what
    :func:`_unmake` removes again when the export fails)."""
    created, d = [], directory
    while not d.exists() and d != d.parent:
        created.append(d)
        d = d.parent
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"out: {str(directory)!r} cannot be created: {e}") from e
    return created


def _unmake(created: list[Path]) -> None:
    """Remove the directories :func:`_make` created, if they are still empty (a failed export leaves no trace)."""
    for d in created:
        with contextlib.suppress(OSError):
            d.rmdir()


#: what a Minari dataset needs on disk beyond its arrays' bytes (HDF5's metadata and chunk index, metadata.json)
_MINARI_OVERHEAD_BYTES = 4 << 20


def _check_space(out: Path, rows) -> None:
    """Refuse, before anything is written, an ``out`` whose file system has less room than the dataset needs (h5py
    can crash the process on a full disk instead of raising)."""
    need = sum(v.numel() * v.element_size() for v in rows.values(True, True)) * 2 + _MINARI_OVERHEAD_BYTES
    d = out
    while not d.exists() and d != d.parent:
        d = d.parent
    free = shutil.disk_usage(d).free
    if free < need:
        raise ValueError(
            f"out: {str(out)!r} has {free / 1e6:.1f} MB free; the Minari dataset needs about {need / 1e6:.1f} MB "
            "(free some space, or give another --out); nothing was written"
        )


def to_minari(checkpoint_dir: str | Path, out: str | Path, dataset_id: str = DEFAULT_ID):
    """Write the session log of ``checkpoint_dir`` as the Minari dataset ``out/<dataset_id>``; returns the
    ``minari.MinariDataset``. Refused, before anything is written: a checkpoint without a session log, a dataset
    directory that exists, minari missing (the message names the extra)."""
    minari = _minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:  # checked before anything is written: a malformed id made minari fail after creating its directory
        version = parse_dataset_id(dataset_id)[2]
    except (ValueError, TypeError):
        version = None
    if not isinstance(dataset_id, str) or version is None:
        raise ValueError(
            f"dataset_id must be a Minari dataset id, (namespace/)name-v<version> (e.g. {DEFAULT_ID}), "
            f"got {dataset_id!r}"
        )
    check_name_lengths(dataset_id)
    out, target = _check_out(out, dataset_id)
    rows = read_session(checkpoint_dir)
    _check_space(out, rows)
    from minari.data_collector import EpisodeBuffer

    lengths = torch.unique_consecutive(rows["episode"], return_counts=True)[1].tolist()
    extra = [k for k in rows.keys() if k not in _OWN]
    buffers = []
    for e, ep in enumerate(rows.split(lengths)):
        infos = {k: torch.cat([ep[k], _filler(ep[k])]).numpy() for k in extra}
        buffers.append(
            EpisodeBuffer(
                id=e,
                observations=torch.cat([ep["observation"], ep["next_observation"][-1:]]).numpy(),
                actions=ep["action"].numpy(),
                rewards=ep["reward"].double().tolist(),
                terminations=ep["terminated"].tolist(),
                truncations=(ep["truncated"] | ep["cut"]).tolist(),
                infos=infos,
            )
        )
    created = _make(target.parent)
    # written under a temporary datasets root beside the target (same file system), then renamed into place: a
    # failure part way (a full disk) leaves no half dataset to block the next try
    scratch = Path(tempfile.mkdtemp(prefix=".minari-export-", dir=out))
    try:
        with _datasets_root(scratch), warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*(is set to None|env_spec is None)", category=UserWarning)
            minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                observation_space=_box(rows["observation"]),
                action_space=_box(rows["action"]),
                algorithm_name=ALGORITHM,
                description=f"every step of a torchrl_mmdil session (checkpoint {Path(checkpoint_dir).name!r})"
                + _gaps_said(session_gaps(checkpoint_dir)),
            )
        os.rename(scratch / dataset_id, target)
    except BaseException:
        shutil.rmtree(scratch, ignore_errors=True)  # first: it lies in out, which _unmake removes if it made it
        _unmake(created)
        raise
    shutil.rmtree(scratch, ignore_errors=True)
    with _datasets_root(out):
        return minari.load_dataset(dataset_id)


def _gaps_said(gaps: dict[int, str]) -> str:
    """What a dataset's description says of the committed iterations its steps lack (nothing when none)."""
    if not gaps:
        return ""
    return "; iterations without steps: " + "; ".join(f"{i}: {why}" for i, why in sorted(gaps.items()))


def to_lerobot(
    checkpoint_dir: str | Path,
    out: str | Path,
    dataset_id: str = DEFAULT_REPO_ID,
    *,
    fps: int = 10,
    task: str = "torchrl_mmdil session",
    robot_type: str | None = None,
) -> Path:
    """Write the session log of ``checkpoint_dir`` as the LeRobot dataset ``out/<dataset_id>`` (LeRobot's layout of
    ``HF_LEROBOT_HOME``: ``LeRobotDataset(dataset_id, root=out/dataset_id)`` reads it; the columns:
    ``torchrl_mmdil.lerobot_format``); returns its directory. ``fps`` gives the ``timestamp`` column (``frame /
    fps``; this library's envs step at 10 Hz), ``task`` every frame's task. Refused, before anything is written: a
    malformed id, a bad ``fps`` or ``task``, an ``out`` that is a file, a dataset directory that exists, a checkpoint
    without a session log, pyarrow / pandas missing (the message names the extra)."""
    require_arrow("exporting to LeRobot")
    check_repo_id(dataset_id)
    if not is_integer(fps) or fps < 1:
        raise ValueError(f"fps must be a positive int (LeRobot's frames per second), got {fps!r}")
    if not isinstance(task, str) or not task.strip():
        raise ValueError(f"task must be a non-empty string (every frame's task), got {task!r}")
    if robot_type is not None and (not isinstance(robot_type, str) or not robot_type.strip()):
        raise ValueError(f"robot_type must be a non-empty string or None, got {robot_type!r}")
    _, target = _check_out(out, dataset_id)
    rows = read_session(checkpoint_dir)
    created = _make(target.parent)
    try:
        gaps = {str(i): why for i, why in session_gaps(checkpoint_dir).items()}
        return write_lerobot(rows, target, fps=int(fps), task=task, robot_type=robot_type, gaps=gaps)
    except BaseException:  # write_lerobot removed its own files; the namespace directory made for it goes too
        _unmake(created)
        raise


def export(checkpoint_dir: str | Path, out: str | Path, format: str = "minari", **options):
    """:func:`to_lerobot` or :func:`to_minari` by name (``format`` one of :data:`FORMATS`)."""
    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    return (to_lerobot if format == "lerobot" else to_minari)(checkpoint_dir, out, **options)


def _as_minari(dataset):
    if isinstance(dataset, (str, os.PathLike)):  # checked before minari is imported: a mistyped path is named so
        path = Path(dataset)
        data = path / "data" if (path / "data").is_dir() else path
        if not (data / "metadata.json").is_file():
            raise ValueError(
                f"demonstrations={str(dataset)!r} is not a LeRobot (meta/info.json) or Minari (data/metadata.json) "
                f"dataset directory{_held_datasets(path)}"
            )
        return _minari("demonstrations= from a Minari dataset").MinariDataset(data)
    minari = _minari("demonstrations= from a Minari dataset")
    if not isinstance(dataset, minari.MinariDataset):
        raise ValueError(
            "demonstrations_from: dataset must be a LeRobot or Minari dataset (the object or its directory), got "
            f"{type(dataset).__name__}"
        )
    return dataset


def _held_datasets(path: Path) -> str:
    """A hint for a directory given where a dataset's is meant: the datasets export wrote under it (``--out``)."""
    if not path.is_dir():
        return ""
    found = sorted(
        str(p.parent.parent.relative_to(path))
        for p in (*path.glob("*/*/meta/info.json"), *path.glob("*/*/data/metadata.json"))
    )
    if not found:
        return ""
    return f"; it holds the dataset {', '.join(found)}: give {str(path / found[0])!r}"


def _lerobot_object(dataset):
    """``dataset`` if it is torchrl's ``LeRobotExperienceReplay`` or lerobot's ``LeRobotDataset`` (lerobot
    consulted only if it is imported already), else None."""
    from torchrl.data.datasets import LeRobotExperienceReplay

    lerobot = sys.modules.get("lerobot.datasets.lerobot_dataset")
    if isinstance(dataset, LeRobotExperienceReplay) or (
        lerobot is not None and isinstance(dataset, lerobot.LeRobotDataset)
    ):
        return dataset
    return None


def _lerobot_columns(dataset) -> tuple[dict[str, torch.Tensor], str]:
    """A LeRobot dataset's state columns (``[N, d]``, LeRobot's names) and the name to give it in messages."""
    if isinstance(dataset, (str, os.PathLike)):
        return dict(read_lerobot(dataset).items()), repr(str(dataset))
    if hasattr(dataset, "hf_dataset"):  # lerobot's LeRobotDataset: its frames (an episodes= subset: those)
        if hasattr(dataset, "_ensure_hf_dataset_loaded"):
            dataset._ensure_hf_dataset_loaded()
        table = dataset.hf_dataset.with_format("arrow")[:]
        return dict(read_table(table, dataset.meta.features).items()), repr(dataset.repo_id)
    data = dataset[:]  # torchrl's LeRobotExperienceReplay: its storage (nested keys; a (1,)-feature as a scalar)
    columns = {".".join(k) if isinstance(k, tuple) else k: v for k, v in data.items(True, True)}
    columns = {k: v.unsqueeze(-1) if v.ndim == 1 else v for k, v in columns.items() if isinstance(v, torch.Tensor)}
    return columns, repr(dataset.repo_id)


def _lerobot_demonstrations(dataset) -> tuple[torch.Tensor, torch.Tensor]:
    columns, name = _lerobot_columns(dataset)
    for need in ("observation.state", "action"):
        if need not in columns:
            raise ValueError(
                f"demonstrations: the LeRobot dataset {name} has no {need!r} column (columns read: "
                f"{sorted(columns)}; images, videos and features of more than one dimension are not read); D_0 is "
                "read from state observations and actions"
            )
    obs, act = columns["observation.state"], columns["action"]
    if "labelled" in columns and "oracle_action" in columns:  # a session log exported here: its labels are D_0
        keep = columns["labelled"].reshape(-1).bool()
        obs, act = obs[keep], columns["oracle_action"][keep]
    if obs.shape[0] == 0:
        raise ValueError(f"demonstrations: the LeRobot dataset {name} holds no step")
    return obs, act


def _minari_demonstrations(dataset) -> tuple[torch.Tensor, torch.Tensor]:
    ds = _as_minari(dataset)
    session = ds.storage.metadata.get("algorithm_name") == ALGORITHM  # to_minari wrote it: its labels are D_0
    obs, act = [], []
    for episode in ds.iterate_episodes():
        if not isinstance(episode.observations, np.ndarray) or not isinstance(episode.actions, np.ndarray):
            raise ValueError(
                f"demonstrations: the Minari dataset {ds.spec.dataset_id!r} has structured (Dict / Tuple) observations "
                "or actions; D_0 needs one observation and one action array per step (flatten them first)"
            )
        o = torch.as_tensor(episode.observations)[:-1]
        infos = episode.infos or {}
        if session and "labelled" in infos and "oracle_action" in infos:
            keep = torch.as_tensor(np.asarray(infos["labelled"]))[:-1].bool()
            o, a = o[keep], torch.as_tensor(np.asarray(infos["oracle_action"]))[:-1][keep]
        else:
            a = torch.as_tensor(np.asarray(episode.actions))
        obs.append(o)
        act.append(a)
    if not obs or sum(o.shape[0] for o in obs) == 0:
        raise ValueError(f"demonstrations: the Minari dataset {ds.spec.dataset_id!r} holds no step")
    return torch.cat(obs), torch.cat(act)


def demonstrations_from(
    dataset, observation_key: NestedKey = "observation", action_key: NestedKey = "action"
) -> TensorDict:
    """A LeRobot dataset (its directory, lerobot's ``LeRobotDataset``, torchrl's ``LeRobotExperienceReplay``) or a
    Minari dataset (a ``MinariDataset``, or its directory) as flat (observation, action) pairs under the loop's
    keys: LeRobot's ``observation.state`` and ``action`` columns, Minari's observations (each episode's but the last)
    and actions — or, for a dataset exported here, the labelled steps with the oracle's answers (the session's
    labels: a LeRobot dataset with ``labelled`` and ``oracle_action`` columns, a Minari dataset :func:`to_minari`
    wrote)."""
    if _lerobot_object(dataset) is not None or (isinstance(dataset, (str, os.PathLike)) and is_lerobot_dir(dataset)):
        o, a = _lerobot_demonstrations(dataset)
    else:
        o, a = _minari_demonstrations(dataset)
    return TensorDict({observation_key: o, action_key: a}, batch_size=[o.shape[0]])


def is_dataset(demonstrations) -> bool:
    """Whether ``demonstrations`` is something :func:`demonstrations_from` reads: a path (checked there: a LeRobot
    or Minari dataset's directory), a ``LeRobotExperienceReplay``, or a ``LeRobotDataset`` / ``MinariDataset``
    (lerobot and minari consulted only if they are imported already)."""
    if isinstance(demonstrations, (str, os.PathLike)) or _lerobot_object(demonstrations) is not None:
        return True
    minari = sys.modules.get("minari")
    return minari is not None and isinstance(demonstrations, minari.MinariDataset)


def _positive_int(text: str) -> int:
    if not text.strip().isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be a positive int, got {text!r}")
    return int(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_mmdil.export", description="Write a session log (record_steps=True) as a dataset."
    )
    parser.add_argument("checkpoint_dir", help="the checkpoint directory of a run trained with record_steps=True")
    parser.add_argument("--format", required=True, help=f"one of {', '.join(FORMATS)}")
    parser.add_argument("--out", required=True, help="the datasets' root directory (Minari: MINARI_DATASETS_PATH)")
    parser.add_argument(
        "--dataset-id",
        help=f"the dataset's id: LeRobot's namespace/name (default {DEFAULT_REPO_ID}), Minari's namespace/name-v0 "
        f"(default {DEFAULT_ID})",
    )
    parser.add_argument("--fps", type=_positive_int, help="LeRobot's frames per second (default 10)")
    args = parser.parse_args(argv)
    if args.format not in FORMATS:
        parser.exit(2, f"--format must be one of {', '.join(FORMATS)}, got {args.format!r}\n")
    if args.dataset_id is not None and not args.dataset_id.strip():
        parser.exit(2, "--dataset-id must not be empty (leave it out for the default)\n")
    if args.fps is not None and args.format != "lerobot":
        parser.exit(2, "--fps is LeRobot's (the timestamp column): --format minari has no use for it\n")
    dataset_id = args.dataset_id or (DEFAULT_REPO_ID if args.format == "lerobot" else DEFAULT_ID)
    options = {"dataset_id": dataset_id, **({"fps": args.fps or 10} if args.format == "lerobot" else {})}
    failed = None
    with warnings.catch_warnings(record=True) as notes:
        warnings.simplefilter("always", UserWarning)
        try:
            ds = export(args.checkpoint_dir, args.out, args.format, **options)
        except (ValueError, ImportError) as e:
            failed = (2, f"{e}")
        except OSError as e:  # a full disk, a read-only directory: one line, and nothing was left behind
            failed = (1, f"the export failed and left nothing behind: {e}")
    for note in notes:  # what the log's reader warned of (the iterations it lacks), one line each
        if issubclass(note.category, UserWarning):
            print(f"note: {note.message}", file=sys.stderr)
    if failed is not None:
        parser.exit(failed[0], failed[1] + "\n")
    if args.format == "lerobot":
        info = json.loads((ds / "meta" / "info.json").read_text())
        episodes, steps = info["total_episodes"], info["total_frames"]
    else:
        episodes, steps = ds.total_episodes, ds.total_steps
    print(f"wrote {Path(args.out) / dataset_id}: {episodes} episodes, {steps} steps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
