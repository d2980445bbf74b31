import math

import pytest
import torch
from conftest import CountingOracle, make_point_env, point_oracle
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import SerialEnv

from torchrl_mmdil import (
    ALPHA,
    EXPERT,
    INTERVENED,
    LABELLED,
    LEARNER_ACTION,
    MMD,
    ORACLE_ACTION,
    QUERIED,
    BetaSchedule,
    DAggerMixture,
    DecisionTreeLearner,
    MMDIndex,
    MMDMixturePolicy,
    OracleIntervention,
)


def hand_batch():
    # learner actions vs oracle (1, 1): L1 errors 0, 0.3, 1.0, 2.0 ; mmd 0.05, 0.5, 0.2, 0.9
    obs = torch.zeros(4, 2)
    learner = torch.tensor([[1.0, 1.0], [0.8, 0.9], [0.5, 0.5], [0.0, 0.0]])
    td = TensorDict(observation=obs, action=learner.clone(), batch_size=[4])
    td[MMD] = torch.tensor([0.05, 0.5, 0.2, 0.9])
    td[EXPERT] = torch.zeros(4, dtype=torch.long)
    return td, learner


ones = lambda obs: torch.ones(obs.shape[0], 2)  # noqa: E731


def test_alpha_gamma_rule_hand_worked():
    td, learner = hand_batch()
    out = OracleIntervention(ones, alpha=0.3, gamma=0.5)(td)
    assert out[QUERIED].tolist() == [False, True, False, True]
    assert out[INTERVENED].tolist() == [False, False, False, True]
    assert torch.equal(out[LABELLED], out[INTERVENED])
    assert torch.equal(out["action"], torch.stack([learner[0], learner[1], learner[2], torch.ones(2)]))
    assert torch.isnan(out[ORACLE_ACTION][[0, 2]]).all() and out[ORACLE_ACTION][[1, 3]].eq(1).all()
    assert torch.equal(out[LEARNER_ACTION], learner)


def test_norm_choice():
    td, _ = hand_batch()
    # L-inf errors are 0, 0.2, 0.5, 1.0; with gamma 0.4 rows 2 and 3 are mistakes (L1 would add row 1 too)
    out = OracleIntervention(ones, alpha=0.0, gamma=0.4, norm=math.inf)(td)
    assert out[INTERVENED].tolist() == [False, False, True, True]
    td, _ = hand_batch()
    assert OracleIntervention(ones, alpha=0.0, gamma=0.25)(td)[INTERVENED].tolist() == [False, True, True, True]


def test_oracle_called_only_on_queried_rows():
    oracle = CountingOracle()
    td, _ = hand_batch()
    OracleIntervention(oracle, alpha=0.3, gamma=0.1)(td)
    assert oracle.rows == 2


def test_no_query_no_oracle_call_and_every_row_asked_without_gathering():
    oracle = CountingOracle()
    td, learner = hand_batch()
    out = OracleIntervention(oracle, alpha=5.0, gamma=0.1)(td)  # every MMD below alpha: nobody asked
    assert oracle.rows == 0 and not out[QUERIED].any() and not out[INTERVENED].any() and not out[LABELLED].any()
    assert torch.isnan(out[ORACLE_ACTION]).all() and torch.equal(out["action"], learner)

    class ReusedBuffer:  # hands out the same tensor every call, overwritten each time
        def __init__(self):
            self.buf = torch.zeros(4, 2)

        def __call__(self, obs):
            self.buf.fill_(float(self.buf[0, 0]) + 1.0)
            return self.buf

    oracle = ReusedBuffer()
    gate = OracleIntervention(oracle, alpha=0.0, gamma=0.5)  # alpha = 0: the whole batch is asked
    first = gate(hand_batch()[0])
    second = gate(hand_batch()[0])
    assert first[ORACLE_ACTION].eq(1.0).all() and second[ORACLE_ACTION].eq(2.0).all()  # a copy, not the buffer
    assert first[INTERVENED].tolist() == [False, False, True, True]  # L1 errors 0, 0.3, 1, 2 against (1, 1)


def test_dagger_mixture_labels_everything_and_mixes_with_beta():
    td, learner = hand_batch()
    out = DAggerMixture(ones, schedule="zero")(td)
    assert out[QUERIED].all() and out[LABELLED].all() and not out[INTERVENED].any()
    assert torch.equal(out["action"], learner)
    td, _ = hand_batch()
    assert DAggerMixture(ones, schedule=lambda i: 1.0)(td)["action"].eq(1).all()
    big = TensorDict(observation=torch.zeros(4000, 2), action=torch.zeros(4000, 2), batch_size=[4000])
    frac = DAggerMixture(ones, schedule=lambda i: 0.3, generator=torch.Generator().manual_seed(0))(big)[INTERVENED]
    assert abs(frac.float().mean().item() - 0.3) < 0.03


def test_beta_schedule_steps_like_torchrl_annealing():
    # p**i from iteration 1, advanced by step(); state_dict restores it; a bad callable is caught at use
    mix = DAggerMixture(ones, schedule=0.5)
    seen = []
    for _ in range(3):
        seen.append(mix.beta)
        mix.step()
    assert seen == [0.5, 0.25, 0.125] and mix.schedule.iteration == 4
    s = BetaSchedule(0.5)
    s.load_state_dict(mix.schedule.state_dict())
    assert s.value == 0.5**4
    with pytest.raises(ValueError, match="beta_schedule returned"):
        _ = BetaSchedule(lambda i: 2.0).value
    with pytest.raises(ValueError, match="beta_schedule"):
        DAggerMixture(ones, schedule=1.5)


def test_gates_declare_the_keys_they_read_and_write():
    written = {"action", LEARNER_ACTION, ORACLE_ACTION, QUERIED, INTERVENED, LABELLED, ALPHA, EXPERT, MMD}
    gate = OracleIntervention(ones, alpha=0.3, gamma=0.1)
    assert set(gate.in_keys) == {"observation", "action", MMD} and set(gate.out_keys) == written
    assert set(OracleIntervention(ones, alpha=0.0).in_keys) == {"observation", "action"}  # alpha = 0: no MMD read
    mix = DAggerMixture(ones, observation_key="obs", action_key=("agent", "act"))
    assert set(mix.in_keys) == {"obs", ("agent", "act")} and ("agent", "act") in mix.out_keys
    # the chain sees them: its out_keys are the union, and running it writes exactly what was declared
    policy = TensorDictModule(lambda o: torch.zeros(o.shape[0], 2), in_keys=["observation"], out_keys=["action"])
    chain = TensorDictSequential(policy, gate)
    assert written <= set(chain.out_keys)
    td, _ = hand_batch()
    out = gate(td)
    assert written <= set(out.keys(True, True))


def test_custom_mistake_rule_replaces_the_norm():
    # "a mistake is a learner action whose first component is below 0.6": rows 2 and 3 (0.5, 0.0); only
    # queried rows (mmd > 0.3: rows 1 and 3) can be corrected -> row 3 alone
    seen = {}

    def low_first(td, a_star, a):
        seen["batch"] = td.batch_size
        return a[:, 0] < 0.6

    td, learner = hand_batch()
    out = OracleIntervention(ones, alpha=0.3, gamma=100.0, mistake=low_first)(td)
    assert seen["batch"] == torch.Size([4])  # it sees the whole batch, gamma no longer matters
    assert out[INTERVENED].tolist() == [False, False, False, True] and torch.equal(out[LABELLED], out[INTERVENED])
    assert torch.equal(out["action"], torch.stack([learner[0], learner[1], learner[2], torch.ones(2)]))
    td, _ = hand_batch()
    with pytest.raises(ValueError, match="mistake"):
        OracleIntervention(ones, mistake=lambda td, a_star, a: a[:2, 0] > 0)(td)  # wrong shape
    with pytest.raises(ValueError, match="mistake"):
        OracleIntervention(ones, mistake="collision")
    with pytest.raises(TypeError):  # beta is DAggerMixture's, not a mode of the MMD-IL gate
        OracleIntervention(ones, beta=0.5, mistake=low_first)


@pytest.mark.parametrize(
    "kwargs,name",
    [({"alpha": -0.1}, "alpha"), ({"gamma": -1}, "gamma"), ({"alpha": float("nan")}, "alpha"), ({"norm": 0}, "norm")],
)
def test_invalid_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        OracleIntervention(ones, **kwargs)


def test_alpha_needs_the_mmd_key():
    td = TensorDict(observation=torch.zeros(2, 2), action=torch.zeros(2, 2), batch_size=[2])
    with pytest.raises(KeyError, match="mmd"):
        OracleIntervention(ones, alpha=0.2)(td)


def mixture_for_point_env():
    """A one-expert mixture trained on a few oracle labels near the origin."""
    obs = torch.rand(30, 2, generator=torch.Generator().manual_seed(0)) * 0.6 - 0.3
    index = MMDIndex()
    index.add_partition(obs)
    return MMDMixturePolicy([DecisionTreeLearner(max_depth=3).fit(obs, point_oracle(obs))], index)


def collect(env, policy, frames, seed=0):
    env.set_seed(seed)  # seed every collection: a collector's start is only reproducible from a seed
    col = Collector(env, policy, frames_per_batch=frames, total_frames=frames, auto_register_policy_transforms=False)
    batch = next(iter(col))
    col.shutdown()
    return batch


def check_batch_consistency(batch):
    iv = batch[INTERVENED]
    assert torch.equal(batch["action"][iv], batch[ORACLE_ACTION][iv])
    assert torch.equal(batch["action"][~iv], batch[LEARNER_ACTION][~iv])
    assert torch.isnan(batch[ORACLE_ACTION][~batch[QUERIED]]).all()
    assert not torch.isnan(batch[ORACLE_ACTION][batch[QUERIED]]).any()
    assert (iv <= batch[QUERIED]).all()
    # the executed action is what moved the point: s' = s + 0.2 clip(a)
    step = batch["next", "observation"] - batch["observation"]
    expected = 0.2 * batch["action"].clamp(-1, 1)
    ok = ~batch["next", "done"].squeeze(-1)
    assert torch.allclose(step[ok], expected[ok], atol=1e-5)


@pytest.mark.parametrize("batched", [False, True])
def test_in_a_real_collector(batched):
    env = SerialEnv(2, make_point_env) if batched else make_point_env()
    env.set_seed(0)
    policy = mixture_for_point_env()
    never = collect(env, TensorDictSequential(policy, OracleIntervention(point_oracle, alpha=10.0, gamma=0.1)), 40)
    assert not never[QUERIED].any() and not never[INTERVENED].any()
    assert torch.equal(never["action"], never[LEARNER_ACTION])
    watch = collect(env, TensorDictSequential(policy, OracleIntervention(point_oracle, alpha=0.0, gamma=math.inf)), 40)
    assert watch[QUERIED].all() and not watch[INTERVENED].any()
    gated = collect(env, TensorDictSequential(policy, OracleIntervention(point_oracle, alpha=0.1, gamma=0.4)), 80)
    assert gated[INTERVENED].any() and (~gated[INTERVENED]).any()
    assert torch.equal(gated[QUERIED], gated[MMD] > 0.1)
    for b in (never, watch, gated):
        assert b.batch_size.numel() == (80 if b is gated else 40) and b.batch_size[0] == (2 if batched else b.numel())
        check_batch_consistency(b)


def _make_gated_policy():
    torch.manual_seed(0)
    return TensorDictSequential(mixture_for_point_env(), OracleIntervention(point_oracle, alpha=0.1, gamma=0.1))


@pytest.mark.processes
def test_in_a_multisync_collector():
    col = MultiSyncCollector(
        [make_point_env, make_point_env],
        _make_gated_policy(),
        frames_per_batch=40,
        total_frames=40,
        auto_register_policy_transforms=False,
    )
    try:
        batch = next(iter(col))
    finally:
        col.shutdown()
    assert batch[QUERIED].any()
    check_batch_consistency(batch.reshape(-1))


def test_module_oracle_reads_privileged_keys_of_queried_rows():
    seen = []

    def privileged(state):
        seen.append(state.shape[0])
        return state[:, :2] * 0 + 1.0

    oracle = TensorDictModule(privileged, in_keys=["true_state"], out_keys=["action"])
    td, learner = hand_batch()
    td["true_state"] = torch.zeros(4, 5)
    out = OracleIntervention(oracle, alpha=0.3, gamma=0.5)(td)
    assert seen == [2]
    assert out[INTERVENED].tolist() == [False, False, False, True]
    assert torch.equal(out["action"][3], torch.ones(2)) and torch.equal(out["action"][:3], learner[:3])


def test_a_gates_state_dict_holds_its_threshold_counts_and_budget():
    """The gate's own state is in ``state_dict()`` (torch's extra state): a fresh gate loaded from it decides the
    next steps as the original does, with the same counts and label budget."""
    from torchrl_mmdil.keys import MMD, QUERIED

    g = torch.Generator().manual_seed(0)
    td = TensorDict(
        {"observation": torch.randn(60, 1, generator=g), "action": torch.randn(60, 1, generator=g)}, batch_size=[60]
    )
    td.set(MMD, torch.rand(60, generator=g))
    gate = OracleIntervention(point_oracle, query_rate=0.3, gamma=0.1, label_budget=40)
    for chunk in td[:50].split(5):
        gate(chunk.clone())
    state = gate.state_dict()
    assert set(state["_extra_state"]) == {"gate", "label_budget", "counts", "rows_per_step", "threshold"}
    fresh = OracleIntervention(point_oracle, query_rate=0.3, gamma=0.1)
    fresh.load_state_dict(state)
    assert (fresh.asked, fresh.took_over, fresh.steps, fresh.label_budget) == (
        gate.asked,
        gate.took_over,
        gate.steps,
        gate.label_budget,
    )
    assert fresh.current_alpha() == gate.current_alpha() and gate.steps == 50
    for chunk in td[50:].split(5):
        assert torch.equal(gate(chunk.clone()).get(QUERIED), fresh(chunk.clone()).get(QUERIED))


def test_a_gate_fed_batched_steps_loads_its_own_state():
    """A tracked threshold's level can move by step_size x the rows of a step: the gate records the widest step
    it decided, so its state loads into a fresh gate (a level past the one-row clip is not refused)."""
    from torchrl_mmdil.keys import MMD

    gate = OracleIntervention(point_oracle, query_rate=0.05, gamma=0.0)
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        td = TensorDict({"observation": torch.zeros(64, 1), "action": torch.zeros(64, 1)}, batch_size=[64])
        td.set(MMD, torch.rand(64, generator=g) + 1.0)  # ever more novel than the window: asked, over the rate
        gate(td)
    assert gate.rows_per_step == 64 and gate.threshold.level > 1.05
    fresh = OracleIntervention(point_oracle, query_rate=0.05, gamma=0.0)
    fresh.load_state_dict(gate.state_dict())
    assert fresh.threshold.level == gate.threshold.level


def test_a_gates_state_is_refused_by_a_gate_built_otherwise():
    """A gate's ``state_dict`` loaded into another kind of gate, or one with other options, raises naming what
    differs (it used to load with "All keys matched": the threshold dropped or adopted)."""
    from torchrl_mmdil import KNNNovelty, NoveltyGate
    from torchrl_mmdil.keys import MMD

    td = TensorDict({"observation": torch.randn(20, 1), "action": torch.randn(20, 1)}, batch_size=[20])
    td.set(MMD, torch.rand(20))
    gate = OracleIntervention(point_oracle, query_rate=0.3, gamma=0.1)
    gate(td)
    state = gate.state_dict()
    for other, differs in [
        (OracleIntervention(point_oracle, alpha=0.1, gamma=0.1), r"alpha: state .* vs this gate 0.1.*query_rate: state 0.3 vs this gate None"),
        (OracleIntervention(point_oracle, query_rate=0.9, gamma=0.1), r"query_rate: state 0.3 vs this gate 0.9"),
        (OracleIntervention(point_oracle, query_rate=0.3, gamma=0.2), r"gamma: state 0.1 vs this gate 0.2"),
        (NoveltyGate(point_oracle, KNNNovelty(), query_rate=0.3, gamma=0.1), r"class: state 'OracleIntervention' vs this gate 'NoveltyGate'"),
    ]:  # fmt: skip
        before = other.state_dict()["_extra_state"]
        with pytest.raises(ValueError, match=r"the gate state was written by another gate \(.*" + differs):
            other.load_state_dict(state)
        assert repr(other.state_dict()["_extra_state"]) == repr(before)  # refused before anything was set
    same = OracleIntervention(point_oracle, query_rate=0.3, gamma=0.1)
    same.load_state_dict(state)
    assert same.steps == gate.steps == 20


def _far_off(td, oracle_action, learner_action):
    return (oracle_action - learner_action).abs().sum(-1) > 0.05


def test_a_gates_state_from_another_python_loads_when_only_the_code_digests_differ():
    import re

    gate = OracleIntervention(point_oracle, alpha=0.1, gamma=0.1, mistake=_far_off)
    state = gate.state_dict()
    extra = state["_extra_state"]
    extra["gate"] = re.sub(r" code@py\d+\.\d+:[0-9a-f]{16}", " code@py3.10:0123456789abcdef", extra["gate"])
    OracleIntervention(point_oracle, alpha=0.1, gamma=0.1, mistake=_far_off).load_state_dict(state)  # loads
    with pytest.raises(ValueError, match="gamma: state 0.1 vs this gate 0.2"):  # what is data still counts
        OracleIntervention(point_oracle, alpha=0.1, gamma=0.2, mistake=_far_off).load_state_dict(state)
