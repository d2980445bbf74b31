import os

import pytest
import torch
from tensordict import TensorDict

from torchrl_mmdil import MMDIndex, PartitionedReplayBuffer, as_pairs


def pairs(n, shift=0.0, d=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return as_pairs(torch.randn(n, d, generator=g) + shift, torch.rand(n, 2, generator=g))


def test_partitions_are_whole_and_index_in_sync():
    rb = PartitionedReplayBuffer(min_capacity=4)
    a, b = pairs(10), pairs(5, shift=4.0, seed=1)
    assert rb.add_partition(a) == 0 and rb.add_partition(b) == 1
    assert torch.equal(rb[0]["observation"], a["observation"]) and torch.equal(rb[1]["action"], b["action"])
    more = pairs(20, shift=4.0, seed=2)
    rb.extend(1, more)  # grows past its capacity
    assert rb.sizes == [10, 25] == rb.index.sizes
    assert torch.equal(rb[1]["observation"], torch.cat([b["observation"], more["observation"]]))
    ref = MMDIndex()
    ref.add_partition(a["observation"])
    ref.add_partition(torch.cat([b["observation"], more["observation"]]))
    q = torch.randn(6, 3)
    assert torch.allclose(rb.index.index(q), ref.index(q), atol=1e-6)
    assert torch.equal(rb.all()["observation"], torch.cat([rb[0]["observation"], rb[1]["observation"]]))


def test_sampling_across_partitions():
    rb = PartitionedReplayBuffer()
    rb.add_partition(as_pairs(torch.zeros(300, 1), torch.zeros(300, 1)))
    rb.add_partition(as_pairs(torch.ones(100, 1), torch.ones(100, 1)))
    s = rb.sample(2000, generator=torch.Generator().manual_seed(0))
    assert s.batch_size == (2000,)
    assert abs(s["action"].mean().item() - 0.25) < 0.04  # by size: 100 of 400 points have action 1
    u = rb.sample(2000, weighting="uniform", generator=torch.Generator().manual_seed(0))
    assert abs(u["action"].mean().item() - 0.5) < 0.04
    assert torch.equal(s["observation"], s["action"])  # pairs stay paired


def test_dumps_loads_round_trip(tmp_path):
    rb = PartitionedReplayBuffer(index=MMDIndex(bandwidth_scale=0.5))
    rb.add_partition(pairs(12))
    rb.add_partition(pairs(7, shift=3.0, seed=1))
    rb.extend(0, pairs(3, seed=3))
    rb.dumps(tmp_path / "rb")
    back = PartitionedReplayBuffer.loads(tmp_path / "rb")
    assert back.sizes == rb.sizes
    for k in range(2):
        for key in ("observation", "action"):
            assert torch.equal(back[k][key], rb[k][key])
    assert back.index.bandwidth == rb.index.bandwidth
    assert torch.equal(back.index.mean, rb.index.mean) and torch.equal(back.index.std, rb.index.std)
    assert back.index._self_sums == rb.index._self_sums  # partition 0 grew by extend: summed in pieces
    g = torch.Generator().manual_seed(0)
    for _ in range(20):  # the few-states path and the batched one answer as the saved index did
        for n in (5, 500):
            q = torch.randn(n, 3, generator=g)
            assert torch.equal(back.index.index(q), rb.index.index(q))
    back.add_partition(pairs(4, seed=9))  # still usable
    assert back.index.num_partitions == 3


def test_invalid_data_raises():
    rb = PartitionedReplayBuffer()
    with pytest.raises(ValueError, match="empty"):
        rb.add_partition(as_pairs(torch.zeros(0, 3), torch.zeros(0, 2)))
    with pytest.raises(ValueError, match="action_key"):
        rb.add_partition(TensorDict(observation=torch.zeros(3, 3), batch_size=[3]))
    with pytest.raises(ValueError, match="NaN"):
        rb.add_partition(as_pairs(torch.full((2, 3), float("nan")), torch.zeros(2, 2)))
    rb.add_partition(pairs(4))
    with pytest.raises(ValueError, match="observation of shape"):
        rb.add_partition(pairs(4, d=5))
    with pytest.raises(ValueError, match="action"):
        rb.add_partition(as_pairs(torch.zeros(2, 3), torch.zeros(2, 1)))
    with pytest.raises(ValueError, match="partition"):
        rb.extend(5, pairs(2))
    with pytest.raises(ValueError, match="batch"):
        as_pairs(torch.zeros(3, 3), torch.zeros(2, 2))
    assert rb.sizes == [4]  # failed writes left nothing behind


def _dump(tmp_path):
    rb = PartitionedReplayBuffer()
    rb.add_partition(pairs(12))
    rb.add_partition(pairs(7, shift=3.0, seed=1))
    rb.dumps(tmp_path / "rb")
    return rb, tmp_path / "rb"


class _Payload:  # unpickling this runs code
    def __reduce__(self):
        import os

        return (os.system, ("touch PWNED",))


@pytest.mark.parametrize("name", ["index.pt", "partition_0000.pt"])
def test_a_pickle_payload_is_refused_even_with_a_matching_manifest(tmp_path, name, monkeypatch):
    import hashlib
    import json
    import pickle

    _, path = _dump(tmp_path)
    monkeypatch.chdir(tmp_path)
    data = pickle.dumps(_Payload())
    (path / name).write_bytes(data)
    manifest = json.loads((path / "manifest.json").read_text())  # an attacker rewrites the manifest too
    manifest["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=f"{name}.* holds more than tensors .*never unpickles") as e:
        PartitionedReplayBuffer.loads(path)
    assert not (tmp_path / "PWNED").exists()
    # torch's advice to load it with weights_only=False (which would run it) is not passed on
    assert "weights_only" not in str(e.value) and "Re-running" not in str(e.value) and "trust" not in str(e.value)


@pytest.mark.parametrize("damage", ["truncate", "zero", "delete", "flip"])
@pytest.mark.parametrize("name", ["index.pt", "partition_0001.pt", "meta.json"])
def test_damaged_files_are_named(tmp_path, damage, name):
    _, path = _dump(tmp_path)
    f = path / name
    data = f.read_bytes()
    if damage == "truncate":
        f.write_bytes(data[: len(data) // 2])
    elif damage == "zero":
        f.write_bytes(bytes(len(data)))
    elif damage == "delete":
        f.unlink()
    else:
        f.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    with pytest.raises(ValueError, match=name):
        PartitionedReplayBuffer.loads(path)


def test_tampered_self_terms_are_caught_against_the_data(tmp_path):
    import hashlib
    import io
    import json

    _, path = _dump(tmp_path)
    state = torch.load(path / "index.pt", weights_only=True)
    state["self_sums"][1] *= 1.5
    buf = io.BytesIO()
    torch.save(state, buf)
    (path / "index.pt").write_bytes(buf.getvalue())
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"]["index.pt"] = {"sha256": hashlib.sha256(buf.getvalue()).hexdigest(), "size": len(buf.getvalue())}
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="self term"):
        PartitionedReplayBuffer.loads(path)


def test_a_refused_write_changes_nothing():
    rb = PartitionedReplayBuffer()
    rb.add_partition(pairs(5))
    before_index = rb.index.index(torch.zeros(2, 3))
    ints = TensorDict(observation=torch.zeros(3, 3), action=torch.zeros(3, 2, dtype=torch.long), batch_size=[3])
    with pytest.raises(ValueError, match="dtype"):
        rb.extend(0, ints)
    with pytest.raises(ValueError, match="dtype"):
        rb.add_partition(ints)
    with pytest.raises(ValueError, match="NaN"):
        rb.extend(0, as_pairs(torch.full((2, 3), float("nan")), torch.zeros(2, 2)))
    assert rb.sizes == [5] and rb.index.sizes == [5]
    assert torch.equal(rb.index.index(torch.zeros(2, 3)), before_index)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_childs_writes_stay_in_the_child(tmp_path):
    # torchrl's default storage keeps its length in shared memory: a child's extend moved the parent's length over
    # rows the parent never received ([25, 20] with an index saying [20, 20], uninitialised values, a dump that failed)
    torch.manual_seed(0)
    rb = PartitionedReplayBuffer()
    rb.add_partition(as_pairs(torch.randn(20, 4), torch.rand(20, 2)))
    rb.add_partition(as_pairs(torch.randn(20, 4), torch.rand(20, 2)))
    before = rb.all().clone()
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: its own buffer grows, consistently
        try:
            # one thread: a fork of a process whose OpenMP pool ran (an earlier test in this worker) deadlocks in
            # the child's first parallel op otherwise
            torch.set_num_threads(1)
            rb.extend(0, as_pairs(torch.randn(5, 4), torch.rand(5, 2)))
            rb.add_partition(as_pairs(torch.randn(3, 4), torch.rand(3, 2)))
            ok = rb.sizes == [25, 20, 3] and rb.index.sizes == [25, 20, 3] and rb[0].shape[0] == 25
        except BaseException:
            ok = False
        os.write(write, b"1" if ok else b"0")
        os._exit(0)
    os.close(write)
    _, status = os.waitpid(pid, 0)
    assert os.read(read, 1) == b"1" and status == 0
    assert rb.sizes == [20, 20] and rb.index.sizes == [20, 20]
    assert torch.equal(rb.all()["observation"], before["observation"])
    rb.extend(0, as_pairs(torch.randn(2, 4), torch.rand(2, 2)))  # the parent's next write lands after its own rows
    assert rb.sizes == [22, 20] and torch.equal(rb[0]["observation"][:20], before["observation"][:20])
    rb.dumps(tmp_path / "dump")
    back = PartitionedReplayBuffer.loads(tmp_path / "dump")
    assert back.sizes == [22, 20] and torch.equal(back.all()["observation"], rb.all()["observation"])
