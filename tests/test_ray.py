"""Collection on a local Ray cluster (torchrl RayCollector, workers kept across iterations) equals a
SerialEnv of as many envs, as the MultiSyncCollector path does."""

import os

import pytest
import torch
from torchrl.envs import SerialEnv

ray = pytest.importorskip("ray")

from conftest import make_point_env, point_oracle  # noqa: E402
from test_workers import FileCountingOracle, make  # noqa: E402

from torchrl_mmdil import RayWorkers, oracle_demonstrations  # noqa: E402
from torchrl_mmdil.distributed import RayRounds  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    """A 2-CPU local Ray cluster whose workers import the tests' helpers (conftest, test_workers)."""
    here = os.path.dirname(os.path.abspath(__file__))
    path = os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    ray.init(
        num_cpus=2, include_dashboard=False, logging_level="warning", runtime_env={"env_vars": {"PYTHONPATH": path}}
    )
    yield
    ray.shutdown()


@pytest.mark.parametrize("loop", ["mmdil_alpha", "dagger", "bc"])
def test_two_ray_workers_equal_a_serial_env_of_two(local_ray, tmp_path, loop):
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    serial = make(loop, SerialEnv(2, make_point_env), point_oracle)
    want = serial.train(3, demonstrations=demo)
    oracle = FileCountingOracle(tmp_path / "calls.txt")
    pool = make(loop, make_point_env, oracle, workers=RayWorkers(2))
    got = pool.train(3, demonstrations=demo)
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want]
    a, b = pool.buffer.all(), serial.buffer.all()
    if loop.startswith("mmdil"):  # one state's MMD in float64 vs a batch's float32 GEMM (see test_workers)
        torch.testing.assert_close(a["observation"], b["observation"], rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(a["action"], b["action"], rtol=1e-5, atol=1e-6)
    else:
        assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["action"], b["action"])
    assert got[1].rollout.shape == (2, 20) and got[2].rollout.shape == (2, 20)
    # iterations 2 and 3 ran on the same workers (new chain, new seeds), and asked only the counted queries
    assert oracle.rows() == sum(r.queries for r in got[1:])
    assert pool.backend._collector is None  # the workers are stopped when train returns


def test_ray_rounds_reseed_the_kept_workers(local_ray):
    """A round on kept workers gives the batch a fresh collector gives for the same seeds."""
    from torchrl_mmdil.collection import PolicyChain, collect_workers
    from torchrl_mmdil.oracle import oracle_driver

    env = make_point_env()
    policy = PolicyChain(env, oracle_driver(env, point_oracle))
    rounds = RayRounds(make_point_env, RayWorkers(2))
    fresh = {}  # a fresh collector's batch per seed (seed 5 twice: the kept workers must give it again)
    try:
        for seed in (5, 9, 5):
            got = rounds.batch(policy, 20, seed)
            if seed not in fresh:
                fresh[seed] = collect_workers(make_point_env, policy, 20, seed, 2)
            want = fresh[seed]
            assert torch.equal(got["observation"], want["observation"])
            assert torch.equal(got["next", "observation"], want["next", "observation"])
    finally:
        rounds.close()


def test_ray_bad_input(local_ray):
    with pytest.raises(ValueError, match="RayWorkers n"):
        RayWorkers(0)
    with pytest.raises(ValueError, match="ray_init"):
        RayWorkers(2, ray_init="auto")
    with pytest.raises(ValueError, match="callable making one env"):
        make("bc", make_point_env(), point_oracle, workers=RayWorkers(2))
    with pytest.raises(ValueError, match="multiple of workers"):
        make("bc", make_point_env, point_oracle, workers=RayWorkers(3))
    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    with pytest.raises(ValueError, match="asks for 4 CPUs"):  # 4 one-CPU actors on 2 CPUs: never placed
        make("bc", make_point_env, point_oracle, workers=RayWorkers(4)).train(1, demonstrations=demo)


class NaNOracle:
    def __call__(self, obs):
        return torch.full_like(torch.as_tensor(obs), float("nan"))


def test_an_oracle_error_in_a_ray_worker_reaches_the_driver(local_ray):
    from torchrl_mmdil import OracleError

    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    with pytest.raises(OracleError, match="finite"):
        make("dagger", make_point_env, NaNOracle(), workers=RayWorkers(2)).train(1, demonstrations=demo)


class MakeEnvHereOnly:
    """The point env in the process that made this object; in any other (a Ray worker) it raises, as an env whose
    registration or device exists only on the driver's machine does."""

    def __init__(self):
        self.pid = os.getpid()

    def __call__(self):
        if os.getpid() != self.pid:
            raise RuntimeError("no such robot on this machine")
        return make_point_env()


def test_a_ray_worker_that_cannot_build_the_env_is_found_before_the_oracle_is_asked(local_ray, tmp_path):
    # it used to let the oracle drive D_0 (its answers spent), then die with ActorDiedError and hang on exit
    oracle = FileCountingOracle(tmp_path / "asked.txt")
    loop = make("mmdil_alpha", MakeEnvHereOnly(), oracle, workers=RayWorkers(2))
    with pytest.raises(ValueError, match="a Ray worker cannot build the env") as info:
        loop.train(1, demonstration_frames=40)
    assert "RuntimeError: no such robot on this machine" in str(info.value)
    assert not (tmp_path / "asked.txt").exists()  # nothing asked of the oracle
    assert ray.is_initialized()  # the fixture's Ray instance is not this loop's to stop


def test_a_ray_workers_oracle_error_says_its_own_words_first(local_ray):
    from torchrl_mmdil import OracleError

    demo = oracle_demonstrations(make_point_env(), point_oracle, 40, seed=0)
    with pytest.raises(OracleError) as info:
        make("dagger", make_point_env, NaNOracle(), workers=RayWorkers(2)).train(1, demonstrations=demo)
    text = str(info.value)  # was 4,563 characters of coloured traceback with the oracle's words at the end
    assert text.startswith("iteration 1 of DAgger: oracle NaNOracle") and "finite" in text.splitlines()[0]
    assert "\x1b[" not in text and len(text) < 600
    assert isinstance(info.value.__cause__.__cause__, ray.exceptions.RayTaskError)  # the worker's traceback kept


def _rebuilt_here_only(pid):
    """Unpickling in a process other than ``pid`` (a Ray worker) fails, as an object whose class or data exists only
    on the driver's machine does."""
    if os.getpid() != pid:
        raise ModuleNotFoundError("No module named 'my_lab_robot'")
    return make_point_env


class Unshippable:
    """A make_env that pickles on the driver but cannot be rebuilt in a worker."""

    def __reduce__(self):
        return (_rebuilt_here_only, (os.getpid(),))

    def __call__(self):
        return make_point_env()


def _slow_env():
    import time

    time.sleep(30)
    return make_point_env()


def test_the_ray_probe_tells_shipping_from_building_and_does_not_wait_forever(local_ray):
    probe = RayRounds(Unshippable(), RayWorkers(1))
    with pytest.raises(ValueError, match="cannot rebuild make_env and the oracle sent to it: .*my_lab_robot"):
        probe.probe(point_oracle)
    slow = RayRounds(_slow_env, RayWorkers(1))
    with pytest.raises(ValueError, match="no answer in 3 s"):
        slow.probe(point_oracle, timeout=3)
    assert ray.is_initialized()  # the fixture's instance is not the probe's to stop
