"""PolicyChain: a chain that declares what it writes, so that no torchrl Collector calls it when it is built
(a call that would ask the oracle)."""

import pytest
import torch
from conftest import CountingOracle, make_point_env, point_oracle
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Composite, Unbounded
from torchrl.envs import SerialEnv

from torchrl_mmdil.collection import PolicyChain, chain_spec, collect, collect_workers, declares_outputs
from torchrl_mmdil.intervention import BetaSchedule, DAggerMixture, OracleIntervention
from torchrl_mmdil.keys import MMD, QUERIED
from torchrl_mmdil.learners import DecisionTreeLearner
from torchrl_mmdil.mmd import MMDIndex
from torchrl_mmdil.oracle import oracle_demonstrations
from torchrl_mmdil.policy import MMDMixturePolicy


def mixture(env):
    demo = oracle_demonstrations(env, point_oracle, 40, seed=0)
    index = MMDIndex()
    index.add_partition(demo["observation"])
    return MMDMixturePolicy([DecisionTreeLearner(max_depth=3).fit(demo["observation"], demo["action"])], index)


@pytest.mark.parametrize("gate", ["mmdil", "dagger"])
def test_a_collector_built_on_a_policy_chain_asks_the_oracle_only_at_its_steps(gate):
    env = make_point_env()
    oracle = CountingOracle()
    g = (
        OracleIntervention(oracle, alpha=0.0, gamma=0.1)
        if gate == "mmdil"
        else DAggerMixture(oracle, schedule=BetaSchedule(0.5))
    )
    plain = Collector(
        env,
        TensorDictSequential(mixture(env), g),
        frames_per_batch=10,
        total_frames=10,
        auto_register_policy_transforms=False,
    )
    assert oracle.calls == 1  # torchrl's construction-time call of an undeclared chain: one query, counted
    plain.shutdown()
    oracle.calls = g.asked = 0
    collector = Collector(
        env,
        PolicyChain(env, mixture(env), g),
        frames_per_batch=10,
        total_frames=10,
        auto_register_policy_transforms=False,
    )
    assert oracle.calls == 0 and g.asked == 0  # declared: never called when built
    batch = next(iter(collector))
    collector.shutdown()
    assert oracle.calls == 10 == int(batch[QUERIED].sum()) == g.asked  # one call per asked step, no more


def test_demonstrations_and_collect_ask_once_per_step():
    env, oracle = make_point_env(), CountingOracle()
    oracle_demonstrations(env, oracle, 30, seed=0)
    assert oracle.calls == 30
    oracle.calls = 0
    collect(env, TensorDictSequential(mixture(env), OracleIntervention(oracle, alpha=0.0, gamma=0.1)), 12, seed=1)
    assert oracle.calls == 12  # an undeclared chain is declared by collect


def test_the_spec_matches_what_the_chain_writes():
    for env in (make_point_env(), SerialEnv(2, make_point_env)):
        chain = PolicyChain(env, mixture(make_point_env()), OracleIntervention(point_oracle, alpha=0.1, gamma=0.1))
        assert declares_outputs(chain)
        batch = collect(env, chain, 8, seed=0)
        for key, spec in chain.spec.items(True, True):
            assert batch.get(key).dtype == spec.dtype, key
            feature = spec.shape[len(env.batch_size) :]  # the spec: [*env batch, *feature]; the batch adds time
            assert batch.get(key).shape == (*batch.shape, *feature), key


def test_a_key_nobody_declares_is_refused_and_a_module_spec_is_used():
    env = make_point_env()
    extra = TensorDictModule(lambda o: o.sum(-1), in_keys=["observation"], out_keys=["total"])
    oracle = CountingOracle()
    with pytest.raises(ValueError, match="'total'"):  # written after the gate: not run to learn it
        PolicyChain(env, mixture(env), OracleIntervention(oracle, alpha=0.0, gamma=0.1), extra)
    assert oracle.calls == 0
    extra.spec = Composite(total=Unbounded(shape=(), dtype=torch.float32))
    assert chain_spec(env, ["total"], [extra])["total"].dtype == torch.float32
    with pytest.raises(ValueError, match="env must be"):
        PolicyChain(make_point_env, mixture(env))


def test_workers_refuse_an_undeclared_chain():
    env = make_point_env()
    with pytest.raises(ValueError, match="PolicyChain"):
        collect_workers(make_point_env, TensorDictSequential(mixture(env)), 4, 0, 2)
    assert MMD in PolicyChain(env, mixture(env)).spec.keys(True)


def test_daggers_coin_stream_starts_at_the_batch():
    """Each step flips one coin from the gate's generator, the first at the batch's first step (the collector's
    construction call, which a PolicyChain never gets, drew one coin before in this process and in MultiSync
    workers but not on Ray)."""
    env = make_point_env()
    gate = DAggerMixture(point_oracle, schedule=BetaSchedule(0.5), generator=torch.Generator().manual_seed(3))
    batch = collect(env, PolicyChain(env, mixture(env), gate), 20, seed=0)
    g = torch.Generator().manual_seed(3)
    expected = torch.stack([torch.rand((), generator=g) < 0.5 for _ in range(20)])
    assert torch.equal(batch["mmdil", "intervened"], expected)


def test_a_learners_extra_outputs_are_learned_from_the_modules_before_the_gate():
    env, oracle = make_point_env(), CountingOracle()
    policy = mixture(env)
    extra = TensorDictModule(lambda o: o.sum(-1, keepdim=True).double(), in_keys=["observation"], out_keys=["total"])
    chain = PolicyChain(env, policy, extra, OracleIntervention(oracle, alpha=0.0, gamma=0.1))
    assert oracle.calls == 0  # the modules before the gate ran once on a fake state; the gate did not
    assert chain.spec["total"].dtype == torch.float64 and chain.spec["total"].shape == (1,)
    batch = collect(env, chain, 6, seed=0)
    assert oracle.calls == 6 and batch["total"].shape == (6, 1)


def test_a_monitor_that_writes_an_undeclared_key_is_refused_before_anything_is_asked():
    from torchrl_mmdil import MMDIL

    oracle = CountingOracle()
    monitor = TensorDictModule(lambda o: o.sum(-1), in_keys=["observation"], out_keys=[("mon", "shown")])
    with pytest.raises(ValueError, match="mon"):
        MMDIL(
            make_point_env(),
            oracle,
            DecisionTreeLearner(),
            alpha=0.1,
            gamma=0.1,
            frames_per_iteration=10,
            monitor=monitor,
            progress=False,
        )
    assert oracle.calls == 0
