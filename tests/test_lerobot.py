"""LeRobot export and import: a session log written as a LeRobot dataset (format v3.0) and read back by torchrl's
``LeRobotExperienceReplay`` and by lerobot's own ``LeRobotDataset`` (where lerobot imports: ``.ci/lerobot``), held
against a dataset lerobot's own writer made (``tests/data/lerobot_reference``, lerobot 0.4.4); a LeRobot dataset as
D_0 trains what the same pairs as a TensorDict train."""

import hashlib
import importlib.util
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import SESSION_LOOPS as LOOPS
from conftest import InterruptingOracle as Oracle
from tensordict import TensorDict

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from torchrl_mmdil.export import demonstrations_from, to_lerobot  # noqa: E402
from torchrl_mmdil.lerobot_format import read_lerobot  # noqa: E402
from torchrl_mmdil.session import read_session  # noqa: E402

REFERENCE = Path(__file__).parent / "data" / "lerobot_reference"
PROBE = torch.randn(50, 2, generator=torch.Generator().manual_seed(0))


def lerobot_dataset_class():
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except Exception as e:  # not installed; or installed and failing to import (torchvision beside torch 2.13)
        if os.environ.get("MMDIL_REQUIRE_LEROBOT"):  # .ci/lerobot: this test is what it is for
            raise
        pytest.skip(f"lerobot does not import here ({type(e).__name__}); .ci/lerobot runs this beside lerobot 0.4.4")
    return LeRobotDataset


def torchrl_replay(root: Path, repo_id: str, tmp_path: Path, monkeypatch):
    """torchrl's LeRobotExperienceReplay(repo_id) as it reads a dataset downloaded from the hub: the dataset is put
    where huggingface_hub keeps a downloaded snapshot, and the hub is offline (nothing here reaches it)."""
    hub = pytest.importorskip("huggingface_hub")
    datasets = pytest.importorskip("datasets")
    from torchrl.data.datasets import LeRobotExperienceReplay

    cache = tmp_path / "hub"
    repo = cache / f"datasets--{repo_id.replace('/', '--')}"
    shutil.copytree(root, repo / "snapshots" / ("0" * 40))
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("0" * 40)
    monkeypatch.setattr(hub.constants, "HF_HUB_CACHE", str(cache))
    monkeypatch.setattr(hub.constants, "HF_HUB_OFFLINE", True)
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / "datasets_cache")
    return LeRobotExperienceReplay(repo_id, root=tmp_path / "torchrl", download=True)


def session(tmp_path: Path, name: str = "mmdil", iterations: int = 2):
    loop = LOOPS[name](Oracle())
    records = loop.train(iterations, checkpoint_dir=tmp_path / "ck", record_steps=True)
    return loop, records, to_lerobot(tmp_path / "ck", tmp_path / "lerobot", f"me/{name}")


def kind(arrow_type):
    """An arrow type without a fixed list's length (the widths differ, the encoding must not)."""
    return type(arrow_type).__name__, str(getattr(arrow_type, "value_type", arrow_type))


def file_hashes(root: Path) -> dict:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()
    }


@pytest.mark.parametrize("name", ["mmdil", "hgdagger"])
def test_the_export_holds_every_step_and_torchrl_reads_it_back(tmp_path, monkeypatch, name):
    loop, records, root = session(tmp_path, name)
    rows = read_session(tmp_path / "ck")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["total_frames"] == rows.shape[0] == sum(r.steps for r in records)
    assert info["total_episodes"] == int(rows["episode"].max()) + 1
    frames = read_lerobot(root)
    assert int(frames["intervention"].sum()) == sum(r.interventions for r in records)
    assert int(frames["queried"].sum()) == sum(r.queries for r in records)
    labelled = frames["labelled"][:, 0]  # the stored labels, bit for bit, in order
    data = loop.buffer.all()
    assert torch.equal(frames["observation.state"][labelled], data["observation"])
    assert torch.equal(frames["oracle_action"][labelled], data["action"])
    assert torch.equal(frames["action"], rows["action"]) and torch.equal(frames["next.observation.state"],
                                                                         rows["next_observation"])  # fmt: skip
    # episodes split where the env reset (or an iteration began): LeRobot's episode table says the same
    episodes = pq.read_table(root / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert episodes["length"] == torch.bincount(rows["episode"]).tolist()
    assert episodes["dataset_to_index"][-1] == rows.shape[0]
    starts = torch.tensor(episodes["dataset_from_index"])
    assert torch.equal(frames["frame_index"][starts, 0], torch.zeros(len(starts), dtype=torch.int64))
    assert episodes["iteration"] == rows["iteration"][starts].tolist()
    # torchrl's reader: every row, LeRobot's names mapped to its keys, the same values
    replay = torchrl_replay(root, f"me/{name}", tmp_path, monkeypatch)[:]
    assert replay.shape[0] == rows.shape[0]
    assert torch.equal(replay["observation", "state"], rows["observation"])
    assert torch.equal(replay["next", "observation", "state"], rows["next_observation"])
    assert torch.equal(replay["episode"], rows["episode"]) and torch.equal(replay["frame"], rows["frame"])
    assert int(replay["intervention"].sum()) == sum(r.interventions for r in records)
    assert torch.equal(replay["oracle_action"][replay["labelled"]], data["action"])
    assert set(replay["language_instruction"]) == {"torchrl_mmdil session"}


def test_the_export_has_the_layout_and_types_lerobots_own_writer_gives(tmp_path):
    _, _, root = session(tmp_path, "hgdagger", 1)
    ours, theirs = (json.loads((r / "meta" / "info.json").read_text()) for r in (root, REFERENCE))
    assert set(ours) == set(theirs)
    assert {k: v for k, v in ours.items() if k not in ("features", "total_episodes", "total_frames", "splits")} == {
        k: v for k, v in theirs.items() if k not in ("features", "total_episodes", "total_frames", "splits")
    }
    assert sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file()) == sorted(
        p.relative_to(REFERENCE) for p in REFERENCE.rglob("*") if p.is_file()
    )
    # the same kinds of feature in the same arrow types: a vector, a (1,) float, a (1,) bool, LeRobot's own
    data = [pq.read_schema(r / "data" / "chunk-000" / "file-000.parquet") for r in (root, REFERENCE)]
    for name in ("observation.state", "intervention", "novelty", *("timestamp", "frame_index", "episode_index")):
        assert kind(data[0].field(name).type) == kind(data[1].field(name).type), name
        assert ours["features"][name]["dtype"] == theirs["features"][name]["dtype"]
    meta = [pq.read_schema(r / "meta" / "episodes" / "chunk-000" / "file-000.parquet") for r in (root, REFERENCE)]
    for name in meta[1].names:
        if not name.startswith("stats/") or name.split("/")[1] in ours["features"]:
            assert meta[0].field(name).type == meta[1].field(name).type, name
    tasks = [pq.read_table(r / "meta" / "tasks.parquet").to_pandas() for r in (root, REFERENCE)]
    assert list(tasks[0].columns) == list(tasks[1].columns) == ["task_index"]
    assert list(tasks[0].index) == ["torchrl_mmdil session"] and list(tasks[1].index) == ["reach the goal"]
    stats = [json.loads((r / "meta" / "stats.json").read_text()) for r in (root, REFERENCE)]
    assert set(stats[0]) == set(ours["features"]) and set(stats[0]["novelty"]) == set(stats[1]["novelty"])


def test_the_statistics_leave_nan_out_and_are_exact(tmp_path):
    _, _, root = session(tmp_path, "mmdil")
    rows = read_session(tmp_path / "ck")
    stats = json.loads((root / "meta" / "stats.json").read_text())
    proposed = rows["learner_action"][rows["iteration"] > 0].double()  # NaN in D_0, where the learner proposed none
    assert torch.isnan(rows["learner_action"]).sum() == (rows["iteration"] == 0).sum() * 2
    assert stats["learner_action"]["mean"] == pytest.approx(proposed.mean(0).tolist())
    assert stats["learner_action"]["min"] == pytest.approx(proposed.min(0).values.tolist())
    assert stats["learner_action"]["q50"] == pytest.approx(torch.quantile(proposed, 0.5, dim=0).tolist())
    assert stats["learner_action"]["q99"] == pytest.approx(torch.quantile(proposed, 0.99, dim=0).tolist())
    assert stats["learner_action"]["std"] == pytest.approx(proposed.std(0, correction=0).tolist())
    assert stats["learner_action"]["count"] == [proposed.shape[0]]  # the rows with a value
    assert stats["intervention"]["min"] == [False] and stats["intervention"]["max"] == [True]
    assert stats["intervention"]["count"] == [rows.shape[0]]


def test_a_dataset_lerobot_wrote_is_read_as_its_states_and_actions(tmp_path):
    spec = importlib.util.spec_from_file_location("reference", REFERENCE.parent / "make_lerobot_reference.py")
    reference = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reference)
    frame = reference.frame  # the values the reference was written with

    frames = read_lerobot(REFERENCE)
    want = [frame(e, t) for e, n in enumerate((4, 5)) for t in range(n)]
    assert torch.equal(frames["observation.state"], torch.tensor(np.stack([f["observation.state"] for f in want])))
    assert torch.equal(frames["intervention"][:, 0], torch.tensor([bool(f["intervention"][0]) for f in want]))
    pairs = demonstrations_from(str(REFERENCE))  # no labelled / oracle_action columns: every frame's state, action
    assert pairs.shape == (9,) and torch.equal(pairs["action"], torch.tensor(np.stack([f["action"] for f in want])))


def test_a_lerobot_dataset_as_d0_trains_the_same_pi0_as_the_same_pairs(tmp_path, monkeypatch):
    _, _, root = session(tmp_path, "hgdagger", 1)
    rows = read_session(tmp_path / "ck")
    pairs = demonstrations_from(root)  # the session's labels are the demonstrations
    assert torch.equal(pairs["observation"], rows["observation"][rows["labelled"]])
    assert torch.equal(pairs["action"], rows["oracle_action"][rows["labelled"]])
    replay = torchrl_replay(root, "me/hgdagger", tmp_path, monkeypatch)
    answers = []
    for demo in (pairs.clone(), str(root), root, replay):
        loop = LOOPS["mmdil"](Oracle())
        first = loop.train(0, demonstrations=demo)
        assert torch.equal(loop.buffer[0]["observation"], pairs["observation"])
        answers.append(first[0].policy(TensorDict(observation=PROBE, batch_size=[50]))["action"])
    assert all(torch.equal(answers[0], a) for a in answers[1:])


def test_lerobots_own_reader_reads_the_export(tmp_path):
    LeRobotDataset = lerobot_dataset_class()
    loop, records, root = session(tmp_path, "mmdil")
    rows = read_session(tmp_path / "ck")
    ds = LeRobotDataset("me/mmdil", root=root)
    assert len(ds) == rows.shape[0] and ds.num_episodes == int(rows["episode"].max()) + 1 and ds.fps == 10
    assert list(ds.meta.episodes["length"]) == torch.bincount(rows["episode"]).tolist()
    items = [ds[i] for i in range(len(ds))]
    assert sum(int(x["intervention"]) for x in items) == sum(r.interventions for r in records)
    assert torch.equal(torch.stack([x["observation.state"] for x in items]), rows["observation"])
    labelled = torch.stack([x["labelled"] for x in items]).bool()
    assert torch.equal(torch.stack([x["oracle_action"] for x in items])[labelled], loop.buffer.all()["action"])
    assert {x["task"] for x in items} == {"torchrl_mmdil session"}
    # as D_0: lerobot's object gives the pairs its directory gives (an episodes= subset: those episodes)
    assert torch.equal(demonstrations_from(ds)["action"], demonstrations_from(root)["action"])
    part = LeRobotDataset("me/mmdil", root=root, episodes=[1, 2])
    keep = rows["labelled"] & ((rows["episode"] == 1) | (rows["episode"] == 2))
    assert torch.equal(demonstrations_from(part)["observation"], rows["observation"][keep])


def test_bad_input_is_named_before_the_oracle_is_asked_and_the_checkpoint_is_untouched(tmp_path, monkeypatch):
    from torchrl.envs import GymEnv

    import mmdil_envs  # noqa: F401  (registers the car)
    from torchrl_mmdil import MMDIL, DecisionTreeLearner

    _, _, root = session(tmp_path, "hgdagger", 1)
    before = file_hashes(tmp_path / "ck")
    for bad in ("session", "a/b/c", "../x", "me/", "me/x.", 3):
        with pytest.raises(ValueError, match="dataset_id must be a LeRobot / Hugging Face repo id"):
            to_lerobot(tmp_path / "ck", tmp_path / "out", bad)
    for fps in (0, 2.5, True, "10"):
        with pytest.raises(ValueError, match="fps must be a positive int"):
            to_lerobot(tmp_path / "ck", tmp_path / "out", fps=fps)
    for task in ("", " ", 3):
        with pytest.raises(ValueError, match="task must be a non-empty string"):
            to_lerobot(tmp_path / "ck", tmp_path / "out", task=task)
    with pytest.raises(ValueError, match="robot_type must be a non-empty string or None"):
        to_lerobot(tmp_path / "ck", tmp_path / "out", robot_type="")
    with pytest.raises(ValueError, match="out must be a path"):
        to_lerobot(tmp_path / "ck", None)
    with pytest.raises(ValueError, match="checkpoint_dir=.*does not exist"):
        to_lerobot(tmp_path / "nowhere", tmp_path / "out")
    with pytest.raises(ValueError, match="exists: export writes a new dataset"):
        to_lerobot(tmp_path / "ck", tmp_path / "lerobot", "me/hgdagger")
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="is not a directory"):
        to_lerobot(tmp_path / "ck", tmp_path / "afile")
    assert not (tmp_path / "out").exists() and file_hashes(tmp_path / "ck") == before
    assert json.loads((to_lerobot(tmp_path / "ck", tmp_path / "np", fps=np.int64(20)) / "meta" / "info.json")
                      .read_text())["fps"] == 20  # fmt: skip
    asked = Oracle(fail_at=1)  # any question raises
    car = MMDIL(GymEnv("mmdil/CarPedal-v0"), asked, DecisionTreeLearner(max_depth=3), alpha=0.2, gamma=0.1,
                frames_per_iteration=20, progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="observation 'observation' has width \\(2,\\), the env's is \\(4,\\)"):
        car.train(1, demonstrations=root)
    nan = tmp_path / "nan"  # the export with one NaN state in a label: refused as any demonstration is
    shutil.copytree(root, nan)
    table = pq.read_table(nan / "data" / "chunk-000" / "file-000.parquet")
    values = table.column("observation.state").combine_chunks().flatten().to_numpy().copy()
    values[1] = float("nan")
    i = table.schema.get_field_index("observation.state")
    table = table.set_column(i, "observation.state", pa.FixedSizeListArray.from_arrays(pa.array(values), 2))
    pq.write_table(table, nan / "data" / "chunk-000" / "file-000.parquet")
    with pytest.raises(ValueError, match="contain NaN"):
        LOOPS["mmdil"](asked).train(1, demonstrations=nan)
    with pytest.raises(ValueError, match="has width \\(3,\\), the env's is \\(4,\\)"):
        car.train(1, demonstrations=REFERENCE)
    no_state = tmp_path / "no_state"
    shutil.copytree(root, no_state)
    pq.write_table(table.drop_columns(["observation.state"]), no_state / "data" / "chunk-000" / "file-000.parquet")
    with pytest.raises(ValueError, match="has no 'observation.state' column"):
        LOOPS["mmdil"](asked).train(1, demonstrations=no_state)
    with pytest.raises(ValueError, match=r"it holds the dataset me/hgdagger: give .*lerobot/me/hgdagger"):
        LOOPS["mmdil"](asked).train(1, demonstrations=tmp_path / "lerobot")  # --out, not the dataset's root
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    (broken / "meta" / "info.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"broken/meta/info.json is not JSON"):
        LOOPS["mmdil"](asked).train(1, demonstrations=broken)
    monkeypatch.setitem(sys.modules, "minari", None)  # a mistyped path is named as one, minari or not
    with pytest.raises(ValueError, match="is not a LeRobot .* or Minari .* dataset directory"):
        LOOPS["mmdil"](asked).train(1, demonstrations=tmp_path / "typo")
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # the extra missing: named
    with pytest.raises(ImportError, match=r"torchrl-mmdil\[lerobot\]"):
        to_lerobot(tmp_path / "ck", tmp_path / "out2")
    with pytest.raises(ImportError, match=r"torchrl-mmdil\[lerobot\]"):
        LOOPS["mmdil"](asked).train(1, demonstrations=root)
    assert asked.calls == 0 and file_hashes(tmp_path / "ck") == before and not (tmp_path / "out2").exists()


@pytest.mark.processes
def test_the_export_command_refuses_what_it_would_ignore(tmp_path):
    import subprocess

    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    cmd = [sys.executable, "-m", "torchrl_mmdil.export", "ck", "--out", "out"]  # relative paths, from tmp_path

    def run(*args):
        return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300, cwd=tmp_path)

    for args, message in (
        (("--format", "lerobot", "--dataset-id", ""), "--dataset-id"),
        (("--format", "lerobot", "--fps", "0"), "--fps"),
        (("--format", "lerobot", "--fps", "ten"), "--fps"),
        (("--format", "minari", "--fps", "5"), "--fps is LeRobot's"),
    ):
        bad = run(*args)
        assert bad.returncode == 2 and message in bad.stderr, (args, bad.stderr[-800:])
    assert not (tmp_path / "out").exists()
    written = {"lerobot": "torchrl_mmdil/session", "minari": "torchrl_mmdil/session-v0"}
    for fmt, where in written.items():  # a relative --out works for both (minari where it is installed)
        if importlib.util.find_spec(fmt if fmt == "minari" else "pyarrow") is None:
            continue
        ok = run("--format", fmt)
        assert ok.returncode == 0 and f"wrote out/{where}: " in ok.stdout, ok.stderr[-2000:]
