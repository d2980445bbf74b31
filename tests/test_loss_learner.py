"""LossLearner (any TorchRL actor, any TorchRL loss), held-out early stopping, the TensorDict learner protocol,
and ensembles of any actor the tensordict way, against hand-worked cases and their references."""

import functools

import pytest
import torch
from conftest import make_point_env, point_oracle
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MLP, Actor, ProbabilisticActor
from torchrl.objectives import BCLoss

from torchrl_mmdil import (
    MMDIL,
    EarlyStopping,
    EnsembleLearner,
    HGDAgger,
    LossLearner,
    MLPLearner,
    member_actions,
)
from torchrl_mmdil.keys import ITERATION
from torchrl_mmdil.learners import PairLearner, as_learner, labelled_data, takes_tensordict


def _data(n=120, d=4, k=2, seed=0, noise=0.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g)
    y = torch.tanh(x[:, :k] * 1.5 + 0.3 * x[:, k : 2 * k]) + noise * torch.randn(n, k, generator=g)
    return x, y


def _linear_actor(d=4, k=2, obs="observation", act="action"):
    return TensorDictModule(nn.Linear(d, k), in_keys=[obs], out_keys=[act])


def _mlp_actor(d=4, k=2):
    return Actor(MLP(in_features=d, out_features=k, num_cells=[32, 32]), in_keys=["observation"])


def _gaussian_actor(d=4, k=2):
    net = TensorDictModule(
        nn.Sequential(MLP(in_features=d, out_features=2 * k, num_cells=[32, 32]), NormalParamExtractor()),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    return ProbabilisticActor(
        net, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=torch.distributions.Normal
    )


def test_one_step_is_adams_first_step_on_any_actor():
    """A deterministic actor under BCLoss (mean squared error): Adam's first step moves each weight by
    lr * sign(grad), from the weights reset_parameters() draws under the seed — computed here by hand."""
    x, y = _data(9, d=3, k=1)
    learner = LossLearner(_linear_actor(3, 1), steps=1, lr=0.01, early_stopping=None, seed=5)
    fitted = learner.fit(x, y)
    torch.manual_seed(5)
    lin = nn.Linear(3, 1)  # its constructor's reset_parameters(): the same draws
    nn.functional.mse_loss(lin(x), y).backward()
    got = fitted.module.actor.module
    assert torch.allclose(got.weight, lin.weight.detach() - 0.01 * torch.sign(lin.weight.grad), atol=1e-6)
    assert torch.allclose(got.bias, lin.bias.detach() - 0.01 * torch.sign(lin.bias.grad), atol=1e-6)
    assert fitted.module.trained_steps == 1


def test_any_actor_and_loss_fits_and_answers_like_the_loop_expects():
    x, y = _data(300)
    for actor in (_mlp_actor(), _gaussian_actor()):
        learner = LossLearner(actor, BCLoss(actor), steps=600, lr=3e-3, standardize=True, early_stopping=None)
        expert = learner.fit(x, y)
        mse = (expert.module(x) - y).pow(2).mean()
        assert mse < 0.1 * y.var(), (type(actor).__name__, mse)
        td = expert(TensorDict(observation=x[:5].double(), batch_size=[5]))  # float64 in, float32 out
        assert td["action"].shape == (5, 2) and td["action"].dtype == torch.float32
        assert torch.equal(expert.module(x[:7]), expert.module(x[:7]))  # the Gaussian's mode: deterministic
        assert expert.module(torch.zeros(2, 3, 4)).shape == (2, 3, 2)
    # the user's actor is left as it was: each fit trains a fresh copy
    actor = _mlp_actor()
    before = [p.clone() for p in actor.parameters()]
    LossLearner(actor, steps=20).fit(x, y)
    assert all(torch.equal(a, b) for a, b in zip(before, actor.parameters()))


def test_other_losses_and_optimisers():
    x, y = _data(200)
    actor = _mlp_actor()
    l1 = LossLearner(actor, BCLoss(actor, loss_function="l1"), steps=300, early_stopping=None)
    sgd = LossLearner(
        actor, steps=300, early_stopping=None, optimizer=functools.partial(torch.optim.SGD, lr=0.05, momentum=0.9)
    )
    for learner in (l1, sgd):
        assert (learner.fit(x, y).module(x) - y).pow(2).mean() < 0.3 * y.var()
    kept = LossLearner(actor, steps=1, lr=1e-9, reinitialize=False, early_stopping=None).fit(x, y)
    assert torch.allclose(kept.module(x), actor(TensorDict(observation=x, batch_size=[200]))["action"], atol=1e-5)


def test_early_stopping_is_the_fixed_budget_at_the_step_count_it_chose():
    """The chosen step count trains the final fit on every pair from the same start: the same weights as a
    fixed budget of that many steps."""
    x, y = _data(240, noise=0.3)
    stop = EarlyStopping(holdout=0.25, every=20, patience=3, min_steps=40)
    early = MLPLearner(steps=2000, lr=3e-3, early_stopping=stop).fit(x, y)
    chosen = early.module.trained_steps
    assert 40 <= chosen < 2000 and chosen % 20 == 0
    fixed = MLPLearner(steps=chosen, lr=3e-3, early_stopping=None).fit(x, y)
    assert torch.equal(early.module(x), fixed.module(x))
    # the held-out rows are what chose it: their loss is no lower at the ceiling than at the choice
    order = torch.randperm(240, generator=torch.Generator().manual_seed(0 + 240))
    held, rest = order[:60], order[60:]
    scores = {}
    for s in (chosen, 2000):
        fit = MLPLearner(steps=s, lr=3e-3, early_stopping=None).fit(x[rest], y[rest])
        scores[s] = (fit.module(x[held]) - y[held]).pow(2).mean().item()
    assert scores[chosen] < scores[2000]


def test_early_stopping_floor_and_tiny_data():
    x, y = _data(12)
    stop = EarlyStopping()
    few = MLPLearner(steps=2000, early_stopping=stop).fit(x, y)  # 12 pairs: too few to hold 8 out, the floor
    assert few.module.trained_steps == 200
    assert MLPLearner(steps=150, early_stopping=stop).fit(*_data(400)).module.trained_steps == 150  # under the floor
    assert MLPLearner().early_stopping is None and MLPLearner().fit(x, y).module.trained_steps == 2000
    assert MLPLearner(early_stopping={"holdout": 0.3}).early_stopping == EarlyStopping(holdout=0.3)  # Hydra's


def test_bad_input_is_refused_naming_the_parameter():
    actor = _mlp_actor()
    with pytest.raises(ValueError, match="observation_key"):
        LossLearner(_linear_actor(obs="obs"))
    with pytest.raises(ValueError, match="action_key"):
        LossLearner(_linear_actor(act="act"))
    with pytest.raises(ValueError, match="actor must be a TensorDictModule"):
        LossLearner(nn.Linear(4, 2))
    with pytest.raises(ValueError, match="loss must be a torchrl.objectives.LossModule"):
        LossLearner(actor, nn.MSELoss())
    with pytest.raises(ValueError, match="loss must be built on this actor"):
        LossLearner(actor, BCLoss(_mlp_actor()))
    with pytest.raises(ValueError, match="set_keys"):
        other = BCLoss(actor)
        other.set_keys(action="expert_action")
        LossLearner(actor, other)
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="steps"):
            LossLearner(actor, steps=bad)
    with pytest.raises(ValueError, match="device"):
        LossLearner(actor, device="tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device='cuda'"):
            LossLearner(actor, device="cuda")
    with pytest.raises(ValueError, match="early_stopping"):
        LossLearner(actor, early_stopping=0.2)
    with pytest.raises(ValueError, match="holdout"):
        EarlyStopping(holdout=1.5)
    with pytest.raises(ValueError, match="min_steps"):
        EarlyStopping(min_steps=0)
    with pytest.raises(ValueError, match="optimizer"):
        LossLearner(actor, optimizer="adam")
    with pytest.raises(ValueError, match="members"):
        EnsembleLearner(LossLearner(actor), members=1)
    with pytest.raises(ValueError, match="data has no observation_key"):
        LossLearner(actor, steps=2).fit(TensorDict(obs=torch.zeros(3, 4), action=torch.zeros(3, 2), batch_size=[3]))


def test_a_mismatched_actor_is_refused_before_the_oracle_is_asked():
    calls = []

    def oracle(obs):
        calls.append(1)
        return point_oracle(obs)

    actor = TensorDictModule(nn.Linear(2, 2), in_keys=["obs"], out_keys=["action"])
    learner = LossLearner(actor, observation_key="obs", steps=5)
    with pytest.raises(ValueError, match="observation_key"):
        HGDAgger(make_point_env(), oracle, learner, gamma=0.1, frames_per_iteration=20)
    assert calls == []


class TensorDictSpy:
    """A learner of the TensorDict protocol: fit(data) sees the pairs and their iterations."""

    def __init__(self):
        self.seen = []
        self.inner = MLPLearner(steps=5)

    def fit(self, data):
        self.seen.append(data.clone())
        return self.inner.fit(data)


def test_loops_hand_a_tensordict_learner_each_pairs_iteration():
    spy = TensorDictSpy()
    assert takes_tensordict(spy) and as_learner(spy) is spy
    algo = HGDAgger(make_point_env(), point_oracle, spy, gamma=0.05, frames_per_iteration=30, progress=False)
    algo.train(2)
    sizes = algo.buffer.sizes
    last = spy.seen[-1]
    assert last[ITERATION].tolist() == torch.repeat_interleave(torch.arange(len(sizes)), torch.tensor(sizes)).tolist()
    assert torch.equal(last["observation"], algo.buffer.all()["observation"].float())
    assert spy.seen[0][ITERATION].tolist() == [0] * sizes[0]
    mmdil = TensorDictSpy()
    MMDIL(
        make_point_env(), point_oracle, mmdil, alpha=0.0, gamma=0.05, frames_per_iteration=30, progress=False,
        variant="paper", expert_data="own",
    ).train(2)  # fmt: skip
    assert [set(d[ITERATION].tolist()) for d in mmdil.seen] == [{k} for k in range(len(mmdil.seen))]


def test_the_pair_protocol_keeps_working_through_the_adapter():
    class Pairs:
        def __init__(self):
            self.calls = 0

        def fit(self, observations, actions):
            self.calls += 1
            return MLPLearner(steps=5).fit(observations, actions)

    learner = Pairs()
    assert not takes_tensordict(learner) and isinstance(as_learner(learner), PairLearner)
    HGDAgger(make_point_env(), point_oracle, learner, gamma=0.05, frames_per_iteration=30, progress=False).train(1)
    assert learner.calls == 2
    x, y = _data(20)
    td = labelled_data(x, y, torch.zeros(20, dtype=torch.long))
    assert torch.equal(MLPLearner(steps=30).fit(td).module(x), MLPLearner(steps=30).fit(x, y).module(x))


@pytest.mark.parametrize("make_actor", [_linear_actor, _gaussian_actor])
def test_an_ensemble_of_any_actor_under_vmap_equals_one_fit_per_member(make_actor):
    x, y = _data(100)
    base = LossLearner(make_actor(), steps=60, batch_size=32, lr=3e-3, early_stopping=None, standardize=True)
    batched = EnsembleLearner(base, members=3).fit(x, y)
    loop = EnsembleLearner(base, members=3, batched=False).fit(x, y)
    q = torch.randn(30, 4)
    assert torch.allclose(member_actions(batched, q), member_actions(loop, q), atol=1e-5)
    assert torch.allclose(batched.module(q), member_actions(batched, q).mean(0), atol=1e-6)
    assert member_actions(batched, q).var(0).mean() > 0  # members differ: their seeds and resamples


def test_early_stopped_ensemble_members_each_choose_as_alone():
    x, y = _data(200, noise=0.3)
    stop = EarlyStopping(every=20, patience=3, min_steps=40)
    base = MLPLearner(steps=1000, lr=3e-3, early_stopping=stop)
    batched = EnsembleLearner(base, members=3).fit(x, y)
    loop = EnsembleLearner(base, members=3, batched=False).fit(x, y)
    assert batched.module.trained_steps == [m.module.trained_steps for m in loop.module.experts]
    assert torch.allclose(member_actions(batched, x), member_actions(loop, x), atol=1e-5)


def test_warm_start_starts_from_the_previous_fit():
    x, y = _data(100)
    actor = _mlp_actor()
    first = LossLearner(actor, steps=200, lr=3e-3).fit(x, y)
    near = LossLearner(actor, steps=1, lr=1e-7, warm_start=True).fit(x, y, init=first)
    assert torch.allclose(near.module(x), first.module(x), atol=1e-4)
    cold = LossLearner(actor, steps=1, lr=1e-7).fit(x, y, init=first)
    assert not torch.allclose(cold.module(x), first.module(x), atol=1e-2)


def test_the_preset_is_plain_autograd_and_adam_bit_for_bit():
    """MLPLearner through BCLoss equals the plain loop written here — a torchrl MLP seeded as the learner seeds it,
    standardised data, the learner's minibatches, torch's single-tensor Adam on the mean squared error — bit for
    bit (the hand-written fit it replaced was tested equal to this same loop)."""
    from torchrl_mmdil.learners import minibatches

    x, y = _data(90)
    opt = functools.partial(torch.optim.Adam, lr=3e-3, foreach=False)
    learner = MLPLearner(num_cells=(16, 16), steps=40, batch_size=32, lr=3e-3, seed=4, optimizer=opt)
    fitted = learner.fit(x, y)
    torch.manual_seed(4)
    net = MLP(in_features=4, out_features=2, num_cells=[16, 16], activation_class=nn.Tanh)
    xs, ys = (x - x.mean(0)) / x.std(0), (y - y.mean(0)) / y.std(0)
    adam = torch.optim.Adam(net.parameters(), lr=3e-3, foreach=False)
    for idx in minibatches(90, 40, 32, torch.Generator().manual_seed(4)):
        loss = nn.functional.mse_loss(net(xs[idx]), ys[idx])
        adam.zero_grad()
        loss.backward()
        adam.step()
    want = net(xs).detach() * y.std(0) + y.mean(0)
    assert torch.equal(fitted.module(x), want)


def test_the_fingerprint_is_the_same_in_another_process_and_changes_with_the_settings():
    import subprocess
    import sys

    from torchrl_mmdil.modules import identity

    code = (
        "import torch, functools; from torchrl_mmdil import MLPLearner, EarlyStopping; "
        "from torchrl_mmdil.modules import identity; "
        "print(identity(MLPLearner(early_stopping=EarlyStopping(), optimizer=lambda p: torch.optim.SGD(p, lr=0.1))))"
    )
    here = identity(MLPLearner(early_stopping=EarlyStopping(), optimizer=lambda p: torch.optim.SGD(p, lr=0.1)))
    there = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    # a lambda by its code and data digests (its qualname says where it was written), never by its address
    assert "0x" not in here and here.split("<lambda>")[1] == there.split("<lambda>")[1]
    assert here.split("'optimizer'")[0] == there.split("'optimizer'")[0]
    assert identity(MLPLearner(steps=10)) != identity(MLPLearner(steps=11))
    assert identity(LossLearner(_mlp_actor())) != identity(LossLearner(_mlp_actor()))  # other initial weights
