"""The oracle's attention: query-rate thresholds, the robot-gated peers' gates, burden counts, evaluate's flags."""

import math

import numpy as np
import pytest
import torch
from conftest import GoalEnv, make_point_env, point_oracle
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import GymWrapper

from torchrl_mmdil import (
    ALPHA,
    INTERVENED,
    LABELLED,
    MMD,
    MMDIL,
    NOVELTY,
    QUERIED,
    DecisionTreeLearner,
    EnsembleNovelty,
    KNNNovelty,
    MMDIndex,
    MMDNovelty,
    NoveltyGate,
    OracleIntervention,
    PolicyChain,
    QueryRateThreshold,
    RobotGatedDAgger,
    evaluate,
)
from torchrl_mmdil.algorithms.records import context_switches, safety_events
from torchrl_mmdil.threshold import empirical_quantile


# ---------------------------------------------------------------------------- the threshold
def test_empirical_quantile_on_hand_worked_cases():
    s = np.array([0.4, 0.1, 0.3, 0.2])
    assert empirical_quantile(s, 0.25) == 0.1  # ceil(0.25 * 4) = 1st smallest
    assert empirical_quantile(s, 0.26) == 0.2  # ceil(1.04) = 2nd
    assert empirical_quantile(s, 0.75) == 0.3
    assert empirical_quantile(s, 1.0) == empirical_quantile(s, 7.0) == 0.4
    assert empirical_quantile(s, 0.0) == empirical_quantile(s, -1.0) == -math.inf
    assert empirical_quantile(np.zeros(0), 0.5) == -math.inf
    rng = np.random.default_rng(0)
    for _ in range(50):  # against sorting
        x, level = rng.normal(size=rng.integers(1, 30)), rng.uniform(0.01, 1)
        assert empirical_quantile(x, level) == np.sort(x)[math.ceil(level * x.size) - 1]


def test_threshold_steps_by_the_stated_rule():
    t = QueryRateThreshold(rate=0.25, step_size=0.1)
    t.refresh(torch.tensor([0.1, 0.2, 0.3, 0.4, float("nan")]))  # NaN is not a score to rank against
    assert t.threshold() == pytest.approx(0.3) and t.level == 0.75
    q = t(torch.tensor([0.35, 0.05, float("nan")]))
    assert q.tolist() == [True, False, True]  # score > theta; NaN counts as unfamiliar
    assert t.level == pytest.approx(0.75 + 0.1 * (1 - 0.25 * 2))  # over the scored rows: the NaN one is left out
    assert t.scores.tolist() == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.35, 0.05])  # finite scores join W
    assert (t.asked, t.seen) == (2, 3)
    u = QueryRateThreshold(0.25, step_size=0.1)
    u.load_state_dict(t.state_dict())
    assert (u.level, u.scores.tolist(), u.asked, u.seen) == (t.level, t.scores.tolist(), 2, 3)


@pytest.mark.parametrize("rate", [0.05, 0.2])
def test_realised_rate_on_a_known_stream(rate):
    # i.i.d. uniform scores: the realised rate is within 20 % of r
    gen = torch.Generator().manual_seed(0)
    t = QueryRateThreshold(rate)
    asked = sum(int(t(torch.rand(1, generator=gen)).sum()) for _ in range(4000))
    assert abs(asked / 4000 - rate) <= 0.2 * rate
    # scores that drift down forever (every state more familiar than the last): the bound still holds
    t, n = QueryRateThreshold(rate), 3000
    asked = sum(int(t(torch.tensor([1.0 - k / n])).sum()) for k in range(n))
    assert abs(asked - rate * n) <= 1 / t.step_size + 1
    # scores that rise above the whole window are always asked; the clip keeps the level from starving what follows
    t = QueryRateThreshold(rate)
    t.refresh(torch.rand(100, generator=gen))
    for k in range(300):
        assert bool(t(torch.tensor([2.0 + k])))  # more novel than anything seen: asked
    assert t.level <= 1 + t.step_size
    asked = sum(int(t(torch.rand(1, generator=gen)).sum()) for _ in range(2000))
    assert abs(asked / 2000 - rate) <= 0.2 * rate + 20 / 2000
    # NaN rows are asked but move neither the level nor the window
    t = QueryRateThreshold(rate)
    level = t.level
    assert t(torch.full((50,), float("nan"))).all() and t.level == level and t.scores.size == 0


def test_bad_threshold_arguments_are_named():
    for kw, name in [
        (dict(rate=0), "query_rate"),
        (dict(rate=1.5), "query_rate"),
        (dict(rate=0.1, window=0), "window"),
        (dict(rate=0.1, step_size=-1), "step_size"),
        (dict(rate="0.1"), "query_rate"),
    ]:
        with pytest.raises(ValueError, match=name):
            QueryRateThreshold(**kw)
    with pytest.raises(ValueError, match="alpha or query_rate"):
        OracleIntervention(point_oracle, alpha=0.3, query_rate=0.2)
    # MMDIL as a user writes it after reading "give one of alpha or query_rate": alpha may be left out
    algo = MMDIL(
        make_point_env(), point_oracle, DecisionTreeLearner(), gamma=0.1, query_rate=0.2, frames_per_iteration=10
    )
    assert algo.intervention.query_rate == 0.2
    for kw, match in [
        (dict(alpha=None, gamma=0.1, frames_per_iteration=10), "exactly one"),  # was: alpha = 0, silently
        (dict(alpha=0.3, query_rate=0.2, gamma=0.1, frames_per_iteration=10), "exactly one"),
        (dict(alpha=0.3, frames_per_iteration=10), "gamma"),
        (dict(alpha=0.3, gamma=0.1), "frames_per_iteration"),
    ]:
        with pytest.raises(ValueError, match=match):
            MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(), **kw)
    with pytest.raises(ValueError, match="alpha.*or query_rate"):
        NoveltyGate(point_oracle, KNNNovelty())
    with pytest.raises(ValueError, match="conformal"):
        NoveltyGate(point_oracle, EnsembleNovelty(DecisionTreeLearner()), query_rate=0.2, calibration="conformal")


def test_fixed_alpha_gate_is_unchanged_and_writes_its_alpha():
    gate = OracleIntervention(lambda o: torch.ones(o.shape[0], 1), alpha=0.3, gamma=0.1)
    td = TensorDict(
        {"observation": torch.zeros(3, 2), "action": torch.zeros(3, 1), MMD: torch.tensor([0.2, 0.4, float("nan")])},
        batch_size=[3],
    )
    out = gate(td)
    assert out[QUERIED].tolist() == [False, True, True]  # NaN MMD: asked
    assert out[ALPHA].tolist() == pytest.approx([0.3] * 3) and gate.query_rate is None


# ---------------------------------------------------------------------------- the peers' scores
def test_knn_novelty_against_brute_force():
    gen = torch.Generator().manual_seed(1)
    data, q = torch.randn(30, 3, generator=gen) * torch.tensor([1.0, 5.0, 0.1]), torch.randn(7, 3, generator=gen)
    nov = KNNNovelty(k=3)
    nov.fit(data)
    mean, std = data.double().mean(0), data.double().std(0, correction=0)
    z, zq = (data.double() - mean) / std, (q.double() - mean) / std
    want = [sorted(float(torch.linalg.vector_norm(zq[i] - z[j])) for j in range(30))[2] for i in range(7)]
    assert nov.score(q).tolist() == pytest.approx(want, rel=1e-6)
    # split conformal: ceil((m + 1)(1 - r))-th smallest held-out distance to the rest
    thr = nov.conformal_threshold(0.2)
    perm = torch.randperm(30, generator=torch.Generator().manual_seed(0))
    held, rest = z[perm[:6]], z[perm[6:]]
    dist = sorted(sorted(float(torch.linalg.vector_norm(h - r)) for r in rest)[2] for h in held)
    assert thr == pytest.approx(dist[math.ceil(7 * 0.8) - 1])
    assert nov.conformal_threshold(0.01) == -math.inf  # too few held out for that rate: ask every state


def test_ensemble_novelty_is_the_variance_of_bootstrap_members():
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(40, 2, generator=gen)
    y = torch.stack([x[:, 0] ** 2, x[:, 1]], -1)
    nov = EnsembleNovelty(DecisionTreeLearner(max_depth=3), members=4, seed=5)
    nov.fit(x, y)
    q = torch.randn(9, 2, generator=gen)
    rows = torch.Generator().manual_seed(5 + 40)
    preds = []
    for _ in range(4):
        idx = torch.randint(40, (40,), generator=rows)
        member = DecisionTreeLearner(max_depth=3).fit(x[idx], y[idx])
        preds.append(member(TensorDict(observation=q, batch_size=[9]))["action"])
    want = torch.stack(preds).var(0, correction=0).mean(-1)
    assert torch.allclose(nov.score(q), want)
    assert EnsembleNovelty(DecisionTreeLearner()).score(q).isnan().all()  # not fit: nothing known


def test_mmd_novelty_is_the_familiarity_of_the_mixture():
    index = MMDIndex()
    index.add_partition(torch.randn(20, 2))
    index.add_partition(torch.randn(20, 2) + 3)
    q = torch.randn(5, 2) * 2
    assert torch.equal(MMDNovelty(index).score(q), index.index(q).min(-1).values)


# ---------------------------------------------------------------------------- gates in a real collector
GATES = {
    "mmdil@r": lambda: OracleIntervention(point_oracle, gamma=0.05, query_rate=0.25),
    "knn@r": lambda: NoveltyGate(point_oracle, KNNNovelty(k=2), gamma=0.05, query_rate=0.25),
    "knn-conformal": lambda: NoveltyGate(
        point_oracle, KNNNovelty(k=2), gamma=0.05, query_rate=0.25, calibration="conformal"
    ),
    "ensemble@r": lambda: NoveltyGate(
        point_oracle, EnsembleNovelty(DecisionTreeLearner(max_depth=3)), gamma=0.05, query_rate=0.25
    ),
    "mmd-alpha": lambda: NoveltyGate(point_oracle, MMDNovelty(MMDIndex()), gamma=0.05, alpha=0.2),
}


@pytest.mark.parametrize("name", list(GATES))
def test_peer_gates_keep_the_contract_in_a_collector(name):
    gen = torch.Generator().manual_seed(3)
    data = torch.rand(50, 2, generator=gen) * 4 - 2
    gate = GATES[name]()
    if isinstance(gate, NoveltyGate):
        if isinstance(gate.novelty, MMDNovelty):
            gate.novelty.index.add_partition(data)
        gate.fit(data, point_oracle(data))
    learner = TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 2), in_keys=["observation"], out_keys=["action"])
    if name == "mmdil@r":  # the MMD-IL gate reads the familiarity a mixture writes
        index = MMDIndex()
        index.add_partition(data)
        scorer = TensorDictModule(lambda o: index.index(o).min(-1).values, in_keys=["observation"], out_keys=[MMD])
        modules = (learner, scorer, gate)
    else:
        modules = (learner, gate)
    env = make_point_env()
    policy = PolicyChain(env, *modules)  # declares its outputs: the collector does not call it when built
    env.set_seed(0)
    collector = Collector(env, policy, frames_per_batch=120, total_frames=-1, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    declared = set(gate.out_keys)
    assert {ALPHA, QUERIED, INTERVENED, LABELLED} <= declared and (name == "mmdil@r" or NOVELTY in declared)
    for k in declared:
        assert batch.get(k).shape[:1] == torch.Size([120])
    q, iv = batch[QUERIED], batch[INTERVENED]
    assert not (iv & ~q).any() and torch.equal(batch[LABELLED], iv)  # take over only where asked; labels = take-overs
    oracle = point_oracle(batch["observation"])
    err = (oracle - batch["mmdil", "learner_action"]).abs().sum(-1)
    assert torch.equal(iv, q & (err > 0.05))  # the gamma rule
    assert torch.allclose(batch["action"][iv], oracle[iv]) and torch.equal(
        batch["action"][~iv], batch["mmdil", "learner_action"][~iv]
    )
    score = batch.get(MMD if name == "mmdil@r" else NOVELTY)
    assert torch.equal(q, ~(score <= batch[ALPHA]))  # asked exactly where the score exceeds the alpha in effect
    if name.endswith("@r"):
        assert 0.1 <= q.float().mean() <= 0.4  # about a quarter of 120 steps (the first ones decide the window)


# ---------------------------------------------------------------------------- burden counts
def test_context_switches_and_safety_events_hand_counted():
    iv = torch.tensor([[1, 1, 0, 1, 0, 1], [0, 1, 1, 1, 1, 0]], dtype=torch.bool)
    done = torch.tensor([[0, 0, 0, 0, 1, 0], [0, 1, 0, 0, 0, 0]], dtype=torch.bool)
    hit = torch.tensor([[0, 1, 1, 0, 0, 1], [1, 0, 0, 1, 0, 0]], dtype=torch.bool)
    batch = TensorDict(
        {INTERVENED: iv, ("next", "done"): done.unsqueeze(-1), ("next", "collision"): hit.unsqueeze(-1)},
        batch_size=[2, 6],
    )
    # row 0: t0 (start), t3 (after a robot step), t5 (new episode after the done at t4) -> 3
    # row 1: t1, t2 (new episode after the done at t1) -> 2
    assert context_switches(batch) == 5
    ev = safety_events(batch, ("collision", "out_of_track"))
    assert ev == {"collision": {"learner": 2, "oracle": 3}, "out_of_track": {"learner": 0, "oracle": 0}}


def test_records_count_the_burden():
    algo = MMDIL(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(max_depth=3),
        alpha=None,
        gamma=0.05,
        frames_per_iteration=60,
        query_rate=0.2,
        progress=False,
    )
    records = algo.train(4)
    total_q = total_i = total_s = 0
    for r in records:
        total_q, total_i, total_s = total_q + r.queries, total_i + r.interventions, total_s + r.context_switches
        b = r.burden()
        assert (b["cumulative_queries"], b["cumulative_interventions"], b["cumulative_context_switches"]) == (
            total_q,
            total_i,
            total_s,
        )
        assert not any(k.startswith("collision") for k in b)  # no safety key asked for (one the env lacks: refused)
        if r.iteration:
            assert (
                r.context_switches == context_switches(r.rollout)
                and r.alpha == pytest.approx(algo.intervention.current_alpha())
                or r is not records[-1]
            )
            assert r.rollout[ALPHA].isfinite().any()
    later = records[2:]
    rate = sum(r.queries for r in later) / sum(r.steps for r in later)
    assert abs(rate - 0.2) <= 0.2 * 0.2


def test_robot_gated_dagger_trains_one_learner_at_the_rate():
    for novelty in ("mmd", "knn", "ensemble"):
        algo = RobotGatedDAgger(
            make_point_env(),
            point_oracle,
            DecisionTreeLearner(max_depth=4),
            gamma=0.05,
            frames_per_iteration=50,
            novelty=novelty,
            query_rate=0.2,
            progress=False,
        )
        records = algo.train(4)
        assert all(r.num_experts == 1 for r in records)
        later = records[2:]
        assert abs(sum(r.queries for r in later) / sum(r.steps for r in later) - 0.2) <= 0.2 * 0.2
        assert records[-1].cumulative_labels == algo.buffer.all().shape[0]
    with pytest.raises(ValueError, match="novelty"):
        RobotGatedDAgger(
            make_point_env(),
            point_oracle,
            DecisionTreeLearner(),
            gamma=0.05,
            frames_per_iteration=10,
            novelty="nope",
            query_rate=0.2,
        )


# ---------------------------------------------------------------------------- evaluate
def test_evaluate_flags_and_early_stop_match_a_gymnasium_loop():
    from torchrl.envs.gym_like import default_info_dict_reader

    def policy(obs):  # right from x > 0, left otherwise
        return torch.where(obs > 0, 1.0, -1.0)

    env = GymWrapper(GoalEnv())
    env.set_info_dict_reader(default_info_dict_reader(["is_success", "crash"]))
    out = evaluate(policy, env, episodes=6, max_steps=30, seed=3, details=True, failure_keys=["crash"])
    plain = GoalEnv()
    for j in range(6):
        obs, _ = plain.reset(seed=3 + j)
        ret, steps, info = 0.0, 0, {}
        while True:
            obs, r, term, trunc, info = plain.step(policy(torch.as_tensor(obs)).numpy())
            ret, steps = ret + r, steps + 1
            if term or trunc:
                break
        assert out["return"][j].item() == pytest.approx(ret, rel=1e-5)
        assert out["length"][j].item() == steps < 30  # every episode ends early, and nothing after it counts
        assert out["success"][j].item() == float(info["is_success"]) and out["crash"][j].item() == info["crash"]
    assert out["success"].sum() + out["crash"].sum() == 6  # each episode either reached the goal or crashed
    assert torch.equal(evaluate(policy, env, 6, 30, seed=3), out["return"])  # the plain call: the returns
    assert evaluate(point_oracle, make_point_env(), 2, 5, seed=0, details=True)["success"].isnan().all()  # no flag
    # a key the env lacks (a typo), the reward, or a name the result has: refused, not counted 0 or overwritten
    for bad, match in ((["crsh"], "no info key 'crsh'"), (["reward"], "no info key"), (["success"], "already has"),
                       (["return"], "already has"), ("crash", "sequence")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            evaluate(policy, env, episodes=1, max_steps=5, seed=3, details=True, failure_keys=bad)
    with pytest.raises(ValueError, match="safety_keys: the env has no info key 'collision'"):
        MMDIL(
            env, policy, DecisionTreeLearner(), alpha=0.0, gamma=0.1, frames_per_iteration=10, safety_keys=["collision"]
        )


def test_a_stopped_iteration_counts_what_the_gate_counted():
    from torchrl_mmdil import OperatorStop

    class StopsAt:
        def __init__(self, at):
            self.calls, self.at = 0, at

        def __call__(self, obs):
            self.calls += 1
            if self.calls == self.at:
                raise OperatorStop()
            return point_oracle(obs)

    oracle = StopsAt(60 + 25)  # D_0 takes 60 calls (one per frame); iteration 1 is stopped at its 25th query
    algo = MMDIL(
        make_point_env(),
        oracle,
        DecisionTreeLearner(max_depth=3),
        alpha=0.0,
        gamma=0.5,
        frames_per_iteration=60,
        progress=False,
    )
    records = algo.train(1)
    r = records[1]
    assert r.partial and r.queries == 24 and r.steps == 24 and r.labels == r.interventions <= 24


def test_a_given_mmd_novelty_is_the_index_the_buffer_fills():
    novelty = MMDNovelty(MMDIndex())
    algo = RobotGatedDAgger(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(max_depth=3),
        gamma=0.05,
        frames_per_iteration=30,
        novelty=novelty,
        query_rate=0.3,
        progress=False,
    )
    records = algo.train(2)
    assert algo.buffer.index is novelty.index and novelty.index.num_partitions == len(algo.buffer)
    assert records[-1].rollout[NOVELTY].isfinite().all()
