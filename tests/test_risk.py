"""ThriftyDAgger's risk half: failure labels from rollouts, the learned estimate, the gate that also asks where
it is high, and a resumed run that refits the same estimate."""

import pytest
import torch
from conftest import GoalEnv, make_point_env, point_oracle
from tensordict import TensorDict
from torchrl.envs import GymWrapper
from torchrl.envs.gym_like import default_info_dict_reader

from torchrl_mmdil import (
    QUERIED,
    RISK,
    DecisionTreeLearner,
    FailureRisk,
    KNNNovelty,
    NoveltyGate,
    RobotGatedDAgger,
    failure_labels,
)


def _brute_labels(fail, done, horizon):
    B, T = fail.shape
    label = torch.zeros(B, T, dtype=torch.bool)
    known = torch.zeros(B, T, dtype=torch.bool)
    for b in range(B):
        for t in range(T):
            hit, ended = False, False
            for u in range(t, T):
                if fail[b, u] and u - t < horizon:
                    hit = True
                if done[b, u]:
                    ended = True
                    break
            label[b, t] = hit
            known[b, t] = hit or ended or T - t >= horizon
    return label, known


@pytest.mark.parametrize("horizon", [1, 3, 6])
def test_failure_labels_against_brute_force(horizon):
    gen = torch.Generator().manual_seed(horizon)
    B, T = 3, 40
    crash = torch.rand(B, T, generator=gen) < 0.08
    done = crash | (torch.rand(B, T, generator=gen) < 0.05)  # a crash ends its episode; others end too
    success = done & ~crash & (torch.rand(B, T, generator=gen) < 0.5)
    batch = TensorDict(
        {"next": {"crash": crash.unsqueeze(-1), "done": done.unsqueeze(-1), "success": success.unsqueeze(-1)}},
        batch_size=[B, T],
    )
    label, known = failure_labels(batch, ["crash"], horizon=horizon)
    want = _brute_labels(crash, done, horizon)
    assert torch.equal(label, want[0]) and torch.equal(known, want[1])
    # with a success key: an episode that ends without success is a failure at its end
    label, known = failure_labels(batch, (), "success", horizon=horizon)
    want = _brute_labels(done & ~success, done, horizon)
    assert torch.equal(label, want[0]) and torch.equal(known, want[1])


def test_the_estimate_learns_where_failures_follow():
    # states x in [0, 1]; the step from x > 0.7 fails (and ends its episode)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(1, 400, 1, generator=gen)
    crash = x[..., 0] > 0.7
    batch = TensorDict({"observation": x, "next": {"crash": crash, "done": crash}}, batch_size=[1, 400])
    risk = FailureRisk(["crash"], horizon=1)
    assert risk.score(torch.rand(5, 1)).eq(0).all()  # nothing observed: no risk
    risk.observe(batch)
    risk.fit()
    s = risk.score(torch.tensor([[0.1], [0.3], [0.85], [0.95]]))
    assert s[:2].max() < 0.3 and s[2:].min() > 0.7 and ((s >= 0) & (s <= 1)).all()
    again = FailureRisk(["crash"], horizon=1)
    again.load_state_dict(risk.state_dict())  # what a checkpoint restores: the same estimate
    assert torch.equal(again.score(x[0]), risk.score(x[0]))


def test_the_gate_asks_risky_states_within_the_total_rate():
    class Risk:  # the estimate of x: risky above 0.9
        def fit(self, *a):
            pass

        def observe(self, batch):
            pass

        def score(self, states):
            return (states[:, 0] > 0.9).float()

    novelty = KNNNovelty(k=1)
    novelty.fit(torch.rand(50, 1, generator=torch.Generator().manual_seed(1)))
    gate = NoveltyGate(point_oracle, novelty, query_rate=0.2, risk=Risk(), risk_rate=0.05)
    gen = torch.Generator().manual_seed(2)
    asked = risky = risky_asked = 0
    for _ in range(3000):
        obs = torch.rand(1, 1, generator=gen)
        td = gate(TensorDict(observation=obs, action=torch.zeros(1, 1), batch_size=[1]))
        q = bool(td[QUERIED])
        asked += q
        risky += bool(td[RISK] > 0)
        risky_asked += q and bool(td[RISK] > 0)
    assert abs(asked / 3000 - 0.2) <= 0.2 * 0.2  # the total stays at query_rate
    assert risky_asked >= 0.5 * 0.05 * 3000  # the risk's share is asked
    assert gate.risk_threshold.floor == 0.0 and gate.risk_threshold.threshold() >= 0


def test_no_deficit_piles_up_at_the_floor():
    # a risk of 0 everywhere for 1,000 steps (nothing learned yet), then risky states: the level has not fallen,
    # so the risky states are not all asked in a burst
    from torchrl_mmdil import QueryRateThreshold

    t = QueryRateThreshold(0.05, floor=0.0)
    for _ in range(1000):
        t(torch.zeros(1))
    assert t.level == 1 - 0.05
    gen = torch.Generator().manual_seed(0)
    asked = [bool(t(torch.rand(1, generator=gen))) for _ in range(200)]
    assert sum(asked[:20]) <= 5 and abs(sum(asked) - 0.05 * 200) <= 1 / t.step_size


def _cliff():  # walk right to x >= 1, or fall at x <= -1 ('crash')
    env = GymWrapper(GoalEnv())
    env.set_info_dict_reader(default_info_dict_reader(["crash"]))
    return env


def _walk_right(obs):
    return torch.ones(torch.as_tensor(obs).shape[:-1] + (1,))


def test_risk_loop_learns_resumes_and_refuses_an_env_without_the_flag(tmp_path):
    def loop():
        return RobotGatedDAgger(
            _cliff(),
            _walk_right,
            DecisionTreeLearner(max_depth=2),
            gamma=0.5,
            frames_per_iteration=60,
            novelty="knn",
            query_rate=0.3,
            risk=FailureRisk(["crash"], horizon=3),
            risk_rate=0.1,
            progress=False,
        )

    whole = loop()
    records = whole.train(3)
    n_risk = whole.intervention.risk.labels.numel()
    assert 3 * (60 - 2) <= n_risk <= 3 * 60  # every iteration's batch, bar the steps whose label it cannot tell
    assert all(RISK in r.rollout.keys(True) for r in records[1:])
    first = loop()
    first.train(2, checkpoint_dir=tmp_path / "ckpt")
    resumed = loop()
    again = resumed.train(3, checkpoint_dir=tmp_path / "ckpt")
    assert [r.as_dict() for r in again] == [r.as_dict() for r in records]
    assert torch.equal(resumed.intervention.risk.labels, whole.intervention.risk.labels)
    assert resumed.intervention.risk_threshold.level == whole.intervention.risk_threshold.level

    asked = []

    def oracle(obs):
        asked.append(obs)
        return point_oracle(obs)

    with pytest.raises(ValueError, match="observation_key"):  # the risk would read other states than the gate
        RobotGatedDAgger(_cliff(), oracle, DecisionTreeLearner(), gamma=0.1, frames_per_iteration=10,
                         novelty="knn", query_rate=0.2, risk=FailureRisk(["crash"], observation_key="pixels"),
                         risk_rate=0.1)  # fmt: skip
    with pytest.raises(ValueError, match="workers=1"):
        RobotGatedDAgger(_cliff, oracle, DecisionTreeLearner(), gamma=0.1, frames_per_iteration=10,
                         novelty="knn", query_rate=0.2, risk=FailureRisk(["crash"]), risk_rate=0.1, workers=2)  # fmt: skip
    with pytest.raises(ValueError, match="crash"):  # the point env has no crash flag
        RobotGatedDAgger(make_point_env(), oracle, DecisionTreeLearner(), gamma=0.1, frames_per_iteration=10,
                         novelty="knn", query_rate=0.2, risk=FailureRisk(["crash"]), risk_rate=0.1)  # fmt: skip
    for kw, match in [
        (dict(query_rate=0.2, risk=FailureRisk(["crash"]), risk_rate=0.3), "risk_rate"),
        (dict(query_rate=0.2, risk_rate=0.1), "risk_rate"),
        (dict(alpha=0.5, risk=FailureRisk(["crash"]), risk_rate=0.1), "query_rate"),
        (dict(query_rate=0.2, risk=object(), risk_rate=0.1), "risk must have"),
    ]:
        with pytest.raises(ValueError, match=match):
            NoveltyGate(oracle, KNNNovelty(), **kw)
    for kw, match in [(dict(), "failure_keys"), (dict(failure_keys="crash"), "failure_keys"),
                      (dict(failure_keys=["crash"], horizon=0), "horizon")]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            FailureRisk(**kw)
    assert not asked


def test_the_recipes_risk_options():
    from mmdil_recipes.experiment import MethodSpec, make_risk

    risk = make_risk(_cliff(), ("collision", "crash"))
    assert risk.failure_keys == ("crash",) and risk.success_key is None  # the safety flags the env has
    with pytest.raises(ValueError, match="no failure flag"):
        make_risk(make_point_env(), ("crash",))
    only_success = GymWrapper(GoalEnv())  # panda-gym's flag name: an episode ending without it is the failure
    only_success.set_info_dict_reader(default_info_dict_reader(["is_success"]))
    risk = make_risk(only_success, ("collision", "crash"))
    assert risk.failure_keys == () and risk.success_key == "is_success"
    MethodSpec("gated_knn:risk@0.2", gate_options={"risk_rate": 0.05, "risk_horizon": 10})
    for method, options, match in [
        ("gated_knn:risk@0.2", {"risk_rate": 0.3}, "risk_rate"),  # more than the whole rate
        ("gated_knn:risk@0.2", {"risk_rate": 0.05, "risk_horizon": 0}, "horizon"),
        ("mmdil:risk@0.2", {"risk_rate": 0.05}, "robot-gated peer"),  # MMD-IL's gate has no risk half
        ("gated_knn:risk", {"risk_rate": 0.05}, "robot-gated peer"),  # a fixed alpha: no rate to share
        ("hgdagger", {"hold": 3}, "robot-gated"),
    ]:
        with pytest.raises(ValueError, match=match):
            MethodSpec(method, gate_options=options)
