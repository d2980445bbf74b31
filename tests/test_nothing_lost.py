"""Nothing lost, nothing silently wrong: the defects a fault-injection and bad-input probe found, one test each."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict import TensorDict

from torchrl_mmdil import (
    MMDIL,
    DecisionTreeLearner,
    HGDAgger,
    MMDIndex,
    OperatorStop,
    OracleError,
    OracleIntervention,
    PartitionedReplayBuffer,
)


class Oracle:
    """point_oracle counting its calls; raises ``error`` at call ``fail_at``."""

    def __init__(self, fail_at=None, error=KeyboardInterrupt):
        self.calls, self.fail_at, self.error = 0, fail_at, error

    def __call__(self, obs):
        self.calls += 1
        if self.calls == self.fail_at:
            raise self.error()
        return point_oracle(obs)


def mmdil(oracle, **kw):
    return MMDIL(
        make_point_env(),
        oracle,
        DecisionTreeLearner(max_depth=4),
        alpha=0.0,
        gamma=0.05,
        frames_per_iteration=40,
        progress=False,
        **kw,
    )


# ---------------------------------------------------------------------------- 1. D_0 streamed
def test_the_demonstration_is_streamed_and_resumed(tmp_path):
    ck = tmp_path / "ck"
    with pytest.raises(KeyboardInterrupt) as info:
        mmdil(Oracle(fail_at=25)).train(1, checkpoint_dir=ck)
    assert any("pending" in n and "keep_partial" in n for n in info.value.__notes__)
    chunks = sorted((ck / "pending" / "iteration_0000").glob("*.pt"))
    assert len(chunks) == 24  # one per answer given before the interrupt
    kept = torch.cat([torch.load(c)["observation"] for c in chunks])
    again = Oracle()
    algo = mmdil(again)
    records = algo.train(0, checkpoint_dir=ck, keep_partial=True)
    assert records[0].labels == 40 and again.calls == 16  # only the frames still missing were driven
    assert torch.equal(algo.buffer[0]["observation"][:24], kept)
    assert not (ck / "pending" / "iteration_0000").exists()  # committed


def test_operator_stop_during_the_demonstration_keeps_its_answers(tmp_path):
    records = mmdil(Oracle(fail_at=11, error=OperatorStop)).train(0)
    assert records[0].labels == 10
    with pytest.raises(ValueError, match="before it had a single label"):
        mmdil(Oracle(fail_at=1, error=OperatorStop)).train(0)


# ---------------------------------------------------------------------------- 2. checked before the oracle is asked
def test_bad_arguments_found_before_any_oracle_call(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    oracle = Oracle()
    with pytest.raises(ValueError, match="checkpoint_dir"):
        mmdil(oracle).train(1, checkpoint_dir=blocker / "ck")
    assert oracle.calls == 0
    for t in (0, float("nan"), -1.0):
        with pytest.raises(ValueError, match="temperature"):
            mmdil(oracle, temperature=t)
    demo = TensorDict(
        observation=torch.rand(30, 2, dtype=torch.float64),
        action=torch.rand(30, 2, dtype=torch.float64),
        batch_size=[30],
    )  # numpy's default dtype
    algo = mmdil(oracle)
    records = algo.train(2, demonstrations=demo)
    assert len(records) == 3 and algo.buffer[0]["observation"].dtype == torch.float32


# ---------------------------------------------------------------------------- 3. one run per checkpoint_dir
@pytest.mark.processes
def test_a_second_run_on_the_same_checkpoint_dir_is_refused(tmp_path):
    from torchrl_mmdil import Checkpoint

    first = Checkpoint(tmp_path / "ck", {})
    first.lock()
    oracle = Oracle()
    with pytest.raises(ValueError, match=f"in use by another run \\(pid {os.getpid()}\\)"):
        mmdil(oracle).train(1, checkpoint_dir=tmp_path / "ck")
    assert oracle.calls == 0
    first.unlock()
    # a lock held by a process that was killed is free again
    code = (
        "import sys; from torchrl_mmdil import Checkpoint; c = Checkpoint(sys.argv[1], {}); c.lock(); "
        "print('locked', flush=True); import time; time.sleep(60)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "ck2")], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(ValueError, match=f"pid {proc.pid}"):
        mmdil(Oracle()).train(0, checkpoint_dir=tmp_path / "ck2")
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert mmdil(Oracle()).train(0, checkpoint_dir=tmp_path / "ck2")[0].labels == 40


def test_a_lock_that_is_not_a_regular_file_is_named(tmp_path):
    """A FIFO (or any non-regular file) where LOCK goes: a ValueError naming it, before the oracle is asked (it was
    a bare OSError [Errno 22] naming no file)."""
    (tmp_path / "ck").mkdir()
    os.mkfifo(tmp_path / "ck" / "LOCK")
    oracle = Oracle()
    with pytest.raises(ValueError, match=r"ck/LOCK is not a regular file"):
        mmdil(oracle).train(1, checkpoint_dir=tmp_path / "ck")
    assert oracle.calls == 0


# ---------------------------------------------------------------------------- 4. dumps never leaves a broken dump
def test_dumps_killed_part_way_leaves_the_previous_dump(tmp_path, monkeypatch):
    rb = PartitionedReplayBuffer()
    rb.add_partition(TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1), batch_size=[10]))
    rb.dumps(tmp_path / "d")
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me")
    for name in ("meta.json", "index.pt", "partition_0001.pt"):  # the old code's predictable temp names
        os.symlink(outside, tmp_path / "d" / f".{name}.tmp-{os.getpid()}")
    rb.add_partition(TensorDict(observation=torch.randn(5, 3), action=torch.randn(5, 1), batch_size=[5]))
    real = PartitionedReplayBuffer._dump_into

    def dies_half_way(self, path):
        real(self, path)
        (path / "manifest.json").unlink()
        raise KeyboardInterrupt

    monkeypatch.setattr(PartitionedReplayBuffer, "_dump_into", dies_half_way)
    with pytest.raises(KeyboardInterrupt):
        rb.dumps(tmp_path / "d")
    assert PartitionedReplayBuffer.loads(tmp_path / "d").sizes == [10]  # the previous dump, whole
    monkeypatch.setattr(PartitionedReplayBuffer, "_dump_into", real)
    rb.dumps(tmp_path / "d")
    assert PartitionedReplayBuffer.loads(tmp_path / "d").sizes == [10, 5] and outside.read_text() == "keep me"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporary left behind


def test_dumps_interrupted_between_its_renames_leaves_the_previous_dump_to_loads(tmp_path, monkeypatch):
    """Interrupted after "the old dump aside" and before "the new one in", dumps left no dump at the path (the old one
    only in a hidden ``.d.old-*/dump``); loads puts it back and reads it."""
    from torchrl_mmdil import partition

    rb = PartitionedReplayBuffer()
    rb.add_partition(TensorDict(observation=torch.randn(10, 3), action=torch.randn(10, 1), batch_size=[10]))
    rb.dumps(tmp_path / "d")
    want = rb[0]["observation"].clone()
    rb.add_partition(TensorDict(observation=torch.randn(5, 3), action=torch.randn(5, 1), batch_size=[5]))
    real = os.replace

    def dies_between_the_renames(src, dst):
        if Path(dst) == tmp_path / "d":  # the old dump is aside (the rename before); the new one would go in now
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(partition.os, "replace", dies_between_the_renames)
    with pytest.raises(KeyboardInterrupt):
        rb.dumps(tmp_path / "d")
    monkeypatch.undo()
    assert not (tmp_path / "d").exists() and list(tmp_path.glob(".d.old-*/dump"))  # the state the kill leaves
    back = PartitionedReplayBuffer.loads(tmp_path / "d")
    assert back.sizes == [10] and torch.equal(back[0]["observation"], want) and (tmp_path / "d").is_dir()
    assert not list(tmp_path.glob(".d.old-*"))


# ---------------------------------------------------------------------------- 5. the oracle's answers and its input
def test_an_answer_out_of_float32_range_is_refused():
    gate = OracleIntervention(lambda o: torch.full((o.shape[0], 1), 1e39, dtype=torch.float64), alpha=0.0)
    td = TensorDict(observation=torch.zeros(2, 2), action=torch.zeros(2, 1), batch_size=[2])
    with pytest.raises(OracleError, match="not finite as torch.float32"):
        gate(td)


def test_an_oracle_that_writes_into_its_input_changes_no_stored_state():
    def vandal(obs):
        answer = point_oracle(obs)
        obs.zero_()  # in place
        return answer

    algo = mmdil(vandal)
    records = algo.train(2)
    obs = algo.buffer.all()["observation"]
    assert records[-1].cumulative_labels == obs.shape[0] and (obs.abs().sum(-1) > 0).all()


# ---------------------------------------------------------------------------- 6. the fingerprint
def test_resume_refuses_another_learner_or_mistake_rule(tmp_path):
    def make(learner, mistake):
        return HGDAgger(
            make_point_env(),
            point_oracle,
            learner,
            gamma=0.05,
            frames_per_iteration=20,
            mistake=mistake,
            progress=False,
        )

    rule_a = lambda td, a, b: (a - b).abs().sum(-1) > 0.05  # noqa: E731
    rule_b = lambda td, a, b: (a - b).abs().sum(-1) > 0.5  # noqa: E731
    make(DecisionTreeLearner(max_depth=6), rule_a).train(1, checkpoint_dir=tmp_path / "ck")
    with pytest.raises(ValueError, match="learner"):
        make(DecisionTreeLearner(max_depth=1), rule_a).train(2, checkpoint_dir=tmp_path / "ck")
    with pytest.raises(ValueError, match="mistake"):
        make(DecisionTreeLearner(max_depth=6), rule_b).train(2, checkpoint_dir=tmp_path / "ck")
    assert len(make(DecisionTreeLearner(max_depth=6), rule_a).train(2, checkpoint_dir=tmp_path / "ck")) == 3


# ---------------------------------------------------------------------------- 7. every file read is verified
def _rewrite(d, name, data: bytes):
    """Replace ``d/name`` and make the manifest match (what a careful hand-edit does)."""
    import hashlib

    (d / name).write_bytes(data)
    mf = json.loads((d / "manifest.json").read_text())
    mf["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    (d / "manifest.json").write_text(json.dumps(mf))


def _records_999(it):
    state = json.loads((it / "state.json").read_text())
    state["records"][-1]["cumulative_labels"] = 999
    return "state.json", json.dumps(state).encode()


def _huge_capacity(it):
    meta = json.loads((it / "data" / "meta.json").read_text())
    meta["min_capacity"] = 2**44  # a 120 TB allocation
    return "data/meta.json", json.dumps(meta).encode()


def _index_rff(it):
    import io

    index = torch.load(it / "data" / "index.pt")
    index["config"]["method"] = "rff"  # the fingerprint says exact
    buf = io.BytesIO()
    torch.save(index, buf)
    return "data/index.pt", buf.getvalue()


@pytest.mark.parametrize(
    "edit, match",
    [
        (_records_999, "state.json.*cumulative_labels"),
        (_huge_capacity, "meta.json.*min_capacity"),
        (_index_rff, "index"),
    ],
)
def test_malformed_content_with_a_matching_manifest_is_named(tmp_path, edit, match):
    ck = tmp_path / "ck"
    mmdil(Oracle()).train(1, checkpoint_dir=ck)
    it = ck / (ck / "LATEST").read_text()
    name, data = edit(it)
    _rewrite((it / name).parent, (it / name).name, data)
    with pytest.raises(ValueError, match=match):
        mmdil(Oracle()).train(2, checkpoint_dir=ck)


def test_only_regular_files_inside_the_directory_are_read(tmp_path):
    ck = tmp_path / "ck"
    mmdil(Oracle()).train(1, checkpoint_dir=ck)
    it = ck / (ck / "LATEST").read_text()
    outside = tmp_path / "state_copy.json"
    outside.write_bytes((it / "state.json").read_bytes())
    (it / "state.json").unlink()
    os.symlink(outside, it / "state.json")
    with pytest.raises(ValueError, match="not a regular file"):
        mmdil(Oracle()).train(2, checkpoint_dir=ck)
    # a damaged pending chunk is named, and not even read without keep_partial
    ck2 = tmp_path / "ck2"
    with pytest.raises(KeyboardInterrupt):
        mmdil(Oracle(fail_at=40 + 5)).train(2, checkpoint_dir=ck2)
    chunk = sorted((ck2 / "pending" / "iteration_0001").glob("*.pt"))[0]
    chunk.write_bytes(b"\0" * 64)
    assert len(mmdil(Oracle()).train(1, checkpoint_dir=ck2)) == 2
    with pytest.raises(KeyboardInterrupt):
        mmdil(Oracle(fail_at=5)).train(2, checkpoint_dir=ck2)
    sorted((ck2 / "pending" / "iteration_0002").glob("*.pt"))[0].write_bytes(b"\0" * 64)
    with pytest.raises(ValueError, match="pending label chunk"):
        mmdil(Oracle()).train(2, checkpoint_dir=ck2, keep_partial=True)


# ---------------------------------------------------------------------------- 9. unusable bandwidths, scalar states
def test_unusable_bandwidths_and_scalar_observations_are_refused():
    for bw in (1e-300, 1e300, 0.0, float("nan")):
        with pytest.raises(ValueError, match="bandwidth"):
            MMDIndex(bandwidth=bw)
    index = MMDIndex(bandwidth_scale=1e-15)
    with pytest.raises(ValueError, match="bandwidth"):
        index.add_partition(torch.randn(10, 2))
    rb = PartitionedReplayBuffer()  # a 1-D tensor of states has no feature dimension: refused, nothing written
    with pytest.raises(ValueError, match="feature dimension"):
        rb.add_partition(TensorDict(observation=torch.randn(3), action=torch.randn(3, 1), batch_size=[3]))
    assert len(rb) == 0 and rb.index.num_partitions == 0


# ---------------------------------------------------------------------------- 16, 17. notes and extras
def test_a_failed_commit_says_where_the_labels_are(tmp_path, monkeypatch):
    from torchrl_mmdil import Checkpoint

    real = Checkpoint.commit

    def disk_full(self, iteration, *a, **k):
        if iteration == 1:
            raise OSError(28, "No space left on device")
        return real(self, iteration, *a, **k)

    monkeypatch.setattr(Checkpoint, "commit", disk_full)
    with pytest.raises(OSError) as info:
        mmdil(Oracle()).train(2, checkpoint_dir=tmp_path / "ck")
    note = " ".join(info.value.__notes__)
    assert "committing iteration 1 failed" in note and "label chunks" in note and "iteration_0001" in note
    assert len(list((tmp_path / "ck" / "pending" / "iteration_0001").glob("*.pt"))) > 0


@pytest.mark.parametrize(
    "module, blocked, extra", [("mmdil_envs", "gymnasium", "[envs]"), ("mmdil_recipes", "hydra", "[recipes]")]
)
@pytest.mark.processes
def test_a_missing_extra_is_named(module, blocked, extra):
    recipes = str(Path(__file__).resolve().parents[1] / "recipes")  # mmdil_recipes is not installed
    code = f"import sys; sys.path.insert(0, {recipes!r}); sys.modules[{blocked!r}] = None; import {module}"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and f"torchrl-mmdil{extra}" in proc.stderr


@pytest.mark.processes
@pytest.mark.parametrize("launcher", ["joblib", "ray"])
def test_a_missing_launcher_plugin_names_its_extra(tmp_path, launcher):
    # the recipe run as a user would, with the plugin hidden: our message, before Hydra's (which names no extra)
    recipe = Path(__file__).resolve().parents[1] / "recipes" / "mmdil.py"
    code = (
        f"import sys; sys.modules['hydra_plugins.hydra_{launcher}_launcher'] = None; "
        f"sys.argv = [{str(recipe)!r}, '-m', 'hydra/launcher={launcher}', 'seed=0,1']; "
        f"sys.path.insert(0, {str(recipe.parent)!r}); "  # as python <script> sets it
        f"import runpy; runpy.run_path({str(recipe)!r}, run_name='__main__')"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode != 0 and "torchrl-mmdil[distributed]" in proc.stderr, proc.stderr[-2000:]


# ---------------------------------------------------------------------------- 15. one validation style
@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(frames_per_iteration=2.5), "frames_per_iteration"),
        (dict(frames_per_iteration="20"), "frames_per_iteration"),
        (dict(frames_per_iteration=None), "frames_per_iteration"),
        (dict(seed=1.7), "seed"),
        (dict(seed="x"), "seed"),
    ],
)
def test_loop_parameters_are_integers_or_refused(kw, name):
    args = {**dict(alpha=0.0, gamma=0.05, frames_per_iteration=40, progress=False), **kw}
    with pytest.raises(ValueError, match=name):
        MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(), **args)


@pytest.mark.parametrize(
    "kw, name",
    [
        (dict(iterations=1.5), "iterations"),
        (dict(iterations=float("nan")), "iterations"),
        (dict(iterations=1, label_budget=10.0), "label_budget"),
        (dict(iterations=1, keep_partial="maybe"), "keep_partial"),
        (dict(iterations=1, demonstration_frames=2.5), "demonstration_frames"),
    ],
)
def test_train_arguments_are_checked_before_the_oracle_is_asked(kw, name):
    oracle = Oracle()
    with pytest.raises(ValueError, match=name):
        mmdil(oracle).train(**kw)
    assert oracle.calls == 0


def test_other_bad_arguments_name_themselves(tmp_path):
    from torchrl_mmdil import MMDMixturePolicy

    with pytest.raises(ValueError, match="seed"):
        MMDIndex(seed=None)
    with pytest.raises(ValueError, match="index"):
        MMDMixturePolicy([point_oracle], index=None)
    with pytest.raises(ValueError, match="demonstrations"):
        mmdil(Oracle()).train(1, demonstrations={"observation": torch.zeros(3, 2)})
    algo = mmdil(Oracle())
    algo.train(3, checkpoint_dir=tmp_path / "ck")
    with pytest.raises(ValueError, match="already holds iterations 0-3"):
        mmdil(Oracle()).train(2, checkpoint_dir=tmp_path / "ck")


def test_an_env_whose_package_is_missing_names_its_extra(monkeypatch):
    """``env=panda_reach`` without panda-gym: the error names the extra that installs it (it named none)."""
    import sys

    from mmdil_recipes.wiring import _gym

    monkeypatch.setitem(sys.modules, "panda_gym", None)  # as if not installed
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'torchrl-mmdil\[panda\]'"):
        _gym("panda_gym:PandaReach-v3", flatten=True)
