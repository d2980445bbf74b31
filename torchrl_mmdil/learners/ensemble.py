"""``EnsembleLearner``: K bootstrap members of a base learner, trained together the tensordict way — their
weights stacked with ``TensorDict.from_modules`` and the base's loss run under ``torch.vmap`` — or one by one."""

from __future__ import annotations

import copy
import math

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, TensorDictParams, set_interaction_type
from torch import nn

from .. import _accel as switch
from .._checks import check_int, is_integer
from ..modules import tensor_function
from .data import as_learner, check_data, fit_data, minibatches
from .loss import EarlyStopping, LossLearner, make_optimizer, std_or_one, total_loss, trained_actor_of
from .mlp import MLPLearner

__all__ = ["EnsembleLearner", "StackedExperts", "member_actions"]

#: the elementwise activations the stacked MLP forward runs between its layers
_ELEMENTWISE = (nn.Tanh, nn.ReLU, nn.ELU, nn.GELU, nn.SiLU, nn.Identity)


def _mlp_layers(actor) -> list | None:
    """``[("linear", name) | ("act", module), ...]`` of an actor that is a TensorDictModule around an
    ``nn.Sequential`` (a torchrl ``MLP``) of ``nn.Linear`` layers with biases and elementwise activations; None for
    any other actor (which the ensemble runs under ``vmap``)."""
    net = getattr(actor, "module", None)
    if not isinstance(net, nn.Sequential) or type(actor) is not TensorDictModule:
        return None
    if type(net).forward is not nn.Sequential.forward and type(net).__name__ != "MLP":
        return None
    if getattr(net, "out_features", 0) is not None and not isinstance(getattr(net, "out_features", 0), int):
        return None  # a torchrl MLP with a shaped output reshapes it
    layers = []
    for name, m in net.named_children():
        if type(m) is nn.Linear and m.bias is not None:
            layers.append(("linear", name))
        elif type(m) in _ELEMENTWISE:
            layers.append(("act", m))
        else:
            return None
    return layers if layers and layers[-1][0] == "linear" else None


def _stacked_mlp_forward(layers, params: TensorDictBase, x: torch.Tensor) -> torch.Tensor:
    """K MLPs at once: ``x [K, N, d] -> [K, N, k]``, one ``baddbmm`` per layer with the members' stacked
    ``nn.Linear`` weights ``[K, out, in]`` (what ``vmap`` of the actor computes, in fewer operations)."""
    for kind, what in layers:
        if kind == "linear":
            w, b = params.get(("module", what, "weight")), params.get(("module", what, "bias"))
            x = torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))
        else:
            x = what(x)
    return x


class StackedExperts(nn.Module):
    """K trained actors of one architecture as one module: their weights stacked (``[K, ...]``, a
    ``TensorDict.from_modules``), each behind its own data's standardisation. ``forward`` answers the members'
    mean action, :meth:`members` every member's ``[K, *B, *act]``; a plain MLP actor runs as one batched matmul
    per layer (``fast_paths``), any other under ``torch.vmap``."""

    def __init__(self, actor, params: TensorDictBase, stats, observation_key, action_key, obs_shape, act_shape):
        super().__init__()
        self.actor = actor  # the template the stacked weights are swapped into
        self.params = TensorDictParams(params.detach().clone(), no_convert=True)
        self.observation_key, self.action_key = observation_key, action_key
        self.observation_shape, self.action_shape = tuple(obs_shape), tuple(act_shape)
        self.standardized = stats is not None
        for name in ("x_mean", "x_std", "y_mean", "y_std"):
            self.register_buffer(name, None if stats is None else stats[name])
        self.layers = _mlp_layers(actor)

    @property
    def num_members(self) -> int:
        return self.params.batch_size[0]

    def member_state(self, k: int) -> dict | None:
        """Member k's actor ``state_dict`` (a warm start's initial point), None past the last member."""
        if not 0 <= k < self.num_members:
            return None
        return {key: v.clone() for key, v in self.params[k].flatten_keys(".").items()}

    def _call(self, params, td):
        with params.to_module(self.actor):
            return self.actor(td).get(self.action_key)

    def members(self, observation: torch.Tensor) -> torch.Tensor:
        device, K = observation.device, self.num_members
        here = self.params.device or torch.device("cpu")
        batch = observation.shape[: observation.ndim - len(self.observation_shape)]
        x = observation.to(device=here, dtype=torch.float32).reshape(1, -1, *self.observation_shape)
        x = x.expand(K, *x.shape[1:])
        if self.standardized:
            x = (x - self.x_mean.unsqueeze(1)) / self.x_std.unsqueeze(1)
        params = self.params.data
        if self.layers is not None and switch._ENABLED:
            y = _stacked_mlp_forward(self.layers, params, x)
        else:
            td = TensorDict({self.observation_key: x}, batch_size=x.shape[:2])
            with set_interaction_type(InteractionType.DETERMINISTIC):
                y = torch.vmap(self._call, (0, 0), randomness="different")(params, td)
        if self.standardized:
            y = y * self.y_std.unsqueeze(1) + self.y_mean.unsqueeze(1)
        return y.reshape(K, *batch, *self.action_shape).to(device)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.members(observation).mean(0)


class _MemberMean(nn.Module):
    """``K`` fitted members called one by one (the reference path, and any base that is not a
    :class:`LossLearner`): ``forward`` answers their mean, :meth:`members` every member's action ``[K, *B, k]``."""

    def __init__(self, modules, observation_key: NestedKey, action_key: NestedKey) -> None:
        super().__init__()
        self.experts = nn.ModuleList(modules)
        self.observation_key, self.action_key = observation_key, action_key

    def member_state(self, k: int) -> dict | None:
        single = trained_actor_of(self.experts[k]) if 0 <= k < len(self.experts) else None
        return None if single is None else single.actor.state_dict()

    def members(self, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        flat = observation.reshape(-1, observation.shape[-1])
        outs = [
            torch.as_tensor(tensor_function(m, self.observation_key, self.action_key)(flat)).to(observation.device)
            for m in self.experts
        ]
        return torch.stack([o.reshape(*batch, -1).float() for o in outs])

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.members(observation).mean(0)


def _mse_members(layers, params, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``[K]`` each member's mean squared error on its rows ``x [K, b, d]``, ``y [K, b, k]`` (the plain-MLP fast
    form of ``BCLoss``'s mean squared error under ``vmap``)."""
    out = _stacked_mlp_forward(layers, params.get("actor_network_params"), x)
    return (out - y).pow(2).flatten(1).mean(1)


def train_stacked(
    losses: list,
    data: TensorDictBase,
    steps: list[int],
    batch_size: int,
    lr: float,
    weight_decay: float,
    seeds: list[int],
    weights: list,
    held_out: TensorDictBase | None = None,
    stopping: EarlyStopping | None = None,
    optimizer=None,
    fast_layers=None,
    keys=("observation", "action"),
) -> tuple[TensorDictBase, list[int]]:
    """K losses trained at once: their parameters stacked (``TensorDict.from_modules``), one optimiser, member k
    on minibatches of ``data[k]`` drawn from ``Generator(seeds[k])`` (or by ``weights[k]``), the loss the members'
    sum (each member's gradient, and so its Adam update, is what training it alone gives). Member k's weights are
    taken after ``steps[k]`` steps. With ``held_out [K, h]`` and ``stopping``: member k's held-out loss scored
    every ``stopping.every`` steps; returns the weights ``[K]`` and each member's step count (its best score's)."""
    K, m = data.shape[0], data.shape[1]
    params = TensorDict.from_modules(*losses, as_module=True)
    template = copy.deepcopy(losses[0])
    opt = make_optimizer(params.parameters(), lr, weight_decay, optimizer)

    def call(p, td):
        with p.to_module(template):
            return total_loss(template(td))

    def per_member(td):
        return torch.vmap(call, (0, 0), randomness="different")(params, td)

    if fast_layers is not None:  # plain tensors: a TensorDict's indexing costs more than the step's arithmetic
        obs, act = data.get(keys[0]), data.get(keys[1])
        held = None if held_out is None else (held_out.get(keys[0]), held_out.get(keys[1]))

    total = max(steps)
    batches = torch.stack(
        [minibatches(m, total, batch_size, torch.Generator().manual_seed(seeds[k]), weights[k]) for k in range(K)]
    ).to(data.device)
    rows = torch.arange(K, device=data.device)[:, None]
    taken: list = [None] * K
    best, best_step, bad = [math.inf] * K, [0] * K, [0] * K
    done = [False] * K
    for s in range(total):
        if fast_layers is not None:
            idx = batches[:, s]
            value = _mse_members(fast_layers, params, obs[rows, idx], act[rows, idx]).sum()
        else:
            value = per_member(data[rows, batches[:, s]]).sum()
        opt.zero_grad(set_to_none=True)
        value.backward()
        opt.step()
        for k in range(K):
            if held_out is None and s + 1 == steps[k]:
                taken[k] = params[k].detach().clone()
        if held_out is not None and (s + 1) % stopping.every == 0:
            with torch.no_grad():
                scores = _mse_members(fast_layers, params, *held) if fast_layers is not None else per_member(held_out)
                scores = scores.tolist()
            for k in range(K):
                if done[k]:
                    continue
                if scores[k] < best[k]:
                    best[k], best_step[k], bad[k] = scores[k], s + 1, 0
                else:
                    bad[k] += 1
                    done[k] = bad[k] >= stopping.patience and s + 1 >= stopping.min_steps
            if all(done):
                break
    if held_out is not None:
        return params.detach(), [max(b, 1) for b in best_step]
    return torch.stack(taken), list(steps)


class EnsembleLearner:
    """``members`` copies of a base learner, each fit on a bootstrap resample of the pairs; the fitted module
    answers the members' mean action, and :func:`member_actions` gives every member's (their variance is
    ThriftyDAgger's novelty: ``RobotGatedDAgger(novelty="ensemble")`` with this learner uses these members, one
    training for the policy and the gate).

    With a :class:`LossLearner` base (an :class:`MLPLearner`, or any TorchRL actor and loss), ``batched=True``
    (default) trains all members in one pass, the tensordict way: K fresh copies of the base's loss, their
    parameters stacked with ``TensorDict.from_modules``, the loss run under ``torch.vmap``, one optimiser. For a
    plain MLP actor with the mean squared error (the MLP preset) the fast path (``fast_paths``) runs the same
    forward as one batched matmul per layer. ``batched=False`` is the readable reference: a Python loop of
    ``members`` fits, member k a copy of the base with seed ``seed + k`` fit on its resample; they agree to float32
    rounding (``tests/test_ensemble_learner.py``). Any other base (a :class:`DecisionTreeLearner`, a
    ``fit(observations, actions)`` learner) needs ``batched=False``. With the base's early stopping each member's
    step count is chosen on its own held-out rows, as its fit alone would choose it.

    Args:
        base: the member learner (default ``MLPLearner()``).
        members: the ensemble's size (>= 2).
        bootstrap: resample the pairs with replacement for each member (a fit on n pairs draws them from the
            generator seeded ``seed + n``); False: every member sees all pairs (diversity from the seeds alone).
        batched: train the members in one pass (a LossLearner base) or one by one.
        seed: member k is initialised (and its minibatches drawn) with ``seed + k``; default the base's seed.

    Example:
        >>> import torch
        >>> ens = EnsembleLearner(MLPLearner(steps=20), members=3).fit(torch.randn(64, 4), torch.rand(64, 2))
        >>> ens.module(torch.zeros(5, 4)).shape, member_actions(ens, torch.zeros(5, 4)).shape
        (torch.Size([5, 2]), torch.Size([3, 5, 2]))
    """

    def __init__(
        self,
        base=None,
        members: int = 5,
        *,
        bootstrap: bool = True,
        batched: bool = True,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        base = MLPLearner() if base is None else base
        if isinstance(base, type) or not hasattr(base, "fit"):
            raise ValueError(f"base must be a learner with a fit method, got {base!r}")
        if isinstance(base, EnsembleLearner):
            raise ValueError("base must be a single learner, got an EnsembleLearner")
        if not (is_integer(members) and members >= 2):
            raise ValueError(f"members must be an int >= 2, got {members!r}")
        for name, v in (("bootstrap", bootstrap), ("batched", batched)):
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be a bool, got {v!r}")
        if batched and not isinstance(base, LossLearner):
            raise ValueError(
                f"batched=True trains the members in one pass and needs a LossLearner base (an MLPLearner, or "
                f"LossLearner(actor, loss)), got {type(base).__name__}: use batched=False for any other base "
                "(one fit per member)"
            )
        self.base, self.members, self.bootstrap, self.batched = base, int(members), bootstrap, batched
        self.seed = int(getattr(base, "seed", 0)) if seed is None else check_int("seed", seed)
        self.warm_start = bool(getattr(base, "warm_start", False))
        self.intervention_weight = getattr(base, "intervention_weight", None)
        self.observation_key, self.action_key = observation_key, action_key

    def check_keys(self, observation_key, action_key) -> None:
        check = getattr(self.base, "check_keys", None)
        if callable(check):
            check(observation_key, action_key)

    def _resamples(self, n: int) -> torch.Tensor:
        """``[K, n]`` the rows each member is fit on."""
        if not self.bootstrap:
            return torch.arange(n).expand(self.members, n)
        gen = torch.Generator().manual_seed(self.seed + n)
        return torch.randint(n, (self.members, n), generator=gen)

    def _keyed_base(self):
        """The base with the ensemble's keys (a copy where they differ; a LossLearner's own actor must match)."""
        base = self.base
        check = getattr(base, "check_keys", None)
        if callable(check):
            check(self.observation_key, self.action_key)
        if (
            getattr(base, "observation_key", self.observation_key) != self.observation_key
            or getattr(base, "action_key", self.action_key) != self.action_key
        ):
            base = copy.copy(base)
            base.observation_key, base.action_key = self.observation_key, self.action_key
        return base

    def _member(self, k: int):
        member = copy.deepcopy(self._keyed_base())
        for attr in ("seed", "random_state"):
            if hasattr(member, attr):
                setattr(member, attr, self.seed + k)
        return member

    def fit(self, data, actions=None, *, init=None, groups=None) -> TensorDictModule:
        """Fit the members on the loop's TensorDict, or on ``observations`` and ``actions`` (``init``,
        ``groups``: as :meth:`LossLearner.fit`'s, for a base that uses them)."""
        data = fit_data(data, actions, groups, self.observation_key, self.action_key)
        flat = getattr(self.base, "_flat", True) or not isinstance(self.base, LossLearner)
        data = check_data(data, self.observation_key, self.action_key, flat=flat)
        init = init if self.warm_start else None
        rows = self._resamples(data.shape[0])
        if self.batched:
            model = self._fit_batched(data, rows, init)
        else:  # the reference: one fit per member
            keys = self.observation_key, self.action_key
            model = _MemberMean([self._fit_member(k, data[rows[k]], init) for k in range(self.members)], *keys)
        model.eval().requires_grad_(False)
        return TensorDictModule(model, in_keys=[self.observation_key], out_keys=[self.action_key])

    def _fit_member(self, k: int, data: TensorDictBase, init):
        """Member k alone: a copy of the base seeded ``seed + k`` on its resample (from member k of ``init``)."""
        member = self._member(k)
        if isinstance(member, LossLearner):
            train, stats = member._prepared(data)
            loss, steps = member._train_one(train, self.seed + k, init, k, member._weight(train))
            return member._module(member._actor_of(loss), train, stats, steps)
        learner = as_learner(member, self.observation_key, self.action_key)
        return learner.fit(data, **({"init": init} if init is not None and self.warm_start else {}))

    def _fit_batched(self, data: TensorDictBase, rows: torch.Tensor, init) -> StackedExperts:
        """All members at once, each as :meth:`_fit_member` would fit it."""
        base, K, n = self._keyed_base(), self.members, data.shape[0]
        obs_key, act_key = self.observation_key, self.action_key
        seeds = [self.seed + k for k in range(K)]
        device_data = data.to(base.device or "cpu")
        resampled = device_data[rows.to(device_data.device)]  # [K, n]
        stats = None
        if base.standardize:
            x, y = resampled.get(obs_key), resampled.get(act_key)
            stats = {
                "x_mean": x.mean(1),
                "x_std": torch.stack([std_or_one(x[k]) for k in range(K)]),
                "y_mean": y.mean(1),
                "y_std": torch.stack([std_or_one(y[k]) for k in range(K)]),
            }
            resampled = resampled.clone(False)
            resampled.set(obs_key, (x - stats["x_mean"].unsqueeze(1)) / stats["x_std"].unsqueeze(1))
            resampled.set(act_key, (y - stats["y_mean"].unsqueeze(1)) / stats["y_std"].unsqueeze(1))
        train = resampled.select(*base._loss_keys(), strict=False)

        def weights_of(td_rows):
            return [base._weight(td_rows[k]) for k in range(K)]

        def fresh():
            losses = [base._new_loss(train[0], seeds[k]) for k in range(K)]
            for k, loss in enumerate(losses):
                base._start(loss, init, k)
            return losses

        fast = _mlp_layers(fresh()[0].actor_network) if switch._ENABLED else None
        fast = fast if fast is not None and self._plain_mse(base) else None
        steps, stop = [base.steps_for(n)] * K, base.early_stopping
        common = dict(batch_size=base.batch_size, lr=base.lr, weight_decay=base.weight_decay, seeds=seeds)
        common.update(optimizer=base.optimizer, fast_layers=fast, keys=(obs_key, act_key))
        if stop is not None:
            held = stop.held_out(n)
            if held is None:
                steps = [min(s, stop.min_steps) for s in steps]
            elif steps[0] > stop.min_steps:
                orders = torch.stack(
                    [torch.randperm(n, generator=torch.Generator().manual_seed(seeds[k] + n)) for k in range(K)]
                ).to(train.device)
                r = torch.arange(K, device=train.device)[:, None]
                rest, out = train[r, orders[:, held:]], train[r, orders[:, :held]]
                _, best = train_stacked(fresh(), rest, steps, weights=weights_of(rest), held_out=out,
                                        stopping=stop, **common)  # fmt: skip
                steps = [max(b, stop.min_steps) for b in best]
        params, _ = train_stacked(fresh(), train, steps, weights=weights_of(train), **common)
        template = copy.deepcopy(fresh()[0].actor_network)
        experts = StackedExperts(
            template,
            params.get("actor_network_params"),
            stats,
            obs_key,
            act_key,
            data.get(obs_key).shape[1:],
            data.get(act_key).shape[1:],
        )
        experts.trained_steps = list(steps)  # each member's (early stopping's choice), for a report
        return experts

    @staticmethod
    def _plain_mse(base) -> bool:
        """The base trains with ``BCLoss``'s mean squared error (the MLP preset): the fast form computes it."""
        return isinstance(base, MLPLearner)


def member_actions(module, observation: torch.Tensor) -> torch.Tensor:
    """Every member's action ``[K, *B, k]`` of a module an :class:`EnsembleLearner` fitted."""
    inner = getattr(module, "module", module)
    if not hasattr(inner, "members") or not callable(inner.members):
        raise ValueError(f"module must be one an EnsembleLearner fitted, got {type(inner).__name__}")
    return inner.members(observation)
