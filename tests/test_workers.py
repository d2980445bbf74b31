"""Collection over worker processes (torchrl MultiSyncCollector) equals a SerialEnv of as many envs."""

import pytest
import torch
from conftest import make_point_env, point_oracle
from torchrl.envs import SerialEnv

from torchrl_mmdil import BC, MMDIL, DAgger, DecisionTreeLearner, OracleIntervention, oracle_demonstrations
from torchrl_mmdil.collection import InProcess, ProcessWorkers


class FileCountingOracle:
    """The point oracle, counting the states it is asked about in a file (workers are other processes)."""

    def __init__(self, path):
        self.path = str(path)

    def __call__(self, obs):
        with open(self.path, "a") as f:
            f.write(f"{obs.reshape(-1, obs.shape[-1]).shape[0]}\n")  # an unbatched env's step is one state [d]
        return point_oracle(obs)

    def rows(self):
        with open(self.path) as f:
            return sum(int(line) for line in f)


def make(loop, env, oracle, workers=1, backend=None):
    kw = dict(frames_per_iteration=40, seed=3, progress=False, workers=workers, backend=backend)
    learner = DecisionTreeLearner(max_depth=4)
    if loop == "mmdil":
        return MMDIL(env, oracle, learner, alpha=0.0, gamma=0.2, **kw)
    if loop == "mmdil_alpha":
        return MMDIL(env, oracle, learner, alpha=0.2, gamma=0.2, **kw)
    if loop == "dagger":
        return DAgger(env, oracle, learner, **kw)
    return BC(env, oracle, learner, **kw)


@pytest.mark.parametrize(
    "loop",
    [
        "mmdil",
        pytest.param("mmdil_alpha", marks=pytest.mark.slow),
        "dagger",
        pytest.param("bc", marks=pytest.mark.slow),
    ],
)
def test_two_workers_equal_a_serial_env_of_two(tmp_path, loop):
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    serial = make(loop, SerialEnv(2, make_point_env), point_oracle)
    want = serial.train(2, demonstrations=demo)
    oracle = FileCountingOracle(tmp_path / "calls.txt")
    pool = make(loop, make_point_env, oracle, workers=2)
    got = pool.train(2, demonstrations=demo)
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want]
    a, b = pool.buffer.all(), serial.buffer.all()
    if loop.startswith("mmdil"):
        # the MMD of one state (a worker's step) is summed in float64, that of a SerialEnv's two states per
        # step by a float32 GEMM: the mixture's soft blend differs by an ulp, so the data agree to float32
        torch.testing.assert_close(a["observation"], b["observation"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(a["action"], b["action"], rtol=1e-5, atol=1e-6)
    else:
        assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["action"], b["action"])
    assert got[1].rollout.shape == (2, 20)
    # the workers' own construction-time policy calls asked nothing: oracle calls == the counted queries
    assert oracle.rows() == sum(r.queries for r in got[1:])
    if loop in ("mmdil", "dagger"):  # alpha = 0: every step was watched (no step ran ungated)
        assert all(bool(r.rollout["mmdil", "queried"].all()) for r in got[1:])


def test_workers_with_a_label_budget_and_a_checkpoint(tmp_path):
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    algo = make("dagger", make_point_env, point_oracle, workers=2)
    records = algo.train(3, demonstrations=demo, label_budget=70, checkpoint_dir=tmp_path / "ck")
    assert records[-1].cumulative_labels == 70 and [r.labels for r in records] == [40, 30]
    again = make("dagger", make_point_env, point_oracle, workers=2).train(
        3, demonstrations=demo, label_budget=70, checkpoint_dir=tmp_path / "ck"
    )
    assert [r.labels for r in again] == [40, 30]  # resumed from the checkpoint: nothing asked again


def test_workers_bad_input():
    with pytest.raises(ValueError, match="callable making one env"):
        make("mmdil", make_point_env(), point_oracle, workers=2)
    with pytest.raises(ValueError, match="multiple of workers"):
        MMDIL(
            make_point_env,
            point_oracle,
            DecisionTreeLearner(),
            alpha=0.0,
            gamma=0.1,
            frames_per_iteration=41,
            workers=2,
        )
    with pytest.raises(ValueError, match="workers"):
        make("bc", make_point_env, point_oracle, workers=0)


class CountingBackend(InProcess):
    """The in-process backend, recording every batch it is asked for."""

    def __init__(self, env):
        super().__init__(env)
        self.calls = []

    def batch(self, chain, frames, seed):
        self.calls.append((frames, seed))
        return super().batch(chain, frames, seed)


def test_a_backend_object_collects_every_batch_as_workers_would():
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    want = make("mmdil_alpha", make_point_env(), point_oracle).train(2, demonstrations=demo)
    env = make_point_env()
    backend = CountingBackend(env)
    got = make("mmdil_alpha", env, point_oracle, backend=backend).train(2, demonstrations=demo)
    assert backend.calls == [(40, 4), (40, 5)]  # iteration i from env seed seed + i
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want]
    pool = make("dagger", make_point_env, point_oracle, backend=ProcessWorkers(make_point_env, 2))
    assert pool.workers == 2
    got = pool.train(1, demonstrations=demo)
    want = make("dagger", make_point_env, point_oracle, workers=2).train(1, demonstrations=demo)
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want] and got[1].rollout.shape == (2, 20)


def test_backend_bad_input():
    with pytest.raises(ValueError, match="workers= or backend=, not both"):
        make("dagger", make_point_env, point_oracle, workers=2, backend=ProcessWorkers(make_point_env, 2))
    with pytest.raises(ValueError, match="backend must be a collection backend"):
        make("dagger", make_point_env, point_oracle, backend=object())
    with pytest.raises(ValueError, match="multiple of workers"):
        BC(make_point_env, point_oracle, DecisionTreeLearner(), 41, backend=ProcessWorkers(make_point_env, 2))


def test_workers_with_a_query_rate_account_on_the_driver():
    # each worker decides on a copy of the threshold taken at the iteration's start; the driver's own one then
    # accounts for every step of the batch (its counts are the batch's), so the next iteration starts from it
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    algo = MMDIL(
        make_point_env,
        point_oracle,
        DecisionTreeLearner(max_depth=4),
        alpha=None,
        query_rate=0.3,
        gamma=0.2,
        frames_per_iteration=40,
        seed=3,
        progress=False,
        workers=2,
    )
    records = algo.train(2, demonstrations=demo)
    t = algo.intervention.threshold
    assert t.seen == sum(r.steps for r in records[1:]) and t.asked == sum(r.queries for r in records[1:])
    assert all(r.rollout.shape == (2, 20) and 0 < r.queries < r.steps for r in records[1:])


def test_workers_batch_labels_reach_the_disk_before_the_threshold_replay(tmp_path, monkeypatch):
    def broken(self, batch):
        raise RuntimeError("replay failed")

    monkeypatch.setattr(OracleIntervention, "account", broken)
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    algo = MMDIL(
        make_point_env,
        point_oracle,
        DecisionTreeLearner(max_depth=4),
        alpha=None,
        query_rate=0.3,
        gamma=0.0,
        frames_per_iteration=40,
        seed=3,
        progress=False,
        workers=2,
    )
    with pytest.raises(RuntimeError, match="replay failed"):
        algo.train(1, demonstrations=demo, checkpoint_dir=tmp_path / "ck")
    assert list((tmp_path / "ck" / "pending" / "iteration_0001").glob("*.pt"))  # the batch's labels are kept


def test_a_worker_that_cannot_start_is_found_before_the_oracle_is_asked(tmp_path):
    # code piped to `python -`: a spawned worker cannot import that __main__ (seen: the driver hung, or the
    # demonstration was driven first and then lost); the loop probes one worker when train starts
    import subprocess
    import sys
    from pathlib import Path

    script = f"""
import sys
sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
from conftest import make_point_env, point_oracle
from torchrl_mmdil import MMDIL, DecisionTreeLearner
calls = []
def oracle(obs):
    calls.append(1)
    return point_oracle(obs)
def make():
    return make_point_env()
if __name__ == "__main__":
    loop = MMDIL(make, oracle, DecisionTreeLearner(max_depth=3), alpha=0.2, gamma=0.2, frames_per_iteration=20,
                 progress=False, workers=2)
    try:
        loop.train(1, demonstration_frames=20)
    except ValueError as e:
        print("REFUSED", len(calls), str(e).splitlines()[0][:80])
"""
    proc = subprocess.run(
        [sys.executable, "-"], input=script, capture_output=True, text=True, cwd=tmp_path, timeout=300
    )
    assert "REFUSED 0 workers > 1: a worker process" in proc.stdout, proc.stdout + proc.stderr[-2000:]


def _make_env_here_only():
    """The point env in the process that set MMDIL_TEST_MAIN_PID; in any other (a worker) it raises, as an env whose
    registration or device exists only in the driver does."""
    import os

    if os.getpid() != int(os.environ["MMDIL_TEST_MAIN_PID"]):
        raise RuntimeError("no such robot on this machine")
    return make_point_env()


def test_a_make_env_that_raises_in_the_worker_is_named_as_such(monkeypatch):
    """The probe tells a make_env that raised in the worker from one that cannot be rebuilt there: the first gets its
    own error, not the advice to define it in an importable module (it is in one)."""
    import os

    from torchrl_mmdil import MMDIL, DecisionTreeLearner

    monkeypatch.setenv("MMDIL_TEST_MAIN_PID", str(os.getpid()))
    loop = MMDIL(_make_env_here_only, point_oracle, DecisionTreeLearner(max_depth=3), alpha=0.2, gamma=0.2,
                 frames_per_iteration=20, progress=False, workers=2)  # fmt: skip
    with pytest.raises(ValueError, match="make_env raised in a worker process") as info:
        loop.train(1, demonstration_frames=20)
    assert "no such robot on this machine" in str(info.value) and "importable module" not in str(info.value)
