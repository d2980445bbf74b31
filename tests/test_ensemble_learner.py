"""The step-budget MLP, the batched bootstrap ensemble (against its one-fit-per-member reference), warm starts,
the ensemble gate that uses the policy's own members, and the fit time in the records."""

import pytest
import torch
from conftest import make_point_env, point_oracle

from torchrl_mmdil import (
    DecisionTreeLearner,
    EnsembleLearner,
    EnsembleNovelty,
    HGDAgger,
    MemberDisagreement,
    MLPLearner,
    RobotGatedDAgger,
    fast_paths,
    member_actions,
)
from torchrl_mmdil.learners import minibatches as _minibatches


def _data(n=120, d=5, k=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g)
    return x, torch.tanh(x[:, :k] * 1.5 + 0.3 * x[:, k : 2 * k])


class CountSteps:
    """Counts torch's Adam steps (monkeypatched in)."""

    def __init__(self, monkeypatch):
        self.n = 0
        for cls in (torch.optim.Adam,):
            step = cls.step

            def counted(opt, *a, _step=step, **kw):
                self.n += 1
                return _step(opt, *a, **kw)

            monkeypatch.setattr(cls, "step", counted)


@pytest.mark.parametrize("n", [7, 300, 1000])
@pytest.mark.parametrize("fast", [True, False])
def test_mlp_trains_the_same_number_of_steps_at_every_data_size(monkeypatch, n, fast):
    counter = CountSteps(monkeypatch)
    x, y = _data(n)
    with fast_paths(fast):
        MLPLearner(steps=37, batch_size=64).fit(x, y)
        assert counter.n == 37
        counter.n = 0
        MLPLearner(epochs=3, batch_size=64).fit(x, y)  # epochs: the steps grow with the data
        assert counter.n == 3 * -(-n // 64)


def test_minibatches_cycle_through_every_row_equally():
    b = _minibatches(10, steps=7, batch_size=4, generator=torch.Generator().manual_seed(0))
    assert b.shape == (7, 4)
    counts = torch.bincount(b.reshape(-1), minlength=10)
    assert sorted(counts.tolist()) == [2, 2] + [3] * 8  # 28 draws: 2 whole epochs and 8 rows of a third
    first = b.reshape(-1)[:10]
    assert sorted(first.tolist()) == list(range(10))  # the first 10 indices are one permutation
    assert _minibatches(3, 5, 256, torch.Generator()).shape == (5, 3)  # fewer rows than a batch: all of them


def test_mlp_fits_seeded_and_fits_a_smooth_map():
    x, y = _data(400)
    a = MLPLearner(steps=800, lr=3e-3, early_stopping=None).fit(x, y)
    b = MLPLearner(steps=800, lr=3e-3, early_stopping=None).fit(x, y)
    assert torch.equal(a.module(x), b.module(x))
    assert (a.module(x) - y).pow(2).mean() < 0.05 * y.var()
    assert not torch.equal(MLPLearner(steps=800, lr=3e-3, seed=1, early_stopping=None).fit(x, y).module(x), a.module(x))


def test_one_step_is_adams_first_step_by_hand():
    """Adam's first step moves every weight by lr * sign(grad) (m / sqrt(v) = g / |g|): checked against a
    torchrl MLP with the same initial weights and the gradient of the mean squared error computed here."""
    x, y = _data(9, d=3, k=1)
    learner = MLPLearner(num_cells=(4,), steps=1, lr=0.01, batch_size=64)
    fitted = learner.fit(x, y)
    net = learner._net(3, 1, seed=0)
    xs = (x - x.mean(0)) / x.std(0)
    ys = (y - y.mean(0)) / y.std(0)
    torch.nn.functional.mse_loss(net(xs), ys).backward()
    got = [m for m in fitted.module.actor.modules() if isinstance(m, torch.nn.Linear)]
    for m, g in zip([m for m in net.modules() if isinstance(m, torch.nn.Linear)], got):
        want = m.weight.detach() - 0.01 * torch.sign(m.weight.grad)
        assert torch.allclose(g.weight, want, atol=1e-6)


@pytest.mark.parametrize("bootstrap", [True, False])
def test_batched_ensemble_equals_one_fit_per_member(bootstrap):
    x, y = _data(150)
    base = MLPLearner(steps=150, batch_size=32, lr=3e-3, weight_decay=1e-4, seed=3)
    fast = EnsembleLearner(base, members=4, bootstrap=bootstrap).fit(x, y)
    ref = EnsembleLearner(base, members=4, bootstrap=bootstrap, batched=False).fit(x, y)
    q = torch.randn(40, 5)
    assert torch.allclose(member_actions(fast, q), member_actions(ref, q), atol=1e-5)
    assert torch.allclose(fast.module(q), member_actions(fast, q).mean(0), atol=1e-6)  # the policy: their mean
    # member k independently: a copy of the base with seed 3 + k on the rows drawn from Generator(3 + n)
    rows = torch.randint(150, (4, 150), generator=torch.Generator().manual_seed(3 + 150))
    for k in (0, 3):
        idx = rows[k] if bootstrap else torch.arange(150)
        alone = MLPLearner(steps=150, batch_size=32, lr=3e-3, weight_decay=1e-4, seed=3 + k).fit(x[idx], y[idx])
        assert torch.allclose(member_actions(fast, q)[k], alone.module(q), atol=1e-5)


def test_ensemble_answers_any_batch_shape_and_is_seeded():
    x, y = _data(60)
    ens = EnsembleLearner(MLPLearner(steps=30), members=3)
    a, b = ens.fit(x, y), ens.fit(x, y)
    q = torch.randn(2, 7, 5)
    assert a.module(q).shape == (2, 7, 2) and member_actions(a, q).shape == (3, 2, 7, 2)
    assert torch.equal(a.module(q), b.module(q))
    assert a.module(torch.zeros(0, 5)).shape == (0, 2)
    assert a.module(q.double()).dtype == torch.float32


def test_tree_ensemble_by_the_reference_path():
    x, y = _data(80)
    ens = EnsembleLearner(DecisionTreeLearner(max_depth=4), members=3, batched=False).fit(x, y)
    rows = torch.randint(80, (3, 80), generator=torch.Generator().manual_seed(0 + 80))
    want = torch.stack(
        [DecisionTreeLearner(max_depth=4, random_state=k).fit(x[rows[k]], y[rows[k]]).module(x) for k in range(3)]
    )
    assert torch.allclose(member_actions(ens, x), want)


def test_member_disagreement_is_the_members_variance():
    x, y = _data(60)
    policy = EnsembleLearner(MLPLearner(steps=30), members=4).fit(x, y)
    novelty = MemberDisagreement()
    assert torch.isnan(novelty.score(x[:3])).all()  # nothing attached yet
    novelty.attach(policy)
    m = member_actions(policy, x)
    brute = ((m - m.mean(0)) ** 2).mean(0).mean(-1)
    assert torch.allclose(novelty.score(x), brute, atol=1e-7)
    with pytest.raises(ValueError, match="EnsembleLearner"):
        novelty.attach(MLPLearner(steps=5).fit(x, y))


def test_bad_input_is_refused_naming_the_parameter():
    with pytest.raises(ValueError, match="members"):
        EnsembleLearner(MLPLearner(), members=1)
    with pytest.raises(ValueError, match="batched=False"):
        EnsembleLearner(DecisionTreeLearner())
    with pytest.raises(ValueError, match="steps"):
        MLPLearner(steps=0)
    with pytest.raises(ValueError, match="steps"):
        MLPLearner(steps=-5)
    with pytest.raises(ValueError, match="not both"):
        MLPLearner(steps=100, epochs=10)
    assert MLPLearner(epochs=10).steps is None and MLPLearner().steps == 2000
    with pytest.raises(ValueError, match="warm_start"):
        MLPLearner(epochs=10, warm_start=True)
    with pytest.raises(ValueError, match="activation"):
        MLPLearner(activation="swish")
    with pytest.raises(ValueError, match="device"):
        MLPLearner(device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device='cuda'"):
            MLPLearner(device="cuda")


def test_a_member_gate_without_an_ensemble_learner_is_refused_before_the_oracle_is_asked():
    calls = []

    def oracle(obs):
        calls.append(1)
        return point_oracle(obs)

    with pytest.raises(ValueError, match="MemberDisagreement"):
        RobotGatedDAgger(
            make_point_env(),
            oracle,
            MLPLearner(steps=5),
            gamma=0.1,
            frames_per_iteration=20,
            query_rate=0.2,
            novelty=MemberDisagreement(),
        )
    assert calls == []
    with pytest.raises(ValueError, match="base"):
        EnsembleLearner(MLPLearner)  # the class, not a learner
    with pytest.raises(ValueError, match="lr"):
        MLPLearner(lr=float("inf"))
    with pytest.raises(ValueError, match="intervention_weight"):
        MLPLearner(intervention_weight=float("inf"))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_learner_answers_on_the_callers_device():
    x, y = _data(50)
    for learner in (MLPLearner(steps=20, device="cuda"), EnsembleLearner(MLPLearner(steps=20, device="cuda"), 3)):
        expert = learner.fit(x, y)
        assert next(expert.module.parameters()).device.type == "cuda"
        assert expert.module(x).device.type == "cpu" and expert.module(x.cuda()).device.type == "cuda"
        assert torch.allclose(expert.module(x), expert.module(x.cuda()).cpu(), atol=1e-5)


def test_warm_start_starts_from_the_previous_fit():
    x, y = _data(100)
    first = MLPLearner(steps=200, lr=3e-3).fit(x, y)
    warm = MLPLearner(steps=1, lr=1e-7, warm_start=True)
    near = warm.fit(x, y, init=first)  # one tiny step from the first fit's weights
    assert torch.allclose(near.module(x), first.module(x), atol=1e-4)
    cold = MLPLearner(steps=1, lr=1e-7, warm_start=False).fit(x, y, init=first)  # init ignored
    assert not torch.allclose(cold.module(x), first.module(x), atol=1e-2)
    other = MLPLearner(num_cells=(8,), steps=1, warm_start=True).fit(x, y, init=first)  # other shapes: fresh
    assert other.module(x).shape == (100, 2)
    ens = EnsembleLearner(MLPLearner(steps=100, warm_start=True), 3)
    e1 = ens.fit(x, y)
    tiny = MLPLearner(steps=1, lr=1e-7, warm_start=True)
    for batched in (True, False):  # either path starts member k from member k of the previous fit
        e2 = EnsembleLearner(tiny, 3, batched=batched).fit(x, y, init=e1)
        assert torch.allclose(member_actions(e2, x), member_actions(e1, x), atol=1e-4)
    warm = EnsembleLearner(MLPLearner(steps=50, warm_start=True), 3)
    a = warm.fit(x, y, init=e1)
    b = EnsembleLearner(MLPLearner(steps=50, warm_start=True), 3, batched=False).fit(x, y, init=e1)
    assert torch.allclose(member_actions(a, x), member_actions(b, x), atol=1e-5)


def test_loops_warm_start_from_the_last_policy_and_resume_the_same_chain(tmp_path):
    def run(iterations, ckpt=None):
        algo = HGDAgger(
            make_point_env(),
            point_oracle,
            MLPLearner(steps=60, warm_start=True),
            gamma=0.05,
            frames_per_iteration=40,
            progress=False,
        )
        return algo, algo.train(iterations, checkpoint_dir=ckpt)

    algo, records = run(3)
    assert sum(r.labels for r in records[1:]) > 0
    _, again = run(3, str(tmp_path))  # the same run, committed as it goes
    _, resumed = run(3, str(tmp_path))  # a fresh loop: restores and refits the chain of warm fits
    q = torch.randn(30, 2)
    assert torch.equal(resumed[-1].policy.module(q), records[-1].policy.module(q))
    assert torch.equal(again[-1].policy.module(q), records[-1].policy.module(q))


def test_the_ensemble_gate_uses_an_ensemble_learners_own_members(tmp_path):
    def make(ckpt=None, learner=None):
        return RobotGatedDAgger(
            make_point_env(),
            point_oracle,
            learner or EnsembleLearner(MLPLearner(steps=40), members=3),
            gamma=0.05,
            frames_per_iteration=40,
            query_rate=0.3,
            progress=False,
        )

    algo = make()
    assert isinstance(algo.intervention.novelty, MemberDisagreement)
    records = algo.train(3, checkpoint_dir=str(tmp_path))
    q = torch.randn(25, 2)
    m = member_actions(algo.policy, q)
    assert torch.allclose(algo.intervention.novelty.score(q), m.var(0, correction=0).mean(-1))
    assert all(r.fit_s > 0 for r in records if r.labels)  # every iteration with labels refits
    resumed = make()
    again = resumed.train(3, checkpoint_dir=str(tmp_path))  # nothing left to run: restored and refit
    assert [r.fit_s for r in again] == [0.0] * 4  # restored records: no iteration's fitting time
    assert resumed.fit_seconds == 0.0  # the restore's refits are not charged to the next iteration
    assert torch.equal(again[-1].policy.module(q), records[-1].policy.module(q))
    assert torch.equal(resumed.intervention.novelty.score(q), algo.intervention.novelty.score(q))
    plain = make(learner=MLPLearner(steps=40))  # any other learner: bootstrap copies beside it, as before
    assert isinstance(plain.intervention.novelty, EnsembleNovelty)


def test_intervention_weights_by_hand():
    from torchrl_mmdil.learners import intervention_weights

    g = torch.tensor([0, 0, 0, 1, 2])
    assert torch.allclose(intervention_weights(g, "balanced"), torch.tensor([1 / 6] * 3 + [1 / 4] * 2).double())
    assert intervention_weights(g, 3.0).tolist() == [1, 1, 1, 3, 3]
    assert intervention_weights(torch.zeros(4, dtype=torch.long), "balanced") is None  # no corrections: uniform
    draws = _minibatches(5, 4000, 5, torch.Generator().manual_seed(0), intervention_weights(g, "balanced"))
    share = (draws >= 3).double().mean().item()  # rows 3, 4 are the corrections
    assert abs(share - 0.5) < 0.02
    with pytest.raises(ValueError, match="intervention_weight"):
        MLPLearner(intervention_weight=0)
    with pytest.raises(ValueError, match="intervention_weight"):
        MLPLearner(intervention_weight="equal")
    with pytest.raises(ValueError, match="groups"):
        MLPLearner(steps=5, intervention_weight=2.0).fit(*_data(10), groups=torch.zeros(9, dtype=torch.long))


def test_weighted_batched_ensemble_equals_one_fit_per_member():
    x, y = _data(90)
    groups = torch.repeat_interleave(torch.arange(3), torch.tensor([50, 25, 15]))
    base = MLPLearner(steps=80, batch_size=32, intervention_weight="balanced")
    fast = EnsembleLearner(base, members=3).fit(x, y, groups=groups)
    ref = EnsembleLearner(base, members=3, batched=False).fit(x, y, groups=groups)
    assert torch.allclose(member_actions(fast, x), member_actions(ref, x), atol=1e-5)
    unweighted = EnsembleLearner(MLPLearner(steps=80, batch_size=32), members=3).fit(x, y, groups=groups)
    assert not torch.allclose(member_actions(fast, x), member_actions(unweighted, x), atol=1e-3)


class SpyLearner(MLPLearner):
    def __init__(self, **kw):
        super().__init__(steps=5, **kw)
        self.seen = []

    def fit(self, observations, actions, **kw):
        self.seen.append(kw)
        return super().fit(observations, actions, **kw)


@pytest.mark.parametrize("weight", [None, "balanced"])
def test_loops_give_each_pairs_partition_to_a_weighting_learner(weight):
    learner = SpyLearner(intervention_weight=weight)
    algo = HGDAgger(make_point_env(), point_oracle, learner, gamma=0.05, frames_per_iteration=30, progress=False)
    algo.train(2)
    if weight is None:  # a learner that weights nothing is called as any learner is: fit(observations, actions)
        assert all("groups" not in kw for kw in algo.learner.seen)
        return
    sizes = algo.buffer.sizes
    last = algo.learner.seen[-1]["groups"]
    assert last.tolist() == torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes)).tolist()
    assert algo.learner.seen[0]["groups"].tolist() == [0] * sizes[0]  # pi_0: D_0 alone


def test_ensemble_novelty_fits_its_copies_in_one_pass_with_an_mlp():
    x, y = _data(80)
    fast = EnsembleNovelty(MLPLearner(steps=40), members=3, seed=2)
    assert fast.batched and not EnsembleNovelty(DecisionTreeLearner(), members=3).batched
    fast.fit(x, y)
    ref = EnsembleLearner(MLPLearner(steps=40), 3, seed=2, batched=False).fit(x, y)  # rows from seed + n too
    m = member_actions(ref, x)
    assert torch.allclose(fast.score(x), m.var(0, correction=0).mean(-1), atol=1e-6)
    loop = EnsembleNovelty(MLPLearner(steps=40), members=3, seed=2, batched=False)  # the copies one by one
    loop.fit(x, y)
    assert loop.score(x).shape == (80,) and not loop.batched


def test_mmdil_gives_each_experts_data_its_partitions():
    from torchrl_mmdil import MMDIL

    for expert_data in ("cumulative", "with_d0", "own"):
        learner = SpyLearner(intervention_weight=2.0)
        algo = MMDIL(
            make_point_env(),
            point_oracle,
            learner,
            alpha=0.0,
            gamma=0.05,
            frames_per_iteration=30,
            progress=False,
            variant="paper",
            expert_data=expert_data,
        )
        algo.train(2)
        sizes = algo.buffer.sizes
        assert len(sizes) >= 2 and len(algo.learner.seen) == len(sizes)
        parts = {"cumulative": range(len(sizes)), "with_d0": [0, len(sizes) - 1], "own": [len(sizes) - 1]}
        want = torch.cat([torch.full((sizes[k],), k) for k in parts[expert_data]])
        assert algo.learner.seen[-1]["groups"].tolist() == want.tolist()


def test_benchmark_methods_name_the_ensemble_designs():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
    from mmdil_recipes.experiment import MethodSpec, make_algorithm

    env = make_point_env()
    peer = make_algorithm(MethodSpec("gated_ensemble@0.2", gamma=0.1), env, point_oracle, MLPLearner(steps=5), 20)
    assert isinstance(peer.learner, MLPLearner) and isinstance(peer.intervention.novelty, EnsembleNovelty)
    thrifty = make_algorithm(
        MethodSpec("gated_ensemble_policy@0.2", gamma=0.1), env, point_oracle, MLPLearner(steps=5), 20
    )
    assert isinstance(thrifty.learner, EnsembleLearner) and thrifty.learner.batched
    assert isinstance(thrifty.intervention.novelty, MemberDisagreement)
    trees = make_algorithm(
        MethodSpec("gated_ensemble_policy@0.2", gamma=0.1), env, point_oracle, DecisionTreeLearner(), 20
    )
    assert isinstance(trees.learner, EnsembleLearner) and not trees.learner.batched
