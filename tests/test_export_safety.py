"""The session log's exports where things go wrong: a damaged log's gaps said by every export, a planted symlink
never followed, a full disk that leaves no half dataset, ids too long for a file system, a failed export that leaves
no trace, an empty LeRobot table as D_0 (each found by a probe of what had landed; each test fails on that code)."""

import errno
import json
import os
import shutil
import subprocess
import sys
from collections import namedtuple

import pytest
from conftest import SESSION_LOOPS as LOOPS
from conftest import InterruptingOracle as Oracle

pytest.importorskip("pyarrow")

from torchrl_mmdil.export import demonstrations_from, to_lerobot  # noqa: E402


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*")) if root.exists() else []


@pytest.fixture
def session(tmp_path):
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    return tmp_path / "ck"


def _damage_iteration_1(ck):
    """Iteration 1's steps damaged, then a resume: they are set aside and the log lacks iteration 1."""
    step = ck / "steps" / "iteration_0001" / "action.memmap"
    step.write_bytes(b"\x01" * len(step.read_bytes()))
    with pytest.warns(UserWarning, match="damaged"):
        LOOPS["hgdagger"](Oracle()).train(2, checkpoint_dir=ck, record_steps=True)


def test_every_export_says_which_iterations_the_log_lacks(session, tmp_path):
    _damage_iteration_1(session)
    with pytest.warns(UserWarning, match=r"lacks the steps of iterations \[1\]"):
        root = to_lerobot(session, tmp_path / "lr", "me/run")
    gaps = json.loads((root / "meta" / "torchrl_mmdil_gaps.json").read_text())
    assert list(gaps) == ["1"] and "damaged" in gaps["1"] and "quarantine" in gaps["1"]
    pytest.importorskip("minari")
    from torchrl_mmdil.export import to_minari

    with pytest.warns(UserWarning, match=r"iterations \[1\]"):
        ds = to_minari(session, tmp_path / "mn", "me/run-v0")
    assert "iterations without steps: 1: damaged" in ds.storage.metadata["description"]
    cmd = [sys.executable, "-m", "torchrl_mmdil.export", str(session), "--format", "lerobot", "--out"]
    done = subprocess.run([*cmd, str(tmp_path / "cli"), "--dataset-id", "me/run"], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0 and "note: the session log of" in done.stderr and "iterations [1]" in done.stderr


def test_a_planted_partial_symlink_is_never_written_through(session, tmp_path):
    victim = tmp_path / "victim"
    victim.mkdir()
    (tmp_path / "out" / "me").mkdir(parents=True)
    for name in (".x.partial", ".x.partial-abc"):
        os.symlink(victim, tmp_path / "out" / "me" / name)
    root = to_lerobot(session, tmp_path / "out", "me/x")
    assert not list(victim.iterdir())  # nothing written into what the link points to
    assert not root.is_symlink() and (root / "meta" / "info.json").is_file()


def test_a_failed_lerobot_export_leaves_no_empty_namespace_folder(session, tmp_path, monkeypatch):
    import torchrl_mmdil.export as export

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export, "write_lerobot", full)
    with pytest.raises(OSError, match="No space left"):
        to_lerobot(session, tmp_path / "out", "me/x")
    assert not (tmp_path / "out").exists()  # out itself was made for it: gone too


def test_a_full_disk_leaves_no_half_minari_dataset_and_the_next_export_works(session, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    from torchrl_mmdil.export import to_minari

    real = minari.create_dataset_from_buffers

    def half_then_full(dataset_id, *args, **kwargs):  # what h5py leaves when the disk fills part way
        root = os.environ["MINARI_DATASETS_PATH"]
        os.makedirs(os.path.join(root, dataset_id, "data"))
        with open(os.path.join(root, dataset_id, "data", "main_data.hdf5"), "wb") as f:
            f.write(b"\x89HDF half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", half_then_full)
    with pytest.raises(OSError, match="No space left"):
        to_minari(session, tmp_path / "out", "me/run-v0")
    assert not (tmp_path / "out").exists()  # no half dataset, no scratch, and the out it made is gone
    monkeypatch.setattr(minari, "create_dataset_from_buffers", real)
    ds = to_minari(session, tmp_path / "out", "me/run-v0")
    assert ds.total_steps == 80 and [p.name for p in (tmp_path / "out").iterdir()] == ["me"]


def test_too_little_room_is_refused_before_minari_writes(session, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    import torchrl_mmdil.export as export

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(export.shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 1000, 1000))
    with pytest.raises(ValueError, match=r"out: .* has 0.0 MB free; the Minari dataset needs about .* nothing was"):
        export.to_minari(session, tmp_path / "out", "me/run-v0")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("fmt", ["lerobot", "minari"])
def test_an_id_too_long_for_a_file_name_is_refused_by_name(session, tmp_path, fmt):
    pytest.importorskip("minari" if fmt == "minari" else "pyarrow")
    from torchrl_mmdil.export import export

    long = "me/" + "x" * 300 + ("-v0" if fmt == "minari" else "")
    match = (
        r"dataset_id \(--dataset-id\) has 30\d characters; a Hugging Face repo id .* at most 96"
        if fmt == "lerobot"
        else r"dataset_id \(--dataset-id\): its part 'x+'\.\.\. has 30\d bytes; .* at most 200"
    )
    with pytest.raises(ValueError, match=match):
        export(session, tmp_path / "out", fmt, dataset_id=long)
    assert not (tmp_path / "out").exists()


def test_the_export_command_says_a_full_disk_in_one_line(session, tmp_path, monkeypatch, capsys):
    import torchrl_mmdil.export as export

    def full(*args, **kwargs):  # pyarrow's error when the disk fills while it writes
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(export, "write_lerobot", full)
    with pytest.raises(SystemExit) as e:
        export.main([str(session), "--format", "lerobot", "--out", str(tmp_path / "out"), "--dataset-id", "me/run"])
    err = capsys.readouterr().err
    assert e.value.code == 1 and err.strip().splitlines() == [
        "the export failed and left nothing behind: [Errno 28] No space left on device"
    ]
    assert not (tmp_path / "out").exists()


def test_an_empty_lerobot_table_as_d0_is_named(session, tmp_path):
    import pyarrow.parquet as pq

    root = to_lerobot(session, tmp_path / "lr", "me/run")
    data = next((root / "data").rglob("*.parquet"))
    pq.write_table(pq.read_table(data).slice(0, 0), data)
    with pytest.raises(ValueError, match=r"its data tables \(1 parquet files\) hold no frame"):
        demonstrations_from(root)
    shutil.rmtree(root)
