"""Checkpoints: resume == uninterrupted, labels in flight kept, arguments checked, nothing redone."""

import pytest
import torch
from conftest import make_point_env, point_oracle

from torchrl_mmdil import BC, MMDIL, DAgger, DecisionTreeLearner, HGDAgger, RobotGatedDAgger


class Oracle:
    """point_oracle that counts the rows it answered and can raise at a given call."""

    def __init__(self, fail_at=None, error=KeyboardInterrupt, fail_in=None):
        self.calls, self.rows, self.fail_at, self.error = 0, 0, fail_at, error
        self.fail_in, self.iteration, self.calls_in = fail_in, 0, {}  # fail_in: (iteration, its k-th call)

    def start_iteration(self, i):  # the oracle contract's optional hook: the loop says which iteration runs
        self.iteration = i

    def __call__(self, obs):
        self.calls += 1
        self.calls_in[self.iteration] = self.calls_in.get(self.iteration, 0) + 1
        if self.fail_at is not None and self.calls == self.fail_at:
            raise self.error()
        if self.fail_in is not None and (self.iteration, self.calls_in[self.iteration]) == self.fail_in:
            raise self.error()
        self.rows += obs.reshape(-1, obs.shape[-1]).shape[0]
        return point_oracle(obs)


LOOPS = {
    "mmdil": lambda o, **kw: MMDIL(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        alpha=0.0,
        gamma=0.05,
        frames_per_iteration=40,
        progress=False,
        **kw,
    ),
    "mmdil-paper": lambda o, **kw: MMDIL(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        alpha=0.2,
        gamma=0.1,
        frames_per_iteration=40,
        progress=False,
        variant="paper",
        **kw,
    ),
    "hgdagger": lambda o, **kw: HGDAgger(
        make_point_env(), o, DecisionTreeLearner(max_depth=4), gamma=0.05, frames_per_iteration=40, progress=False, **kw
    ),
    "dagger": lambda o, **kw: DAgger(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        frames_per_iteration=40,
        beta_schedule=0.5,
        progress=False,
        **kw,
    ),
    "bc": lambda o, **kw: BC(
        make_point_env(), o, DecisionTreeLearner(max_depth=4), frames_per_iteration=40, progress=False, **kw
    ),
    # a tracked query threshold and a novelty refit on the data: both must come back as they were
    "mmdil-rate": lambda o, **kw: MMDIL(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        alpha=None,
        gamma=0.05,
        query_rate=0.3,
        frames_per_iteration=40,
        progress=False,
        **kw,
    ),
    "gated-ensemble": lambda o, **kw: RobotGatedDAgger(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        gamma=0.05,
        frames_per_iteration=40,
        novelty="ensemble",
        query_rate=0.3,
        progress=False,
        **kw,
    ),
    "gated-knn": lambda o, **kw: RobotGatedDAgger(
        make_point_env(),
        o,
        DecisionTreeLearner(max_depth=4),
        gamma=0.05,
        frames_per_iteration=40,
        novelty="knn",
        query_rate=0.3,
        progress=False,
        **kw,
    ),
}


RATED = ("mmdil-rate", "gated-ensemble", "gated-knn")


def data(algo):
    return [algo.buffer[k] for k in range(len(algo.buffer))]


@pytest.mark.parametrize("name", list(LOOPS))
def test_resume_equals_an_uninterrupted_run(tmp_path, name):
    make = LOOPS[name]
    ref_algo = make(Oracle())
    ref = ref_algo.train(4)
    # interrupted in iteration 3: the demonstration takes 40 calls, iterations 1 and 2 at most 40 each
    # (a gate at a query rate asks less: its oracle fails at its 3rd call of iteration 3)
    first = Oracle(fail_in=(3, 3)) if name in RATED else Oracle(fail_at=40 * 2 + 15 + 1)
    with pytest.raises(KeyboardInterrupt) as info:
        make(first).train(4, checkpoint_dir=tmp_path / "ck")
    assert any("pending" in n for n in getattr(info.value, "__notes__", []))
    fresh = Oracle()
    algo = make(fresh)
    got = algo.train(4, checkpoint_dir=tmp_path / "ck")
    assert [r.as_dict() for r in got] == [r.as_dict() for r in ref]
    assert [r.burden() for r in got] == [r.burden() for r in ref]
    for a, b in zip(data(algo), data(ref_algo)):
        assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["action"], b["action"])
    # committed iterations are not redone: the fresh oracle only answered what was left
    committed = [r for r in got if r.rollout is None]
    assert fresh.rows == sum(r.queries for r in got if r.rollout is not None) and len(committed) >= 2
    probe = torch.randn(16, 2)
    from tensordict import TensorDict

    for r_got, r_ref in zip(got, ref):  # the restored snapshot policies act like the originals
        a = r_got.policy(TensorDict(observation=probe.clone(), batch_size=[16]))["action"]
        b = r_ref.policy(TensorDict(observation=probe.clone(), batch_size=[16]))["action"]
        assert torch.equal(a, b)
    # training again with the same directory: everything is committed, nothing is asked
    again = Oracle()
    assert [r.as_dict() for r in make(again).train(4, checkpoint_dir=tmp_path / "ck")] == [r.as_dict() for r in ref]
    assert again.rows == 0


def test_keep_partial_commits_the_labels_in_flight(tmp_path):
    make = LOOPS["hgdagger"]
    ref = make(Oracle()).train(1)[1]
    with pytest.raises(KeyboardInterrupt):
        make(Oracle(fail_at=40 + 30 + 1)).train(3, checkpoint_dir=tmp_path / "ck")  # 30 steps into iteration 1
    pending = sorted((tmp_path / "ck" / "pending" / "iteration_0001").glob("*.pt"))
    assert pending  # on disk before the interruption
    algo = make(Oracle())
    records = algo.train(1, checkpoint_dir=tmp_path / "ck", keep_partial=True)
    assert records[1].partial and 0 < records[1].labels <= ref.labels
    assert algo.buffer.sizes == [40, records[1].labels]
    # the kept labels are the oracle's answers at the states it was asked about
    assert torch.equal(algo.buffer[1]["action"], point_oracle(algo.buffer[1]["observation"]))


def test_other_arguments_are_refused(tmp_path):
    LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck")
    with pytest.raises(ValueError, match="gamma"):
        MMDIL(
            make_point_env(),
            Oracle(),
            DecisionTreeLearner(max_depth=4),
            alpha=0.0,
            gamma=0.3,
            frames_per_iteration=40,
            progress=False,
        ).train(2, checkpoint_dir=tmp_path / "ck")
    with pytest.raises(ValueError, match="loop"):
        LOOPS["dagger"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck")


#: a threshold beside the rule that reads it (what a user edits between a run and its resume)
TOLERANCE = 0.05


def far_off(td, oracle_action, learner_action):
    return (oracle_action - learner_action).abs().sum(-1) > TOLERANCE


def other_oracle(obs):
    return point_oracle(obs) * 0.5


def test_a_changed_oracle_or_mistake_rule_is_refused_on_resume(tmp_path, monkeypatch):
    # resume used to go on with another oracle, or with a rule whose module threshold had been edited
    LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "a")
    LOOPS["mmdil"](Oracle(fail_at=10**6)).train(
        2, checkpoint_dir=tmp_path / "a"
    )  # other attributes, same class: resumes
    with pytest.raises(ValueError, match=r"oracle: checkpoint 'test_checkpoint.Oracle' vs now 'other_oracle\(obs\)@"):
        LOOPS["mmdil"](other_oracle).train(3, checkpoint_dir=tmp_path / "a")
    LOOPS["mmdil"](point_oracle).train(1, checkpoint_dir=tmp_path / "b")
    with pytest.raises(ValueError, match=r"oracle: checkpoint 'point_oracle\(obs\)@"):
        LOOPS["mmdil"](other_oracle).train(2, checkpoint_dir=tmp_path / "b")
    LOOPS["hgdagger"](Oracle(), mistake=far_off).train(1, checkpoint_dir=tmp_path / "c")
    LOOPS["hgdagger"](Oracle(), mistake=far_off).train(2, checkpoint_dir=tmp_path / "c")  # unchanged: resumes
    monkeypatch.setattr(__import__(__name__), "TOLERANCE", 0.5)
    with pytest.raises(ValueError, match=r"mistake: checkpoint 'far_off\(td, oracle_action, learner_action\)@"):
        LOOPS["hgdagger"](Oracle(), mistake=far_off).train(3, checkpoint_dir=tmp_path / "c")


def test_a_damaged_checkpoint_is_named(tmp_path):
    LOOPS["dagger"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck")
    state = next((tmp_path / "ck").glob("iteration_*")) / "state.json"
    state.write_text(state.read_text().replace('"labels": 40', '"labels": 41'))
    with pytest.raises(ValueError, match="state.json"):
        LOOPS["dagger"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck")


@pytest.mark.parametrize(
    "damage, match",
    [
        (lambda rng: rng.update({"gate.threshold.level": torch.tensor(float("nan"), dtype=torch.float64)}), "level"),
        (lambda rng: rng.update({"gate.threshold.level": torch.tensor(1e9, dtype=torch.float64)}), "outside"),
        (lambda rng: rng.update({"gate.threshold.counts": torch.tensor([3, 4, 5])}), "counts"),
        (lambda rng: rng.update({"gate.threshold.counts": torch.tensor([9, 4])}), "asked <= seen"),
        (lambda rng: rng.update({"gate.counts": torch.tensor([1.5, 2, 3])}), "three integers"),
    ],
)
def test_a_threshold_state_that_cannot_be_is_refused_naming_the_file(tmp_path, damage, match):
    # rng.pt rewritten with a consistent manifest (what the digest cannot catch): the threshold's own check does
    import json

    from torchrl_mmdil.storage import atomic_save

    LOOPS["mmdil-rate"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck")
    d = next((tmp_path / "ck").glob("iteration_*"))
    rng = torch.load(d / "rng.pt")
    damage(rng)
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["files"]["rng.pt"] = atomic_save(rng, d / "rng.pt")
    (d / "manifest.json").write_text(json.dumps(manifest))
    oracle = Oracle()
    with pytest.raises(ValueError, match=f"rng.pt.*{match}"):
        LOOPS["mmdil-rate"](oracle).train(3, checkpoint_dir=tmp_path / "ck")


def test_a_dagger_checkpoint_without_its_coins_is_refused(tmp_path):
    """Its coin generator's state gone from rng.pt (the manifest rewritten to agree): a resume would draw other
    coins than the run it continues, so it is refused naming the file."""
    import json

    from torchrl_mmdil.storage import atomic_save

    LOOPS["dagger"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck")
    d = next((tmp_path / "ck").glob("iteration_*"))
    rng = {k: v for k, v in torch.load(d / "rng.pt").items() if not k.startswith("gate.")}
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["files"]["rng.pt"] = atomic_save(rng, d / "rng.pt")
    (d / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="rng.pt.*coin generator: the state has none"):
        LOOPS["dagger"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck")


@pytest.mark.parametrize("where", ["writing the data", "removing the old iteration"])
def test_ctrl_c_inside_a_commit_finishes_it_and_says_where_the_labels_are(tmp_path, monkeypatch, where):
    """A real SIGINT while iteration 2 is committed (as the data is written, or after LATEST names it and the
    old iteration is being removed): the commit is finished, the KeyboardInterrupt says so, nothing is half
    deleted, and the resume equals an uninterrupted run and leaves no pending labels it has absorbed."""
    import os
    import shutil
    import signal

    from torchrl_mmdil import checkpoint as ckmod
    from torchrl_mmdil.partition import PartitionedReplayBuffer

    make = LOOPS["hgdagger"]
    ref = make(Oracle()).train(3)
    ck = tmp_path / "ck"
    fired = []

    def interrupt():
        if not fired:
            fired.append(True)
            os.kill(os.getpid(), signal.SIGINT)

    if where == "writing the data":
        dumps = PartitionedReplayBuffer.dumps

        def patched_dumps(self, path):
            if len(self) == 3:  # iteration 2's commit: D_0, D_1, D_2
                interrupt()
            return dumps(self, path)

        monkeypatch.setattr(PartitionedReplayBuffer, "dumps", patched_dumps)
    else:
        rmtree = shutil.rmtree

        def patched_rmtree(path, *args, **kwargs):
            if str(path).endswith("iteration_0001") and "pending" not in str(path):
                interrupt()
            return rmtree(path, *args, **kwargs)

        monkeypatch.setattr(ckmod.shutil, "rmtree", patched_rmtree)
    with pytest.raises(KeyboardInterrupt) as info:
        make(Oracle()).train(3, checkpoint_dir=ck)
    monkeypatch.undo()
    assert fired
    notes = " ".join(getattr(info.value, "__notes__", []))
    assert "iteration 2 was being committed" in notes and str(ck) in notes
    assert (ck / "LATEST").read_text() == "iteration_0002"
    assert sorted(p.name for p in ck.glob("*iteration_*")) == ["iteration_0002"]  # no half-deleted one, no .tmp
    (ck / "pending" / "iteration_0001").mkdir(parents=True, exist_ok=True)  # as an older version could leave it
    fresh = Oracle()
    got = make(fresh).train(3, checkpoint_dir=ck)
    assert [r.as_dict() for r in got] == [r.as_dict() for r in ref]
    assert fresh.rows == ref[3].queries  # only iteration 3 was asked
    assert sorted(p.name for p in (ck / "pending").iterdir()) == []


def test_interrupts_held_finishes_the_block_passes_a_second_ctrl_c_and_calls_a_custom_handler():
    import os
    import signal

    from torchrl_mmdil.checkpoint import interrupts_held

    done = []
    with pytest.raises(KeyboardInterrupt) as info:  # one Ctrl-C: the block runs to its end, then the interrupt
        with interrupts_held(lambda: "committed"):
            os.kill(os.getpid(), signal.SIGINT)
            done.append("rest of the block")
    assert done == ["rest of the block"] and info.value.__notes__ == ["committed"]
    with pytest.raises(KeyboardInterrupt) as info:  # two: the second stops the block at once
        with interrupts_held(lambda: "committed"):
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)
            done.append("not reached")
    assert "not reached" not in done and not getattr(info.value, "__notes__", [])
    calls = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: calls.append(signum))
    try:  # a program's own handler: called once the block is done, instead of a KeyboardInterrupt
        with interrupts_held(lambda: "committed"):
            os.kill(os.getpid(), signal.SIGINT)
        assert calls == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)
    assert signal.getsignal(signal.SIGINT) is previous


def test_state_json_is_strict_json_with_an_infinite_threshold(tmp_path):
    # query_rate=1 holds the threshold at -inf: state.json said -Infinity, which strict JSON readers refuse; it
    # reads back as the same float. D_0's record has none (the oracle drove; no threshold estimated yet)
    import json
    import math

    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"state.json holds {c}"))

    make = lambda: MMDIL(make_point_env(), Oracle(), DecisionTreeLearner(max_depth=4), gamma=0.05, query_rate=1.0,
                         frames_per_iteration=40, progress=False)  # fmt: skip  # noqa: E731
    first = make().train(1, checkpoint_dir=tmp_path / "ck")
    assert first[0].alpha is None and math.isinf(first[1].alpha) and first[1].alpha < 0
    d = next((tmp_path / "ck").glob("iteration_*"))
    state = strict((d / "state.json").read_text())
    assert {"$float": "-inf"} in [r.get("alpha") for r in state["records"]]
    again = make().train(2, checkpoint_dir=tmp_path / "ck")
    assert [r.alpha for r in again[:2]] == [r.alpha for r in first] and again[1].alpha == -math.inf


@pytest.mark.parametrize("edit", ["removed", "emptied", "other width"])
def test_a_threshold_window_removed_or_emptied_is_refused(tmp_path, edit):
    """The states a query-rate threshold is re-estimated on (``threshold.last_states`` in rng.pt) gone, 0 rows or
    another width (the manifest rewritten to agree): the resumed run would ask at another rate, so it is refused
    naming the file (it resumed, at a realised rate of 0.40 for a 0.3 target)."""
    import json

    from torchrl_mmdil.storage import atomic_save

    LOOPS["mmdil-rate"](Oracle()).train(2, checkpoint_dir=tmp_path / "ck")
    d = next((tmp_path / "ck").glob("iteration_*"))
    rng = torch.load(d / "rng.pt")
    window = rng.pop("threshold.last_states")
    if edit == "emptied":
        rng["threshold.last_states"] = window[:0]
    elif edit == "other width":
        rng["threshold.last_states"] = torch.cat([window, window], -1)
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["files"]["rng.pt"] = atomic_save(rng, d / "rng.pt")
    (d / "manifest.json").write_text(json.dumps(manifest))
    files = lambda: {p: p.read_bytes() for p in (tmp_path / "ck").rglob("*") if p.is_file() and p.name != "LOCK"}  # noqa: E731
    before = files()
    with pytest.raises(ValueError, match=r"rng.pt: the query-rate threshold's window \(threshold.last_states\)"):
        LOOPS["mmdil-rate"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck")
    assert files() == before  # refused before the resume tidied anything


def test_a_planted_pending_chunk_is_refused_without_torchs_unsafe_advice(tmp_path, monkeypatch):
    import os

    class Payload:  # unpickling this runs code
        def __reduce__(self):
            return (os.system, ("touch PWNED",))

    monkeypatch.chdir(tmp_path)
    LOOPS["mmdil"](Oracle()).train(1, checkpoint_dir=tmp_path / "ck")
    pending = tmp_path / "ck" / "pending" / "iteration_0002"
    pending.mkdir(parents=True)
    torch.save({"observation": Payload(), "action": torch.zeros(1, 1)}, pending / "0000000.pt")
    with pytest.raises(
        ValueError, match=r"0000000.pt \(a pending label chunk\) cannot be read: it holds more than"
    ) as e:
        LOOPS["mmdil"](Oracle()).train(3, checkpoint_dir=tmp_path / "ck", keep_partial=True)
    assert not (tmp_path / "PWNED").exists() and "weights_only" not in str(e.value)
    assert "add_safe_globals" not in str(e.value) and "trust" not in str(e.value)  # no way to load it is suggested
