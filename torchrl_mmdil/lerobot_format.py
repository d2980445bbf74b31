"""A session log as a LeRobot dataset (LeRobot's on-disk format v3.0), and a LeRobot dataset read back as columns.

The dataset is written with pyarrow, file for file as ``lerobot.datasets.LeRobotDataset.create`` /
``add_frame`` / ``save_episode`` / ``finalize`` write it (``meta/info.json``, ``meta/stats.json``,
``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet``, ``data/chunk-000/file-000.parquet``): the
``lerobot`` package itself (and torchrl's ``LeRobotDatasetAdapter``, which writes through it) needs ``torchvision``,
which does not import beside this project's torch pin. The files are what torchrl's ``LeRobotExperienceReplay``
and lerobot's ``LeRobotDataset`` read (both checked: see the README's "Your data, elsewhere").

Columns (one row per logged step; LeRobot's own names where LeRobot has one):

==========================  ==========================================================================
``observation.state``        the observation at the step (the log's ``observation``)
``next.observation.state``   the observation after it (torchrl reads it as ``("next", "observation", "state")``)
``action``                   the executed action
``intervention``             the oracle drove the step, as LeRobot's HG-DAgger recording writes it (the log's
                             ``intervened``)
``next.reward``, ``next.done``, ``next.terminated``, ``next.truncated``, ``next.success``, ``next.<flag>``
                             the env's reward and flags after the step (``success`` and the loop's
                             ``safety_keys`` where the log has them)
``learner_action``, ``oracle_action``, ``queried``, ``labelled``, ``novelty``, ``threshold``, ``cut``,
``iteration``                the log's columns of the same names (``torchrl_mmdil.session``)
``episode_index``, ``frame_index``, ``index``, ``timestamp``, ``task_index``
                             LeRobot's own: the log's ``episode`` and ``frame``, the row, ``frame / fps``, 0
==========================  ==========================================================================

Per episode (``meta/episodes``), beside LeRobot's own columns: ``iteration`` and, where the log has it, ``success``
(the env said success at a step of the episode). The statistics (``meta/stats.json`` and each episode's ``stats/``
columns: min, max, mean, std, count, q01 … q99) leave NaN rows out, ``count`` too (LeRobot's own writer gives NaN
for a column with one NaN, e.g. ``learner_action``, NaN in D_0), and the quantiles are exact; a column with no other
value gets NaN (a bare ``NaN`` in ``stats.json``, as LeRobot writes it). Everything is in one data file and one
episodes file (LeRobot starts a new one past 100 MB; one file of any size is valid)."""

from __future__ import annotations

import json
import re
import shutil
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

__all__ = [
    "DEFAULT_REPO_ID",
    "FEATURE_OF",
    "check_repo_id",
    "is_lerobot_dir",
    "read_lerobot",
    "read_table",
    "write_lerobot",
    "GAPS_FILE",
    "check_name_lengths",
]

CODEBASE_VERSION = "v3.0"
DEFAULT_REPO_ID = "torchrl_mmdil/session"
#: the log's columns that take LeRobot's names (the flags beyond these become ``next.<flag>``)
FEATURE_OF = {
    "observation": "observation.state",
    "next_observation": "next.observation.state",
    "intervened": "intervention",
    "reward": "next.reward",
    "done": "next.done",
    "terminated": "next.terminated",
    "truncated": "next.truncated",
    "success": "next.success",
    "episode": "episode_index",
    "frame": "frame_index",
}
_KEPT = ("learner_action", "oracle_action", "queried", "labelled", "novelty", "threshold", "cut", "iteration")
_STATS = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")
_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
_EPISODES = "meta/episodes/chunk-000/file-000.parquet"
_REPO_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*")
_EXTRA = "pip install 'torchrl-mmdil[lerobot]'"


def require_arrow(purpose: str):
    """pyarrow, its parquet module and pandas; ``ImportError`` naming the ``[lerobot]`` extra if one is missing."""
    try:
        import pandas as pd
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as e:
        raise ImportError(f"{purpose} needs pyarrow and pandas: {_EXTRA}") from e
    return pa, pq, pd


def _dtype(column: torch.Tensor) -> str:
    return {torch.bool: "bool", torch.int64: "int64", torch.float32: "float32", torch.float64: "float64"}[column.dtype]


def _features(rows: TensorDict, fps: int) -> dict[str, torch.Tensor]:
    """LeRobot feature name -> the log's column (each ``[N]`` or ``[N, d]``), in the order written."""
    from .session import COLUMNS

    out = {}
    for name in ("observation", "next_observation", "action", "intervened"):
        out[FEATURE_OF.get(name, name)] = rows[name]
    for name in ("reward", "done", "terminated", "truncated", "success"):
        if name in rows.keys():
            out[FEATURE_OF[name]] = rows[name]
    for name in sorted(set(rows.keys()) - set(COLUMNS)):  # the loop's safety flags
        out[f"next.{name}"] = rows[name]
    for name in _KEPT:
        out[name] = rows[name]
    out["timestamp"] = (rows["frame"].double() / fps).float()
    out["frame_index"] = rows["frame"]
    out["episode_index"] = rows["episode"]
    out["index"] = torch.arange(rows.shape[0], dtype=torch.int64)
    out["task_index"] = torch.zeros(rows.shape[0], dtype=torch.int64)
    for name, column in out.items():
        if column.ndim > 2:
            raise ValueError(
                f"to_lerobot: the column {name!r} has per-step shape {tuple(column.shape[1:])}; LeRobot's state "
                "features are vectors (flatten the observation first)"
            )
    return out


def _shape(column: torch.Tensor) -> list[int]:
    return [1] if column.ndim == 1 else [int(column.shape[1])]


def _array(pa, column: torch.Tensor):
    """One arrow column as LeRobot writes it: a (1,)-feature as scalars, a (d,)-feature as fixed-size lists."""
    values = column.numpy()
    if column.ndim == 1 or column.shape[1] == 1:
        return pa.array(values.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), int(column.shape[1]))


def _hf_feature(column: torch.Tensor) -> dict:
    value = {"dtype": _dtype(column), "_type": "Value"}
    return value if _shape(column) == [1] else {"feature": value, "length": _shape(column)[0], "_type": "List"}


def _stats(column: torch.Tensor) -> dict[str, list]:
    """LeRobot's statistics of one column over its rows, NaN rows left out (``count`` too; no other row: NaN); a bool
    or int column's min / max in its own type, as LeRobot writes them."""
    x = column.reshape(column.shape[0], -1).numpy()
    f = x.astype(np.float64)
    with warnings.catch_warnings():  # an all-NaN column's statistics are NaN, said so once in the docs
        warnings.simplefilter("ignore", RuntimeWarning)
        if x.dtype == np.bool_ or np.issubdtype(x.dtype, np.integer):
            out = {"min": x.min(0).tolist(), "max": x.max(0).tolist()}
        else:
            out = {"min": np.nanmin(f, 0).tolist(), "max": np.nanmax(f, 0).tolist()}
        out["mean"] = np.nanmean(f, 0).tolist()
        out["std"] = np.nanstd(f, 0).tolist()
        out["count"] = [int((~np.isnan(f).all(1)).sum())]  # the rows with a value
        for q in (1, 10, 50, 90, 99):
            out[f"q{q:02d}"] = np.nanquantile(f, q / 100, axis=0).tolist()
    return out


#: the longest part of a dataset id, in bytes: a file name is at most 255 bytes on the usual file systems, and the
#: export first writes under a temporary name that adds up to 24 characters
MAX_NAME_BYTES = 200


#: the longest Hugging Face repo id (the hub refuses longer ones: ``huggingface_hub.utils.validate_repo_id``)
MAX_REPO_ID = 96


def check_name_lengths(dataset_id: str, limit: int = MAX_NAME_BYTES) -> None:
    """Every ``/``-separated part of ``dataset_id`` at most ``limit`` bytes (the id becomes directory names); else
    ``ValueError`` naming the part, before anything is written."""
    for part in dataset_id.split("/"):
        if len(part.encode()) > limit:
            raise ValueError(
                f"dataset_id (--dataset-id): its part {part[:40]!r}... has {len(part.encode())} bytes; a part "
                f"becomes a directory name and may have at most {limit}"
            )


def check_repo_id(repo_id) -> None:
    """``repo_id`` is a Hugging Face repo id, ``namespace/name`` (what the hub, and LeRobot, take), each part at most
    :data:`MAX_NAME_BYTES` bytes; else ``ValueError``."""
    if not isinstance(repo_id, str) or not _REPO_ID.fullmatch(repo_id) or ".." in repo_id or repo_id.endswith("."):
        raise ValueError(
            f"dataset_id must be a LeRobot / Hugging Face repo id, namespace/name (e.g. {DEFAULT_REPO_ID}), "
            f"got {repo_id!r}"
        )
    if len(repo_id) > MAX_REPO_ID:
        raise ValueError(
            f"dataset_id (--dataset-id) has {len(repo_id)} characters; a Hugging Face repo id (what LeRobot reads) "
            f"may have at most {MAX_REPO_ID}"
        )
    check_name_lengths(repo_id)


#: the file of a LeRobot export that names the committed iterations whose steps the session log lacks (written only
#: when some are: ``{"iteration": "why"}``, ``torchrl_mmdil.session.session_gaps``)
GAPS_FILE = "meta/torchrl_mmdil_gaps.json"


def write_lerobot(
    rows: TensorDict,
    target: Path,
    *,
    fps: int,
    task: str,
    robot_type: str | None = None,
    gaps: dict[str, str] | None = None,
) -> Path:
    """Session-log rows (``torchrl_mmdil.session.read_session``) as the LeRobot dataset directory ``target`` (which
    must not exist), written under a temporary name beside it and renamed: a failure leaves nothing behind.
    ``fps`` gives the ``timestamp`` column (``frame / fps``), ``task`` every frame's task; ``gaps`` (iteration ->
    why), the iterations the log lacks, go to :data:`GAPS_FILE`."""
    pa, pq, pd = require_arrow("exporting to LeRobot")
    columns = _features(rows, fps)
    features = {name: {"dtype": _dtype(c), "shape": _shape(c), "names": None} for name, c in columns.items()}
    episodes = rows["episode"]
    lengths = torch.unique_consecutive(episodes, return_counts=True)[1]
    ends = lengths.cumsum(0)
    starts = ends - lengths
    n_episodes = int(lengths.numel())

    data = pa.table({name: _array(pa, c) for name, c in columns.items()})
    hf = {"info": {"features": {name: _hf_feature(c) for name, c in columns.items()}}}
    data = data.replace_schema_metadata({b"huggingface": json.dumps(hf).encode()})
    per_episode = {
        "episode_index": pa.array(episodes[starts].numpy()),
        "tasks": pa.array([[task]] * n_episodes, type=pa.list_(pa.string())),
        "length": pa.array(lengths.numpy()),
        "data/chunk_index": pa.array(np.zeros(n_episodes, np.int64)),
        "data/file_index": pa.array(np.zeros(n_episodes, np.int64)),
        "dataset_from_index": pa.array(starts.numpy()),
        "dataset_to_index": pa.array(ends.numpy()),
    }
    parts = TensorDict(columns, batch_size=[rows.shape[0]]).split(lengths.tolist())  # one per episode
    for name in columns:
        stats = [_stats(part[name]) for part in parts]
        for s in _STATS:
            per_episode[f"stats/{name}/{s}"] = pa.array([st[s] for st in stats])
    per_episode["meta/episodes/chunk_index"] = pa.array(np.zeros(n_episodes, np.int64))
    per_episode["meta/episodes/file_index"] = pa.array(np.zeros(n_episodes, np.int64))
    per_episode["iteration"] = pa.array(rows["iteration"][starts].numpy())
    if "success" in rows.keys():
        per_episode["success"] = pa.array([bool(p["next.success"].any()) for p in parts])
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": n_episodes,
        "total_frames": int(rows.shape[0]),
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{n_episodes}"},
        "data_path": _DATA,
        "video_path": None,
        "features": features,
    }
    stats = {name: _stats(c) for name, c in columns.items()}
    # created here, exclusively, under an unpredictable name: nothing planted beside the target (a symlink named like
    # a temporary directory) is ever followed or written through
    partial = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    try:
        (partial / "meta").mkdir()
        (partial / "meta" / "info.json").write_text(json.dumps(info, indent=4))
        (partial / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
        if gaps:
            (partial / GAPS_FILE).write_text(json.dumps(gaps, indent=4))
        tasks = pa.Table.from_pandas(pd.DataFrame({"task_index": [0]}, index=[task]))  # the task is the index
        pq.write_table(tasks, partial / "meta" / "tasks.parquet")
        for relative, table in ((_EPISODES, pa.table(per_episode)), (_DATA.format(chunk_index=0, file_index=0), data)):
            (partial / relative).parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, partial / relative)
        partial.rename(target)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return target


def is_lerobot_dir(path: str | Path) -> bool:
    """Whether ``path`` is a LeRobot dataset's root (it holds ``meta/info.json``)."""
    return (Path(path) / "meta" / "info.json").is_file()


def _column(table, name: str, shape) -> torch.Tensor:
    import pyarrow as pa

    array = table.column(name).combine_chunks()
    n = len(array)
    if pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type) or pa.types.is_large_list(array.type):
        flat = array.flatten().to_numpy(zero_copy_only=False)
        if flat.size % max(n, 1):
            raise ValueError(f"the LeRobot column {name!r} holds lists of different lengths")
        values = flat.reshape(n, -1)
    else:
        values = array.to_numpy(zero_copy_only=False).reshape(n, *([1] if list(shape) == [1] else []))
    return torch.from_numpy(np.array(values))  # a copy: arrow's buffers are read-only


def read_table(table, features: dict) -> TensorDict:
    """The vector features of a LeRobot frame table (arrow) as a TensorDict of ``[N, d]`` columns under LeRobot's
    names (a (1,)-feature ``[N, 1]``), rows in ``index`` order; videos, images, strings and features of more than
    one dimension are not read."""
    names = [
        n
        for n, f in features.items()
        if f.get("dtype") not in ("video", "image", "string") and n in table.column_names and len(f["shape"]) == 1
    ]
    if "index" in table.column_names:
        order = np.argsort(table.column("index").to_numpy(), kind="stable")
        table = table.take(order)
    data = {n: _column(table, n, features[n]["shape"]) for n in names}
    return TensorDict(data, batch_size=[table.num_rows])


def read_lerobot(path: str | Path) -> TensorDict:
    """Every frame of the LeRobot dataset at ``path`` (format v2.x or v3.x: ``meta/info.json`` and
    ``data/**/*.parquet``) as columns under LeRobot's names (``observation.state``, ``action``, ...)."""
    _, pq, _ = require_arrow("reading a LeRobot dataset")
    import pyarrow as pa

    root = Path(path)
    if not is_lerobot_dir(root):
        raise ValueError(f"{str(path)!r} is not a LeRobot dataset directory (no meta/info.json)")
    try:
        info = json.loads((root / "meta" / "info.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{root / 'meta' / 'info.json'} is not JSON ({e}): not a LeRobot dataset it can read") from e
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise ValueError(f"{root / 'meta' / 'info.json'} has no features table: not a LeRobot dataset it can read")
    version = str(info.get("codebase_version", ""))
    if not re.fullmatch(r"v[23](\.\d+)*", version):
        raise ValueError(f"{root}: LeRobot format {version!r} is not read (v2.x and v3.x are)")
    files = sorted((root / "data").rglob("*.parquet"))
    if not files:
        raise ValueError(f"{root} holds no data/**/*.parquet file")
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    if table.num_rows == 0:
        raise ValueError(f"{root}: its data tables ({len(files)} parquet files) hold no frame")
    return read_table(table, info["features"])
