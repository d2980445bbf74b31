"""Hand-overs and budgets: the switch-back rule (``hold``), the strict query budget (``always_ask_novel=False``)
and the equal-attention protocol's steps per iteration."""

import math

import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict import TensorDict

from torchrl_mmdil import (
    INTERVENED,
    LABELLED,
    MMD,
    MMDIL,
    QUERIED,
    DecisionTreeLearner,
    KNNNovelty,
    NoveltyGate,
    OracleIntervention,
    QueryRateThreshold,
    RobotGatedDAgger,
)
from torchrl_mmdil.algorithms.records import context_switches
from torchrl_mmdil.threshold import empirical_quantile


# ---------------------------------------------------------------------------- the strict budget
def test_strict_budget_holds_where_every_state_is_more_novel_than_the_window():
    rate, n = 0.2, 3000
    loose, strict = QueryRateThreshold(rate), QueryRateThreshold(rate, always_ask_novel=False)
    for t in (loose, strict):
        t.refresh(torch.rand(100, generator=torch.Generator().manual_seed(0)))
    rising = [torch.tensor([2.0 + k]) for k in range(n)]  # each state more novel than everything before it
    asked_loose = sum(int(loose(s).sum()) for s in rising)
    asked_strict = sum(int(strict(s).sum()) for s in rising)
    assert asked_loose == n  # the safety choice: always asked, whatever the rate
    # the level lives in [-step, 1 + step] and each asked row moves it by step (1 - r): |asked - r n| <= (1 + 2 step) / step
    assert abs(asked_strict - rate * n) <= (1 + 2 * strict.step_size) / strict.step_size
    assert strict.level <= 1 + strict.step_size
    strict.level = 1.0
    assert strict.threshold() == math.inf and loose.threshold() < math.inf  # no finite score is asked at l >= 1
    assert bool(strict(torch.tensor([float("nan")])))  # a NaN score (nothing known) is still asked
    strict.level = 0.5
    assert strict.threshold() == empirical_quantile(strict.scores, 0.5)  # below 1: the same quantile


def test_strict_budget_is_the_default_rule_below_level_one():
    gen = torch.Generator().manual_seed(1)
    a, b = QueryRateThreshold(0.2), QueryRateThreshold(0.2, always_ask_novel=False)
    for _ in range(500):  # i.i.d. scores: the level stays below 1, the two agree step by step
        s = torch.rand(3, generator=gen)
        assert torch.equal(a(s), b(s))
    assert a.level == b.level < 1


# ---------------------------------------------------------------------------- the switch-back rule
def _reference_hold(scores, proposals, traj, alpha, gamma, k):
    """The rule, one row and one step at a time: queried = score > alpha or held; wrong = |a* - a| > gamma with
    a* = 0; a held row agreeing k times in a row is the learner's again; a new trajectory releases the row."""
    T, B = scores.shape
    queried = torch.zeros(T, B, dtype=torch.bool)
    intervened = torch.zeros(T, B, dtype=torch.bool)
    for b in range(B):
        held, agreed, last = False, 0, None
        for t in range(T):
            if held and traj[t, b] != last:
                held = False
            q = bool(scores[t, b] > alpha) or held
            wrong = q and abs(float(proposals[t, b])) > gamma
            if held:
                agreed = 0 if wrong else agreed + 1
                iv = wrong or agreed < k
            else:
                iv, agreed = wrong, 0
            held, last = iv, traj[t, b]
            if not iv:
                agreed = 0
            queried[t, b], intervened[t, b] = q, iv
    return queried, intervened


@pytest.mark.parametrize("k", [1, 3])
def test_hold_against_a_step_by_step_reference(k):
    gen = torch.Generator().manual_seed(k)
    T, B, alpha, gamma = 300, 4, 0.7, 0.3
    scores = torch.rand(T, B, generator=gen)
    proposals = torch.rand(T, B, generator=gen) * 0.6  # half of them within gamma of the oracle's 0
    traj = torch.cumsum(torch.rand(T, B, generator=gen) < 0.05, 0)  # a new episode now and then, per row
    gate = OracleIntervention(lambda o: torch.zeros(o.shape[0], 1), alpha=alpha, gamma=gamma, hold=k)
    got_q, got_iv = [], []
    for t in range(T):
        td = TensorDict(
            {"observation": torch.zeros(B, 2), "action": proposals[t].unsqueeze(-1), MMD: scores[t]}, batch_size=[B]
        )
        td["collector", "traj_ids"] = traj[t]
        gate(td)
        got_q.append(td[QUERIED])
        got_iv.append(td[INTERVENED])
        assert torch.equal(td[LABELLED], td[INTERVENED])  # labels="intervened": the pairs the oracle drove
        want = torch.where(td[INTERVENED].unsqueeze(-1), torch.zeros(B, 1), proposals[t].unsqueeze(-1))
        assert torch.equal(td["action"], want)
    want_q, want_iv = _reference_hold(scores, proposals, traj, alpha, gamma, k)
    assert torch.equal(torch.stack(got_q), want_q) and torch.equal(torch.stack(got_iv), want_iv)
    plain = _reference_hold(scores, proposals, traj, alpha, gamma, 10**9)[1]  # held to the episode's end
    assert plain.sum() >= want_iv.sum()


@pytest.mark.parametrize("strict", [False, True])
def test_hold_keeps_the_query_budget(strict):
    # a learner that is always wrong: every take-over would be held to the episode's end; the budget hands the
    # episodes back once the threshold is over it, so the realised rate stays within the threshold's bound
    rate, T = 0.05, 3000
    gate = OracleIntervention(
        lambda o: torch.zeros(o.shape[0], 1), gamma=0.1, query_rate=rate, always_ask_novel=not strict, hold=5
    )
    gen = torch.Generator().manual_seed(0)
    gate.threshold.refresh(torch.rand(200, generator=gen))
    asked = 0
    for t in range(T):
        td = TensorDict(
            {"observation": torch.zeros(1, 2), "action": torch.ones(1, 1), MMD: torch.rand(1, generator=gen)},
            batch_size=[1],
        )
        td["collector", "traj_ids"] = torch.tensor([t // 200])  # episodes of 200 steps
        asked += int(gate(td)[QUERIED].sum())
    step = gate.threshold.step_size
    assert abs(asked - rate * T) <= (1 + 2 * step) / step + 1


def test_hold_with_every_answer_a_label_asks_no_more_than_the_budget():
    asked = []

    def oracle(obs):
        asked.append(obs.shape[0])
        return torch.zeros(obs.shape[0], 1)

    gate = OracleIntervention(oracle, alpha=0.5, gamma=0.1, labels="queried", hold=3)
    td = TensorDict({"observation": torch.zeros(3, 2), "action": torch.ones(3, 1), MMD: torch.ones(3)}, [3])
    gate(td)  # every row asked and taken over: all three held
    gate.label_budget = 1
    td = TensorDict({"observation": torch.zeros(3, 2), "action": torch.ones(3, 1), MMD: torch.zeros(3)}, [3])
    gate(td)
    assert asked == [3, 1] and int(td[LABELLED].sum()) == 1 == int(td[QUERIED].sum()) and gate.label_budget == 0


def test_hold_releases_at_is_init_and_at_release():
    gate = OracleIntervention(lambda o: torch.zeros(o.shape[0], 1), alpha=0.0, gamma=0.1, hold=2)

    def step(a, init=False):
        td = TensorDict(observation=torch.zeros(1, 2), action=torch.tensor([[a]]), batch_size=[1])
        td["is_init"] = torch.tensor([[init]])
        return bool(gate(td)[INTERVENED])

    assert step(1.0)  # a mistake: taken over
    assert step(0.0)  # agrees once: still the oracle's (hold=2)
    assert not step(0.0, init=True)  # a new episode: the learner drives (and agrees)
    assert step(1.0)
    gate.release()
    assert not step(0.0)


def test_hold_cuts_hand_overs_in_a_loop_and_keeps_the_records_true():
    def train(hold):
        algo = MMDIL(
            make_point_env(),
            point_oracle,
            DecisionTreeLearner(max_depth=2),
            alpha=None,
            gamma=0.05,
            frames_per_iteration=60,
            query_rate=0.3,
            hold=hold,
            progress=False,
        )
        return algo, algo.train(3)

    (a, plain), (b, held) = train(None), train(3)
    switches = [sum(context_switches(r.rollout) for r in rs[1:]) for rs in (plain, held)]
    assert switches[1] <= switches[0]
    assert held[-1].cumulative_labels == sum(b.buffer.sizes)
    for r in held[1:]:  # the counts are the batch's
        assert r.queries == int(r.rollout[QUERIED].sum()) and r.interventions == int(r.rollout[INTERVENED].sum())
        iv, q = r.rollout[INTERVENED], r.rollout[QUERIED]
        assert bool((~iv | q).all())  # a held step is a queried step
    assert a.fingerprint()["hold"] is None and b.fingerprint()["hold"] == 3


def test_bad_hand_over_arguments_are_named_before_the_oracle_is_asked():
    asked = []

    def oracle(obs):
        asked.append(obs)
        return point_oracle(obs)

    for bad in (0, -1, 1.5, True, "3"):
        with pytest.raises(ValueError, match="hold"):
            OracleIntervention(oracle, alpha=0.1, hold=bad)
        with pytest.raises(ValueError, match="hold"):
            MMDIL(make_point_env(), oracle, DecisionTreeLearner(), alpha=None, gamma=0.1, frames_per_iteration=10,
                  query_rate=0.2, hold=bad)  # fmt: skip
    with pytest.raises(ValueError, match="always_ask_novel"):
        OracleIntervention(oracle, alpha=0.1, always_ask_novel=False)  # an option of query_rate
    with pytest.raises(ValueError, match="always_ask_novel"):
        QueryRateThreshold(0.2, always_ask_novel="no")
    with pytest.raises(ValueError, match="always_ask_novel"):
        RobotGatedDAgger(make_point_env(), oracle, DecisionTreeLearner(), gamma=0.1, frames_per_iteration=10,
                         novelty="knn", query_rate=0.2, always_ask_novel=None)  # fmt: skip
    with pytest.raises(ValueError, match="always_ask_novel"):  # the conformal threshold is not tracked
        NoveltyGate(oracle, KNNNovelty(), query_rate=0.2, calibration="conformal", always_ask_novel=False)
    from mmdil_recipes.experiment import MethodSpec

    with pytest.raises(ValueError, match="always_ask_novel"):  # a fixed alpha: found when the spec is made
        MethodSpec("mmdil:strict", gate_options={"always_ask_novel": False})
    gate = NoveltyGate(oracle, KNNNovelty(), query_rate=0.2, always_ask_novel=False, hold=2)
    assert gate.hold == 2 and not gate.always_ask_novel and "hold=2" in repr(gate)
    assert not asked


# ---------------------------------------------------------------------------- equal attention
def test_equal_attention_steps_per_iteration():
    from mmdil_harness.label_efficiency import iteration_frames

    assert iteration_frames("gated_ensemble@0.2", 150) == 150  # equal steps: every method the same
    assert iteration_frames("gated_ensemble@0.2", 150, "equal_attention") == 750
    assert iteration_frames("mmdil:hold@0.3", 100, "equal_attention") == 334  # ceil(100 / 0.3)
    assert iteration_frames("mmdil@0.05", 150, "equal_attention", cap=10) == 1500  # capped at 10 F
    assert iteration_frames("mmdil@0.05", 150, "equal_attention", cap=2.5) == 375
    for m in ("hgdagger", "dagger", "bc", "mmdil", "mmdil_paper"):  # every step watched, or no rate: F
        assert iteration_frames(m, 150, "equal_attention") == 150
    with pytest.raises(ValueError, match="attention_cap"):
        iteration_frames("mmdil@0.2", 150, "equal_attention", cap=0.5)
    with pytest.raises(ValueError, match="protocol"):
        iteration_frames("mmdil@0.2", 150, "equal_oracle")
