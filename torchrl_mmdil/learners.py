"""Train(D): supervised learners that turn (observation, action) pairs into an expert module."""

from __future__ import annotations

import copy
import math
from typing import Callable, Protocol

import numpy as np
import torch
from sklearn.tree import DecisionTreeRegressor
from tensordict import NestedKey
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import MLP

from ._accel.mlp_fit import fit_mlp, fit_stacked
from ._accel.trees import tree_predict
from ._checks import check_int, is_integer, is_real
from .modules import tensor_function

__all__ = [
    "DecisionTreeLearner",
    "EnsembleLearner",
    "Learner",
    "MLPLearner",
    "SklearnRegressorModule",
    "StackedMLP",
    "member_actions",
]


class Learner(Protocol):
    """Train(D): what a loop needs of a learner. ``fit`` turns ``[n, d]`` observations and ``[n, k]`` actions into
    an expert: a TensorDictModule reading the loop's ``observation_key`` and writing its ``action_key`` (or a
    callable ``observation -> action``). A learner with ``observation_key`` / ``action_key`` attributes is given
    the loop's keys (a copy). Two optional keywords, passed only to a learner that asks for them: ``init=`` the
    previous fit (a learner with ``warm_start = True``) and ``groups=`` each pair's partition, 0 for D_0 (a
    learner with an ``intervention_weight`` that is not None)."""

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> TensorDictModuleBase | Callable: ...


def _check_pairs(observations, actions) -> tuple[torch.Tensor, torch.Tensor]:
    obs, act = torch.as_tensor(observations, dtype=torch.float32), torch.as_tensor(actions, dtype=torch.float32)
    if obs.ndim != 2 or act.ndim != 2:
        raise ValueError(
            f"observations and actions must be [n, d] and [n, k], got {tuple(obs.shape)} and {tuple(act.shape)}"
        )
    if obs.shape[0] != act.shape[0]:
        raise ValueError(f"observations ({obs.shape[0]}) and actions ({act.shape[0]}) differ in length")
    if obs.shape[0] == 0:
        raise ValueError("observations is empty: Train(D) needs at least one pair")
    if not (torch.isfinite(obs).all() and torch.isfinite(act).all()):
        raise ValueError("observations or actions contain NaN or infinite values")
    return obs, act


class SklearnRegressorModule(nn.Module):
    """Wraps a fitted scikit-learn regressor as a batched ``[*B, d] -> [*B, k]`` torch module."""

    def __init__(self, estimator, action_dim: int) -> None:
        super().__init__()
        self.estimator = estimator
        self.action_dim = int(action_dim)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        if batch.numel() == 0:
            return observation.new_zeros(*batch, self.action_dim)
        x = observation.detach().reshape(-1, observation.shape[-1]).cpu().numpy().astype(np.float32, copy=False)
        y = tree_predict(self.estimator, x)  # the fast path for a fitted tree; None: the reference below
        if y is None:
            y = self.estimator.predict(x)
        y = np.asarray(y, dtype=np.float32).reshape(-1, self.action_dim)
        return torch.from_numpy(y).to(observation.device).reshape(*batch, self.action_dim)


class DecisionTreeLearner:
    """The paper's learner: a mean-squared-error ``DecisionTreeRegressor`` (multi-output).

    Example:
        >>> import torch
        >>> expert = DecisionTreeLearner(max_depth=3).fit(torch.randn(50, 4), torch.rand(50, 2))
        >>> expert.module(torch.zeros(7, 4)).shape
        torch.Size([7, 2])
    """

    def __init__(
        self,
        max_depth: int | None = None,
        min_samples_leaf: int = 1,
        random_state: int = 0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        check_int("max_depth", max_depth, 1, allow_none=True)  # 2.5 was truncated to 2
        if int(min_samples_leaf) < 1:
            raise ValueError(f"min_samples_leaf must be >= 1, got {min_samples_leaf!r}")
        self.max_depth = None if max_depth is None else int(max_depth)
        self.min_samples_leaf = int(min_samples_leaf)
        self.random_state = random_state
        self.observation_key, self.action_key = observation_key, action_key

    def fit(self, observations: torch.Tensor, actions: torch.Tensor) -> TensorDictModule:
        obs, act = _check_pairs(observations, actions)
        tree = DecisionTreeRegressor(
            max_depth=self.max_depth, min_samples_leaf=self.min_samples_leaf, random_state=self.random_state
        )
        tree.fit(obs.numpy(), act.numpy())
        return TensorDictModule(
            SklearnRegressorModule(tree, act.shape[1]), in_keys=[self.observation_key], out_keys=[self.action_key]
        )


class _Standardised(nn.Module):
    """One trained MLP behind its inputs' and targets' standardisation. It answers on the device it is called on:
    the observation is moved to the weights' device and the action comes back on the observation's."""

    def __init__(self, net: nn.Module, x_mean, x_std, y_mean, y_std) -> None:
        super().__init__()
        self.net = net
        for name, v in (("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean), ("y_std", y_std)):
            self.register_buffer(name, v)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        device = observation.device
        # float64 observations (Meta-World) meet float32 weights; a CPU collector meets CUDA weights
        observation = observation.to(device=self.x_mean.device, dtype=self.x_mean.dtype)
        return (self.net((observation - self.x_mean) / self.x_std) * self.y_std + self.y_mean).to(device)


ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU, "silu": nn.SiLU}


def check_device(device) -> torch.device:
    """``device`` as a ``torch.device`` that is there, or a ``ValueError`` naming ``device``."""
    if device is None:
        return torch.device("cpu")
    try:
        d = torch.device(device)
    except (RuntimeError, TypeError) as e:
        raise ValueError(f"device must be a torch device such as 'cpu' or 'cuda:0', got {device!r}") from e
    if d.type == "cuda":
        n = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (d.index or 0) >= n:
            raise ValueError(f"device={device!r}: this machine has {n} CUDA device(s); use device='cpu'")
    elif d.type == "mps":
        if not torch.backends.mps.is_available():
            raise ValueError(f"device={device!r}: MPS is not available here; use device='cpu'")
    elif d.type != "cpu":
        raise ValueError(f"device must be 'cpu', 'cuda[:i]' or 'mps', got {device!r}")
    return d


def _std(x: torch.Tensor) -> torch.Tensor:
    """Per-feature std over dim -2 (1 where a feature does not vary, or for a single row)."""
    if x.shape[-2] < 2:
        return torch.ones_like(x[..., 0, :])
    s = x.std(-2)
    return torch.where(s > 1e-8, s, torch.ones_like(s))


class StackedMLP(nn.Module):
    """``K`` MLPs of one architecture with their weights stacked: ``[K, N, d] -> [K, N, k]``, one batched
    matmul (``torch.baddbmm``) per layer for all members. ``weights[j]`` is ``[K, in, out]`` (an ``nn.Linear``'s
    weight transposed), ``biases[j]`` ``[K, 1, out]``; the activation runs between layers, not after the last."""

    def __init__(self, weights, biases, activation: type[nn.Module] = nn.Tanh) -> None:
        super().__init__()
        self.weights = nn.ParameterList([nn.Parameter(w) for w in weights])
        self.biases = nn.ParameterList([nn.Parameter(b) for b in biases])
        self.activation = activation()

    @property
    def members(self) -> int:
        return self.weights[0].shape[0]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for j, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if j < last:
                x = self.activation(x)
        return x


class _StandardisedStack(nn.Module):
    """``K`` trained MLPs (a :class:`StackedMLP`), each behind its own data's standardisation. ``forward``
    answers the members' mean action; :meth:`members` every member's, ``[K, *B, k]``."""

    def __init__(self, net: StackedMLP, x_mean, x_std, y_mean, y_std) -> None:
        super().__init__()
        self.net = net
        for name, v in (("x_mean", x_mean), ("x_std", x_std), ("y_mean", y_mean), ("y_std", y_std)):
            self.register_buffer(name, v)  # [K, 1, d] / [K, 1, k]

    def members(self, observation: torch.Tensor) -> torch.Tensor:
        batch, device = observation.shape[:-1], observation.device
        x = observation.to(device=self.x_mean.device, dtype=self.x_mean.dtype).reshape(1, -1, observation.shape[-1])
        y = self.net(((x - self.x_mean) / self.x_std).expand(self.net.members, -1, -1)) * self.y_std + self.y_mean
        return y.reshape(self.net.members, *batch, y.shape[-1]).to(device)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.members(observation).mean(0)


def _minibatches(
    n: int, steps: int, batch_size: int, generator: torch.Generator, weight: torch.Tensor | None = None
) -> torch.Tensor:
    """``[steps, b]`` row indices, ``b = min(batch_size, n)``: consecutive chunks of a stream of random
    permutations of ``range(n)`` (epoch after epoch, so every row is seen equally often); with ``weight``
    ``[n]``, rows drawn with replacement with probability proportional to it."""
    b = min(batch_size, n)
    if weight is not None:
        return torch.multinomial(weight.double(), steps * b, replacement=True, generator=generator).view(steps, b)
    perms = -(-steps * b // n)  # ceil
    order = torch.cat([torch.randperm(n, generator=generator) for _ in range(perms)])
    return order[: steps * b].view(steps, b)


def _train_stacked(
    net: StackedMLP, xs: torch.Tensor, ys: torch.Tensor, batches: torch.Tensor, lr: float, weight_decay: float
) -> None:
    """Adam on every member at once: member k sees rows ``batches[k, s]`` of ``xs[k], ys[k]`` at step s and its
    own mean squared error; the loss is the members' sum, so each member's gradient (and, Adam being
    element-wise, its update) is exactly what training it alone would give. (The fast path,
    ``_accel.mlp_fit.fit_stacked``, gives the same weights bit for bit.)"""
    if fit_stacked(net, xs, ys, batches, lr, weight_decay):
        return
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    rows = torch.arange(xs.shape[0], device=xs.device)[:, None]
    for s in range(batches.shape[1]):
        idx = batches[:, s]
        loss = (net(xs[rows, idx]) - ys[rows, idx]).pow(2).mean(dim=(1, 2)).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


def _train(net: nn.Module, xs: torch.Tensor, ys: torch.Tensor, batches, lr: float, weight_decay: float) -> None:
    """Adam on the mean squared error, one step on rows ``idx`` of ``xs, ys`` per ``idx`` in ``batches``: the
    readable reference (the fast path, ``_accel.mlp_fit.fit_mlp``, gives the same weights bit for bit)."""
    if fit_mlp(net, xs, ys, batches, lr, weight_decay):
        return
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    for idx in batches:
        loss = nn.functional.mse_loss(net(xs[idx]), ys[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()


def intervention_weights(groups: torch.Tensor, weight) -> torch.Tensor | None:
    """Each row's sampling weight from its group (0: the demonstration D_0; >= 1: an iteration's labels, the
    oracle's corrections): ``"balanced"`` gives D_0 and the corrections half the draws each (IWR's balance,
    Mandlekar et al. 2020); a number w gives each correction w times a demonstration row's weight. None where
    there are no corrections or no demonstration rows (uniform)."""
    corr = groups > 0
    nc = int(corr.sum())
    if nc == 0 or nc == groups.numel():
        return None
    if weight == "balanced":
        return torch.where(corr, 0.5 / nc, 0.5 / (groups.numel() - nc)).double()
    return torch.where(corr, float(weight), 1.0).double()


def _check_intervention_weight(value):
    if value is None or value == "balanced" or (is_real(value) and math.isfinite(value) and value > 0):
        return value if value is None or value == "balanced" else float(value)
    raise ValueError(f"intervention_weight must be None, 'balanced' or a finite number > 0, got {value!r}")


def _check_groups(groups, n: int) -> torch.Tensor:
    g = torch.as_tensor(groups)
    if g.shape != (n,) or g.is_floating_point() or (g < 0).any():
        raise ValueError(f"groups must be [n] non-negative integers (n = {n}), got shape {tuple(g.shape)}")
    return g.long()


def _linear_layers(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


def _net_state(net: nn.Module) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """One MLP's weights as a stack of one: ``[1, in, out]`` (each ``nn.Linear``'s weight transposed) and
    ``[1, 1, out]`` biases."""
    layers = _linear_layers(net)
    return [m.weight.detach().T[None] for m in layers], [m.bias.detach()[None, None] for m in layers]


def _cat_states(states) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Stacks of weights joined along the member dimension."""
    return [torch.cat(ws) for ws in zip(*(st[0] for st in states))], [
        torch.cat(bs) for bs in zip(*(st[1] for st in states))
    ]


def _stacked_state(module) -> tuple[list[torch.Tensor], list[torch.Tensor]] | None:
    """The ``[K, in, out]`` weights and ``[K, 1, out]`` biases of a module this file's MLP learners made (a
    warm start's initial point), or None for any other module."""
    inner = getattr(module, "module", module)
    if isinstance(inner, _StandardisedStack):
        return [w.detach() for w in inner.net.weights], [b.detach() for b in inner.net.biases]
    if isinstance(inner, _Standardised):
        return _net_state(inner.net)
    if isinstance(inner, _MemberMean):  # the reference path's ensemble: its members' states, stacked
        states = [_stacked_state(m) for m in inner.experts]
        if any(st is None for st in states) or len({tuple(w.shape for w in st[0]) for st in states}) != 1:
            return None
        return _cat_states(states)
    return None


def _member_state(module, k: int):
    """Member k's weights (``[1, ...]``) of a module these learners made, or None (no module, or too few members)."""
    state = None if module is None else _stacked_state(module)
    if state is None or state[0][0].shape[0] <= k:
        return None
    return [w[k : k + 1] for w in state[0]], [b[k : k + 1] for b in state[1]]


#: MLPLearner's gradient steps per fit unless told otherwise (chosen by benchmarks/results/learner_defaults)
DEFAULT_STEPS = 2000


class MLPLearner:
    """An MLP (``torchrl.modules.MLP``) fitted with MSE and Adam on standardised inputs and targets.

    By default it is trained for a fixed number of gradient ``steps`` whatever the number of pairs (minibatches
    of ``batch_size`` drawn epoch after epoch from random permutations), so a fit on the few labels an
    interactive method collects is trained as far as one on many. ``epochs=`` instead trains that many passes
    over the data (the number of steps then grows with the data). It is kept because it is measured to be the
    better setting somewhere: 200 epochs beat the step budget by more than a standard deviation in 13 of the 91
    cells of ``benchmarks/results/label_efficiency/comparison.md`` (every MLP method on mountain car; DAgger,
    MMD-IL and the k-NN gate on the wheelchair with a pedestrian), and the committed ablation results were made
    with it.

    Args:
        num_cells: the hidden layers' widths.
        steps: gradient steps per fit (default ``DEFAULT_STEPS``, 2,000, when ``epochs`` is not given).
        epochs: passes over the data instead of ``steps``.
        lr, weight_decay: Adam's.
        batch_size: the minibatch size (the whole data when it has fewer pairs).
        activation: ``"tanh"``, ``"relu"``, ``"elu"``, ``"gelu"`` or ``"silu"``.
        warm_start: a loop that refits one learner on growing data passes the previous fit as ``init``: the
            next fit starts from its weights instead of a fresh initialisation (steps mode only).
        intervention_weight: a loop passes each pair's ``groups`` (0: the demonstration D_0, i >= 1: iteration
            i's labels, e.g. the oracle's take-overs) and minibatch rows are drawn with replacement by weight:
            ``"balanced"`` half from D_0 and half from the later labels on average (IWR's balance); a number w: a
            later label is w times as likely as a demonstration pair. None (default): epoch after epoch.
        device: where the MLP is trained and kept (``"cpu"``, ``"cuda"``, ...); the fitted module moves each
            observation to it and answers on the observation's device.
        seed: the initial weights and the minibatch order.

    Example:
        >>> import torch
        >>> expert = MLPLearner(steps=20).fit(torch.randn(64, 4), torch.rand(64, 2))
        >>> expert.module(torch.zeros(3, 4)).shape
        torch.Size([3, 2])
    """

    def __init__(
        self,
        num_cells: tuple[int, ...] = (64, 64),
        epochs: int | None = None,
        lr: float = 1e-3,
        batch_size: int = 256,
        weight_decay: float = 0.0,
        seed: int = 0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        *,
        steps: int | None = None,
        activation: str = "tanh",
        warm_start: bool = False,
        intervention_weight: str | float | None = None,
        device=None,
    ) -> None:
        if steps is not None and epochs is not None:
            raise ValueError(
                f"give steps (gradient steps per fit) or epochs (passes over the data), not both: got steps={steps!r}, "
                f"epochs={epochs!r}"
            )
        if steps is None and epochs is None:
            steps = DEFAULT_STEPS
        self.steps = check_int("steps", steps, 1, allow_none=True)
        self.epochs = check_int("epochs", epochs, 1, allow_none=True)
        self.batch_size = check_int("batch_size", batch_size, 1)
        if not (is_real(lr) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"lr must be a finite number > 0, got {lr!r}")
        if not (is_real(weight_decay) and math.isfinite(weight_decay) and weight_decay >= 0):
            raise ValueError(f"weight_decay must be a finite number >= 0, got {weight_decay!r}")
        cells = (
            (num_cells,)
            if isinstance(num_cells, (str, bytes)) or not hasattr(num_cells, "__iter__")
            else tuple(num_cells)
        )
        if not all(is_integer(c) and c >= 1 for c in cells):
            raise ValueError(f"num_cells must be a sequence of ints >= 1, got {num_cells!r}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        if not isinstance(warm_start, bool):
            raise ValueError(f"warm_start must be a bool, got {warm_start!r}")
        if warm_start and self.steps is None:
            raise ValueError("warm_start=True needs steps= (a warm start with epochs= is not supported)")
        self.intervention_weight = _check_intervention_weight(intervention_weight)
        if self.intervention_weight is not None and self.steps is None:
            raise ValueError("intervention_weight needs steps= (minibatches drawn by weight), not epochs=")
        self.num_cells, self.lr, self.weight_decay = tuple(int(c) for c in cells), float(lr), float(weight_decay)
        self.seed = check_int("seed", seed)
        self.activation, self.warm_start = activation, warm_start
        self.device = None if device is None else str(check_device(device))
        self.observation_key, self.action_key = observation_key, action_key

    def _net(self, in_features: int, out_features: int, seed: int) -> nn.Module:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            return MLP(
                in_features=in_features,
                out_features=out_features,
                num_cells=list(self.num_cells),
                activation_class=ACTIVATIONS[self.activation],
            )

    def _module(self, model: nn.Module) -> TensorDictModule:
        model.eval().requires_grad_(False)
        return TensorDictModule(model, in_keys=[self.observation_key], out_keys=[self.action_key])

    def fit(self, observations: torch.Tensor, actions: torch.Tensor, *, init=None, groups=None) -> TensorDictModule:
        """Train on ``[n, d]`` observations and ``[n, k]`` actions; ``init`` (``warm_start=True``): a module a
        previous fit returned, whose weights the training starts from (ignored when its shapes differ);
        ``groups`` (``intervention_weight``): ``[n]`` each pair's partition, 0 for D_0."""
        obs, act = _check_pairs(observations, actions)
        weight = None
        if groups is not None and self.intervention_weight is not None:
            weight = intervention_weights(_check_groups(groups, obs.shape[0]), self.intervention_weight)
        if self.epochs is not None:
            return self._fit_epochs(obs, act)
        return self._fit_steps(obs, act, _member_state(init, 0) if self.warm_start else None, weight, self.seed)

    def _fit_steps(self, obs, act, start, weight, seed: int) -> TensorDictModule:
        """``steps`` Adam steps on an ordinary torchrl MLP, from ``start`` (``[1, in, out]`` weights and
        ``[1, 1, out]`` biases of a previous fit) or a fresh initialisation seeded ``seed``: the readable path,
        and the reference the batched ensemble is tested against."""
        device = check_device(self.device)
        obs, act = obs.to(device), act.to(device)
        net = self._net(obs.shape[1], act.shape[1], seed)
        if start is not None and _same_shapes(start, net) and start[0][0].shape[0] == 1:
            with torch.no_grad():
                for m, w, b in zip(_linear_layers(net), *start):
                    m.weight.copy_(w[0].T)
                    m.bias.copy_(b[0, 0])
        net.to(device)
        model = _Standardised(net, obs.mean(0), _std(obs), act.mean(0), _std(act))
        xs, ys = (obs - model.x_mean) / model.x_std, (act - model.y_mean) / model.y_std
        batches = _minibatches(obs.shape[0], self.steps, self.batch_size, torch.Generator().manual_seed(seed), weight)
        _train(net, xs, ys, batches.to(device), self.lr, self.weight_decay)
        return self._module(model)

    def _fit_epochs(self, obs: torch.Tensor, act: torch.Tensor) -> TensorDictModule:
        """``epochs`` passes over the data in minibatches."""
        device = check_device(self.device)
        obs, act = obs.to(device), act.to(device)
        g = torch.Generator().manual_seed(self.seed)
        net = self._net(obs.shape[1], act.shape[1], self.seed).to(device)
        model = _Standardised(net, obs.mean(0), _std(obs), act.mean(0), _std(act))
        xs, ys = (obs - model.x_mean) / model.x_std, (act - model.y_mean) / model.y_std
        n = obs.shape[0]
        perms = [torch.randperm(n, generator=g).to(device) for _ in range(self.epochs)]
        batches = [perm[s : s + self.batch_size] for perm in perms for s in range(0, n, self.batch_size)]
        _train(net, xs, ys, batches, self.lr, self.weight_decay)
        return self._module(model)


def _same_shapes(state, net: nn.Module) -> bool:
    weights, _ = state
    layers = _linear_layers(net)
    return len(weights) == len(layers) and all(
        tuple(w.shape[1:]) == tuple(m.weight.T.shape) for w, m in zip(weights, layers)
    )


class _MemberMean(nn.Module):
    """``K`` fitted members called one by one (the reference path, and any non-MLP base): ``forward`` answers
    their mean, :meth:`members` every member's action ``[K, *B, k]``."""

    def __init__(self, modules, observation_key: NestedKey, action_key: NestedKey) -> None:
        super().__init__()
        self.experts = nn.ModuleList(modules)
        self.observation_key, self.action_key = observation_key, action_key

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


class EnsembleLearner:
    """``members`` copies of a base learner, each fit on a bootstrap resample of the pairs; the fitted module
    answers the members' mean action, and :func:`member_actions` gives every member's (their variance is
    ThriftyDAgger's novelty: ``RobotGatedDAgger(novelty="ensemble")`` with this learner uses these members, one
    training for the policy and the gate).

    With an :class:`MLPLearner` base in steps mode, ``batched=True`` (default) trains all members in one pass:
    their weights stacked, one batched matmul per layer, one Adam (:class:`StackedMLP`). ``batched=False`` is
    the readable reference: a Python loop of ``members`` fits, member k a copy of the base with seed
    ``seed + k`` fit on its resample (an ordinary torchrl MLP and Adam, ``MLPLearner``'s own training); the two
    agree to float32 rounding (``tests/test_ensemble_learner.py``).
    Any other base (a :class:`DecisionTreeLearner`, a scikit-learn wrapper) needs ``batched=False``.

    Args:
        base: the member learner (default ``MLPLearner()``).
        members: the ensemble's size (>= 2).
        bootstrap: resample the pairs with replacement for each member (a fit on n pairs draws them from the
            generator seeded ``seed + n``); False: every member sees all pairs (diversity from the seeds alone).
        batched: train the members in one pass (MLP base) or one by one.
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
            raise ValueError(f"base must be a learner with fit(observations, actions), got {base!r}")
        if isinstance(base, EnsembleLearner):
            raise ValueError("base must be a single learner, got an EnsembleLearner")
        if not (is_integer(members) and members >= 2):
            raise ValueError(f"members must be an int >= 2, got {members!r}")
        for name, v in (("bootstrap", bootstrap), ("batched", batched)):
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be a bool, got {v!r}")
        if batched and not (isinstance(base, MLPLearner) and base.steps is not None):
            raise ValueError(
                f"batched=True trains the members in one pass and needs an MLPLearner base with steps= (got "
                f"{type(base).__name__}{'' if not isinstance(base, MLPLearner) else ' with epochs='}): use "
                "EnsembleLearner(MLPLearner(steps=...)), or batched=False for any other base (one fit per member)"
            )
        self.base, self.members, self.bootstrap, self.batched = base, int(members), bootstrap, batched
        self.seed = int(getattr(base, "seed", 0)) if seed is None else check_int("seed", seed)
        self.warm_start = bool(getattr(base, "warm_start", False))
        self.intervention_weight = getattr(base, "intervention_weight", None)
        self.observation_key, self.action_key = observation_key, action_key

    def _resamples(self, n: int) -> torch.Tensor:
        """``[K, n]`` the rows each member is fit on."""
        if not self.bootstrap:
            return torch.arange(n).expand(self.members, n)
        gen = torch.Generator().manual_seed(self.seed + n)
        return torch.randint(n, (self.members, n), generator=gen)

    def _member(self, k: int):
        member = copy.deepcopy(self.base)
        for attr in ("seed", "random_state"):
            if hasattr(member, attr):
                setattr(member, attr, self.seed + k)
        return member

    def fit(self, observations: torch.Tensor, actions: torch.Tensor, *, init=None, groups=None) -> TensorDictModule:
        """Fit the members (``init``, ``groups``: as :meth:`MLPLearner.fit`'s, for a base that uses them)."""
        obs, act = _check_pairs(observations, actions)
        rows = self._resamples(obs.shape[0])
        if groups is not None:
            groups = _check_groups(groups, obs.shape[0]) if self.intervention_weight is not None else None
        if not self.batched:  # the reference: one fit per member
            key = getattr(self.base, "observation_key", "observation"), getattr(self.base, "action_key", "action")
            model = _MemberMean(
                [self._fit_member(k, obs, act, rows[k], init, groups) for k in range(self.members)], *key
            )
        else:
            model = self._fit_batched(obs, act, rows, init, groups)
        model.eval().requires_grad_(False)
        return TensorDictModule(model, in_keys=[self.observation_key], out_keys=[self.action_key])

    def _fit_member(self, k: int, obs, act, rows, init, groups):
        """Member k alone: a copy of the base seeded ``seed + k`` on its resample (from member k of ``init``)."""
        member = self._member(k)
        if isinstance(member, MLPLearner) and member.steps is not None:
            weight = None if groups is None else intervention_weights(groups[rows], member.intervention_weight)
            start = _member_state(init, k) if self.warm_start else None
            return member._fit_steps(obs[rows], act[rows], start, weight, self.seed + k)
        return member.fit(obs[rows], act[rows], **({} if groups is None else {"groups": groups[rows]}))

    def _fit_batched(self, obs, act, rows, init, groups) -> _StandardisedStack:
        """All members at once (:class:`StackedMLP`), each as :meth:`_fit_member` would fit it."""
        base, K = self.base, self.members
        device = check_device(base.device)
        nets = [base._net(obs.shape[1], act.shape[1], self.seed + k) for k in range(K)]
        start = _stacked_state(init) if self.warm_start and init is not None else None
        if start is not None and _same_shapes(start, nets[0]) and start[0][0].shape[0] == K:
            weights, biases = start
        else:
            weights, biases = _cat_states([_net_state(n) for n in nets])
        net = StackedMLP(
            [w.clone().to(device) for w in weights],
            [b.clone().to(device) for b in biases],
            ACTIVATIONS[base.activation],
        )
        x, y = obs.to(device)[rows.to(device)], act.to(device)[rows.to(device)]  # [K, n, d], [K, n, k]
        x_mean, x_std = x.mean(1, keepdim=True), _std(x)[:, None]
        y_mean, y_std = y.mean(1, keepdim=True), _std(y)[:, None]
        weights = [
            None if groups is None else intervention_weights(groups[rows[k]], base.intervention_weight)
            for k in range(K)
        ]
        batches = torch.stack(
            [
                _minibatches(
                    obs.shape[0], base.steps, base.batch_size, torch.Generator().manual_seed(self.seed + k), weights[k]
                )
                for k in range(K)
            ]
        ).to(device)
        _train_stacked(net, (x - x_mean) / x_std, (y - y_mean) / y_std, batches, base.lr, base.weight_decay)
        return _StandardisedStack(net, x_mean, x_std, y_mean, y_std)


def member_actions(module, observation: torch.Tensor) -> torch.Tensor:
    """Every member's action ``[K, *B, k]`` of a module an :class:`EnsembleLearner` fitted."""
    inner = getattr(module, "module", module)
    if not hasattr(inner, "members") or not callable(inner.members):
        raise ValueError(f"module must be one an EnsembleLearner fitted, got {type(inner).__name__}")
    return inner.members(observation)
