"""The session log (train(record_steps=True)): every collected step on disk, crash-safe, exported to Minari and read
back by minari and torchrl, and a Minari dataset as D_0."""

import json
import os
import subprocess
import sys

import pytest
import torch
from conftest import SESSION_LOOPS as LOOPS
from conftest import InterruptingOracle as Oracle
from conftest import make_point_env
from tensordict import TensorDict

from torchrl_mmdil import MMDIL, DecisionTreeLearner
from torchrl_mmdil.session import read_session, session_buffer, session_gaps

minari = pytest.importorskip("minari")

from torchrl_mmdil.export import demonstrations_from, to_minari  # noqa: E402


def same(a: TensorDict, b: TensorDict) -> bool:
    """Every column equal, NaN where NaN."""
    return set(a.keys()) == set(b.keys()) and all(
        torch.equal(torch.nan_to_num(a[k].float(), nan=-7.0), torch.nan_to_num(b[k].float(), nan=-7.0))
        for k in a.keys()
    )


@pytest.mark.parametrize("name", ["mmdil", "hgdagger"])
def test_the_log_holds_every_step_as_the_records_count_them(tmp_path, name):
    loop = LOOPS[name](Oracle())
    records = loop.train(3, demonstration_frames=30, checkpoint_dir=tmp_path / "ck", record_steps=True)
    rows = read_session(tmp_path / "ck")
    assert rows.shape[0] == sum(r.steps for r in records)
    for r in records:
        mine = rows[rows["iteration"] == r.iteration]
        assert mine.shape[0] == r.steps
        assert int(mine["queried"].sum()) == r.queries and int(mine["intervened"].sum()) == r.interventions
        assert int(mine["labelled"].sum()) == r.labels
        if r.iteration:  # the executed action is the oracle's exactly where it took over, the learner's elsewhere
            took = mine["intervened"]
            assert torch.equal(mine["action"][took], mine["oracle_action"][took])
            assert torch.equal(mine["action"][~took], mine["learner_action"][~took])
            assert torch.isnan(mine["oracle_action"][~mine["queried"]]).all()
    labelled = rows[rows["labelled"]]  # the stored labels, bit for bit, in order
    data = loop.buffer.all()
    assert torch.equal(labelled["observation"], data["observation"]) and torch.equal(
        labelled["oracle_action"], data["action"]
    )
    # episodes: a new one at each iteration's start and after every done; frames count from 0 within one
    starts = torch.ones(rows.shape[0], dtype=torch.bool)
    starts[1:] = rows["done"][:-1] | (rows["iteration"][1:] != rows["iteration"][:-1])
    assert torch.equal(rows["frame"] == 0, starts)
    assert torch.equal(rows["episode"], starts.cumsum(0) - 1)
    assert torch.equal(rows["next_observation"][:-1][~starts[1:]], rows["observation"][1:][~starts[1:]])
    assert len(session_buffer(tmp_path / "ck")) == rows.shape[0]


def test_a_resumed_session_logs_what_an_uninterrupted_one_does(tmp_path, monkeypatch):
    from torchrl_mmdil import checkpoint as ckmod

    ref = LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ref", record_steps=True)
    with pytest.raises(KeyboardInterrupt):  # interrupted in iteration 2, with labels in flight
        LOOPS["mmdil"](Oracle(fail_at=60)).train(3, checkpoint_dir=tmp_path / "ck", record_steps=True)
    # killed after iteration 2's steps were written and before its commit: on resume they are not the log's
    real = ckmod.Checkpoint._commit

    def dies_after_the_steps(self, iteration, buffer, records, loop_state, rng, steps=None):
        if iteration == 2:
            raise SystemExit("killed")
        return real(self, iteration, buffer, records, loop_state, rng, steps)

    monkeypatch.setattr(ckmod.Checkpoint, "_commit", dies_after_the_steps)
    with pytest.raises(SystemExit):
        LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck", record_steps=True)
    assert (tmp_path / "ck" / "steps" / "iteration_0002").is_dir()  # written, not committed
    monkeypatch.setattr(ckmod.Checkpoint, "_commit", real)
    with pytest.raises(ValueError, match="record_steps"):  # a resume must keep logging
        LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck")
    again = LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck", record_steps=True)
    assert [r.as_dict() for r in again] == [r.as_dict() for r in ref]
    assert same(read_session(tmp_path / "ck"), read_session(tmp_path / "ref"))
    # and exports the same LeRobot dataset, file for file (the export is a function of the log alone)
    from torchrl_mmdil.export import to_lerobot

    resumed, whole = (to_lerobot(tmp_path / n, tmp_path / "lr", f"me/{n}") for n in ("ck", "ref"))
    files = sorted(p.relative_to(whole) for p in whole.rglob("*") if p.is_file())
    assert len(files) == 5 and files == sorted(p.relative_to(resumed) for p in resumed.rglob("*") if p.is_file())
    assert all((resumed / f).read_bytes() == (whole / f).read_bytes() for f in files)


def test_exported_to_minari_it_reads_back_with_minari_and_torchrl(tmp_path, monkeypatch):
    from torchrl.data.datasets import MinariExperienceReplay

    records = LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck", record_steps=True)
    rows = read_session(tmp_path / "ck")
    ds = to_minari(tmp_path / "ck", tmp_path / "minari", "mmdil/point-v0")
    assert ds.total_steps == rows.shape[0] == sum(r.steps for r in records)
    assert ds.total_episodes == int(rows["episode"].max()) + 1
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    loaded = minari.load_dataset("mmdil/point-v0")
    eps = list(loaded.iterate_episodes())
    assert [len(e.actions) for e in eps] == torch.bincount(rows["episode"]).tolist()  # split where the env reset
    cat = lambda f: torch.cat([torch.as_tensor(f(e)) for e in eps])  # noqa: E731
    assert torch.equal(cat(lambda e: e.observations[:-1]), rows["observation"])
    assert torch.equal(cat(lambda e: e.actions), rows["action"])
    assert int(cat(lambda e: e.infos["intervened"][:-1]).sum()) == sum(r.interventions for r in records)
    assert int(cat(lambda e: e.infos["queried"][:-1]).sum()) == sum(r.queries for r in records)
    ends = torch.tensor([bool(e.terminations[-1] or e.truncations[-1]) for e in eps])
    assert ends.all()  # every episode ends: the env's flag, or the iteration's end (truncated)
    # torchrl's reader finds every step and every column (TED layout: the step data under "info")
    data = MinariExperienceReplay(
        "mmdil/point-v0", batch_size=8, root=tmp_path / "torchrl", load_from_local_minari=True
    )[:]
    assert data.shape[0] == rows.shape[0]
    assert {"intervened", "queried", "labelled", "oracle_action", "novelty", "threshold"} <= set(data["info"].keys())
    assert data["info", "oracle_action"].shape == rows["oracle_action"].shape
    with pytest.raises(ValueError, match="exists"):  # nothing overwritten
        to_minari(tmp_path / "ck", tmp_path / "minari", "mmdil/point-v0")


@pytest.mark.xfail(
    strict=True,
    reason="torchrl 0.15's MinariExperienceReplay fills its storage with memmap_like, which copies no content: every "
    "value it returns is 0 (minari's own reader gives the values). This passes, and so fails as strict, once fixed.",
)
def test_torchrls_minari_reader_gives_the_values(tmp_path, monkeypatch):
    from torchrl.data.datasets import MinariExperienceReplay

    records = LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    to_minari(tmp_path / "ck", tmp_path / "minari", "mmdil/point-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    data = MinariExperienceReplay(
        "mmdil/point-v0", batch_size=8, root=tmp_path / "torchrl", load_from_local_minari=True
    )[:]
    rows = read_session(tmp_path / "ck")
    assert int(data["info", "intervened"].sum()) == sum(r.interventions for r in records)
    assert torch.equal(data["observation"], rows["observation"])


def test_a_minari_dataset_as_d0_trains_the_same_pi0_as_the_same_pairs(tmp_path):
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    to_minari(tmp_path / "ck", tmp_path / "minari", "mmdil/demo-v0")
    path = tmp_path / "minari" / "mmdil" / "demo-v0"
    pairs = demonstrations_from(path)
    rows = read_session(tmp_path / "ck")  # the session's labels are the demonstrations
    assert torch.equal(pairs["observation"], rows["observation"][rows["labelled"]])
    assert torch.equal(pairs["action"], rows["oracle_action"][rows["labelled"]])
    probe = torch.randn(50, 2, generator=torch.Generator().manual_seed(0))
    answers = []
    for demo in (pairs.clone(), str(path), minari.MinariDataset(path / "data")):
        loop = LOOPS["mmdil"](Oracle())
        first = loop.train(0, demonstrations=demo)
        assert torch.equal(loop.buffer[0]["observation"], pairs["observation"])
        answers.append(first[0].policy(TensorDict(observation=probe, batch_size=[50]))["action"])
    assert torch.equal(answers[0], answers[1]) and torch.equal(answers[0], answers[2])


def test_bad_input_is_named_before_the_oracle_is_asked(tmp_path, monkeypatch):
    from torchrl.envs import GymEnv

    import mmdil_envs  # noqa: F401  (registers the car)

    asked = Oracle(fail_at=1)  # any question raises
    with pytest.raises(ValueError, match="record_steps=True keeps the steps in checkpoint_dir"):
        LOOPS["mmdil"](asked).train(1, record_steps=True)
    with pytest.raises(ValueError, match="record_steps must be True or False"):
        LOOPS["mmdil"](asked).train(1, checkpoint_dir=tmp_path / "x", record_steps="yes")
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "plain")
    with pytest.raises(ValueError, match="no session log"):
        read_session(tmp_path / "plain")
    to_minari(tmp_path / "ck", tmp_path / "minari", "mmdil/demo-v0")
    path = tmp_path / "minari" / "mmdil" / "demo-v0"
    car = MMDIL(GymEnv("mmdil/CarPedal-v0"), asked, DecisionTreeLearner(max_depth=3), alpha=0.2, gamma=0.1,
                frames_per_iteration=20, progress=False)  # fmt: skip
    with pytest.raises(ValueError, match="observation 'observation' has width \\(2,\\), the env's is \\(4,\\)"):
        car.train(1, demonstrations=str(path))
    with pytest.raises(ValueError, match=r"not a LeRobot \(meta/info.json\) or Minari \(data/metadata.json\) dataset"):
        LOOPS["mmdil"](asked).train(1, demonstrations=str(tmp_path))
    # a Minari dataset with a NaN observation: refused as any demonstration is
    import gymnasium as gym
    import numpy as np
    from minari.data_collector import EpisodeBuffer

    obs = np.zeros((6, 2), np.float32)
    obs[2, 1] = np.nan
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "nan"))
    box = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    with pytest.warns(UserWarning):  # minari's advice on metadata
        nan = minari.create_dataset_from_buffers(
            "mmdil/nan-v0", [EpisodeBuffer(id=0, observations=obs, actions=np.zeros((5, 2), np.float32),
                                           rewards=[0.0] * 5, terminations=[False] * 4 + [True],
                                           truncations=[False] * 5)],
            observation_space=box, action_space=box,
        )  # fmt: skip
    with pytest.raises(ValueError, match="contain NaN"):
        LOOPS["mmdil"](asked).train(1, demonstrations=nan)
    # a step file changed on disk is named
    step = tmp_path / "ck" / "steps" / "iteration_0000" / "observation.memmap"
    data = bytearray(step.read_bytes())
    data[:4] = b"\x00\x00\xc0\x7f"
    step.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="observation.memmap does not match its sha256"):
        read_session(tmp_path / "ck")
    monkeypatch.setitem(sys.modules, "minari", None)  # the extra missing: named
    with pytest.raises(ImportError, match=r"torchrl-mmdil\[minari\]"):
        to_minari(tmp_path / "plain", tmp_path / "m2")
    assert asked.calls == 0


@pytest.mark.processes
def test_the_export_command(tmp_path):
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    cmd = [sys.executable, "-m", "torchrl_mmdil.export", str(tmp_path / "ck"), "--format", "minari"]
    ok = subprocess.run([*cmd, "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr[-2000:]
    assert "wrote" in ok.stdout and "80 steps" in ok.stdout
    meta = json.loads((tmp_path / "out" / "torchrl_mmdil" / "session-v0" / "data" / "metadata.json").read_text())
    assert meta["total_steps"] == 80
    again = subprocess.run([*cmd, "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=300)
    assert again.returncode == 2 and "exists" in again.stderr
    lerobot = subprocess.run([*cmd[:-1], "lerobot", "--out", str(tmp_path / "lr"), "--dataset-id", "me/run"],
                             capture_output=True, text=True, timeout=300)  # fmt: skip
    assert lerobot.returncode == 0, lerobot.stderr[-2000:]
    assert "wrote" in lerobot.stdout and "80 steps" in lerobot.stdout
    assert json.loads((tmp_path / "lr" / "me" / "run" / "meta" / "info.json").read_text())["total_frames"] == 80
    unknown = subprocess.run([*cmd[:-1], "hdf5", "--out", str(tmp_path / "h")], capture_output=True, text=True,
                             timeout=300)  # fmt: skip
    assert unknown.returncode == 2 and "--format must be one of lerobot, minari" in unknown.stderr
    assert not (tmp_path / "h").exists()
    assert os.environ.get("MINARI_DATASETS_PATH") is None or "out" not in os.environ["MINARI_DATASETS_PATH"]


def test_a_d0_kept_whole_from_a_killed_commit_is_logged_if_its_steps_were_written_whole(tmp_path, monkeypatch):
    # killed while committing D_0, resumed with keep_partial=True: every answer is kept (nothing asked again); the
    # steps that run wrote whole are adopted (they hold exactly those labels), else the log says they were lost
    from torchrl_mmdil import checkpoint as ckmod
    from torchrl_mmdil import session as sessmod
    from torchrl_mmdil.algorithms import checkpointing

    ref = LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "ref", record_steps=True)
    real_commit, real_write = ckmod.Checkpoint._commit, sessmod.write_iteration

    def dies_at_d0(self, iteration, *args, **kwargs):
        raise SystemExit("killed")

    monkeypatch.setattr(ckmod.Checkpoint, "_commit", dies_at_d0)  # D_0's steps written whole, its commit not
    with pytest.raises(SystemExit):
        LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "a", record_steps=True)
    monkeypatch.setattr(ckmod.Checkpoint, "_commit", real_commit)
    oracle = Oracle()
    again = LOOPS["mmdil"](oracle).train(2, checkpoint_dir=tmp_path / "a", record_steps=True, keep_partial=True)
    assert [r.as_dict() for r in again] == [r.as_dict() for r in ref] and oracle.calls == 80  # D_0 not asked again
    assert same(read_session(tmp_path / "a"), read_session(tmp_path / "ref"))

    def dies_writing(checkpoint_dir, iteration, rows):  # killed while D_0's steps were being written
        raise SystemExit("killed")

    monkeypatch.setattr(checkpointing, "write_iteration", dies_writing)
    with pytest.raises(SystemExit):
        LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "b", record_steps=True)
    monkeypatch.setattr(checkpointing, "write_iteration", real_write)
    again = LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "b", record_steps=True, keep_partial=True)
    assert [r.as_dict() for r in again] == [r.as_dict() for r in ref]
    rows = read_session(tmp_path / "b")
    assert rows["iteration"].unique().tolist() == [1, 2]  # D_0's steps: lost, and said so
    state = ckmod.Checkpoint(tmp_path / "b", {}).read_state()
    assert state["steps"][0] == {"iteration": 0, "rows": 0, "episodes": [0, 0], "files": {}, "lost": True}


def test_the_log_is_checked_on_resume_and_only_its_own_files_are_tidied(tmp_path):
    from torchrl_mmdil import RobotGatedDAgger

    LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    (tmp_path / "ck" / "steps" / "my_notes.txt").write_text("mine")
    step = tmp_path / "ck" / "steps" / "iteration_0001" / "action.memmap"
    step.write_bytes(b"\x00" * len(step.read_bytes()))
    damaged = step.read_bytes()
    # found on resume, and left out with a warning: a damaged by-product never keeps the labels from being resumed;
    # its files are set aside whole (the answers that did not become labels live only there), not removed
    with pytest.warns(UserWarning, match=r"iteration 1 are damaged and left out of the log \(set aside in .*"
                      r"quarantine/steps/iteration_0001\): .*action.memmap does not match"):  # fmt: skip
        records = LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck", record_steps=True)
    assert len(records) == 3
    aside = tmp_path / "ck" / "quarantine" / "steps" / "iteration_0001"
    assert (aside / "action.memmap").read_bytes() == damaged and (aside / "meta.json").is_file()
    # every reader says which iteration is missing, and why
    with pytest.warns(UserWarning, match=r"lacks the steps of iterations \[1\]: 1: damaged .*quarantine"):
        logged = read_session(tmp_path / "ck")
    assert logged["iteration"].unique().tolist() == [0, 2]
    assert list(session_gaps(tmp_path / "ck")) == [1]
    assert (tmp_path / "ck" / "steps" / "my_notes.txt").read_text() == "mine"
    (tmp_path / "ck" / "steps" / "iteration_0002" / "notes.txt").write_text("an added file is not damage")
    with pytest.warns(UserWarning, match=r"iterations \[1\]"):
        assert same(read_session(tmp_path / "ck"), logged)
    assert len(LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck", record_steps=True)) == 4
    assert (tmp_path / "ck" / "steps" / "iteration_0002" / "notes.txt").is_file()  # resumed: not set aside
    (tmp_path / "ck" / "steps" / "iteration_0002" / "action.memmap").unlink()
    with pytest.raises(ValueError, match=r"lacks \['action.memmap'\], which its commit lists"):
        read_session(tmp_path / "ck")
    # a run trained without the log cannot start one when resumed (its steps so far were not kept)
    LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "plain")
    with pytest.raises(ValueError, match="record_steps: checkpoint False vs now True"):
        LOOPS["mmdil"](Oracle()).train(2, checkpoint_dir=tmp_path / "plain", record_steps=True)
    with pytest.raises(ValueError, match="does not exist"):
        read_session(tmp_path / "nowhere")
    demo = TensorDict(observation=torch.randn(20, 2), action=torch.rand(20, 2), batch_size=[20])
    loop = LOOPS["mmdil"](Oracle())
    loop.train(0, checkpoint_dir=tmp_path / "driven", record_steps=True)  # this loop drove a D_0 once ...
    with pytest.raises(ValueError, match="trains once"):  # ... and is not trained again from another D_0
        loop.train(0, demonstrations=demo, checkpoint_dir=tmp_path / "given", record_steps=True)
    LOOPS["mmdil"](Oracle()).train(0, demonstrations=demo, checkpoint_dir=tmp_path / "given", record_steps=True)
    with pytest.raises(ValueError, match="is empty: no step was collected yet"):  # a given D_0 has no steps
        read_session(tmp_path / "given")
    # a novelty gate's score is the novelty column (the mixture's MMD key is NaN in its batches)
    gated = RobotGatedDAgger(make_point_env(), Oracle(), DecisionTreeLearner(max_depth=4), gamma=0.1, novelty="knn",
                             query_rate=0.3, frames_per_iteration=40, seed=3, progress=False)  # fmt: skip
    records = gated.train(1, checkpoint_dir=tmp_path / "gated", record_steps=True)
    rows = read_session(tmp_path / "gated")
    it1 = rows[rows["iteration"] == 1]
    assert torch.isfinite(it1["novelty"]).all() and torch.isfinite(it1["threshold"]).all()
    assert torch.equal(it1["novelty"], records[1].rollout.get(("mmdil", "novelty")))


def test_a_bad_dataset_id_or_out_is_refused_before_anything_is_written(tmp_path):
    LOOPS["hgdagger"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck", record_steps=True)
    for bad in ("noversion", "a b-v0", "../../escape-v0", str(tmp_path / "abs-v0")):
        with pytest.raises(ValueError, match="dataset_id must be a Minari dataset id"):
            to_minari(tmp_path / "ck", tmp_path / "out", bad)
    assert not (tmp_path / "out").exists() and not (tmp_path / "abs-v0").exists()
    (tmp_path / "afile").write_text("")
    with pytest.raises(ValueError, match="is not a directory"):
        to_minari(tmp_path / "ck", tmp_path / "afile")


def test_rows_of_several_streams_number_their_episodes_and_frames():
    # a [workers, T] batch (local or Ray workers; a batched env): each stream starts an episode, and one starts
    # after every done; hand-worked: stream 0 ends an episode at t = 1, stream 1 at t = 2
    from torchrl_mmdil.session import check_loggable, flag_column, session_rows

    T = 4
    done = torch.tensor([[0, 1, 0, 0], [0, 0, 1, 0]], dtype=torch.bool)[..., None]
    obs = torch.arange(8.0).reshape(2, T, 1).expand(2, T, 2)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.zeros(2, T, 2),
            ("next", "observation"): obs + 100,
            ("next", "done"): done,
            ("next", "terminated"): done,
            ("next", "reward"): torch.ones(2, T, 1),
        },
        batch_size=[2, T],
    )
    rows = session_rows(batch, iteration=3, first_episode=5)
    assert rows["episode"].tolist() == [5, 5, 6, 6, 7, 7, 7, 8]
    assert rows["frame"].tolist() == [0, 1, 0, 1, 0, 1, 2, 0]
    assert rows["cut"].tolist() == [False, False, False, True, False, False, False, True]
    assert torch.equal(rows["observation"][:, 0], torch.arange(8.0)) and (rows["iteration"] == 3).all()
    assert rows["intervened"].all() and torch.isnan(rows["learner_action"]).all()  # no gate: the oracle drove
    # a flag named like one of the log's own columns gets a column of its own; two flags of one column are refused
    assert flag_column("episode") == "env_episode" and flag_column(("a", "b")) == "a_b"
    check_loggable(make_point_env(), ("episode", "cut"))
    with pytest.raises(ValueError, match=r"safety_keys: 'a_b' and \('a', 'b'\) would both be logged as 'a_b'"):
        check_loggable(make_point_env(), ("a_b", ("a", "b")))


def test_a_plain_minari_dataset_gives_its_observations_and_actions(tmp_path, monkeypatch):
    import gymnasium as gym
    import numpy as np
    from minari.data_collector import EpisodeBuffer

    g = np.random.default_rng(0)
    obs, act = g.standard_normal((2, 7, 2)).astype(np.float32), g.uniform(-1, 1, (2, 6, 2)).astype(np.float32)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    box = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    infos = {"labelled": np.zeros(7, bool), "oracle_action": np.zeros((7, 2), np.float32)}  # not a session's
    with pytest.warns(UserWarning):
        ds = minari.create_dataset_from_buffers(
            "other/plain-v0",
            [EpisodeBuffer(id=i, observations=obs[i], actions=act[i], rewards=[0.0] * 6, terminations=[False] * 5 + [True],
                           truncations=[False] * 6, infos=infos) for i in range(2)],
            observation_space=box, action_space=box,
        )  # fmt: skip
    pairs = demonstrations_from(ds)
    assert torch.equal(pairs["observation"], torch.as_tensor(obs[:, :-1].reshape(-1, 2)))
    assert torch.equal(pairs["action"], torch.as_tensor(act.reshape(-1, 2)))
