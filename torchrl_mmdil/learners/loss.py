"""``LossLearner``: Train(D) with any TorchRL actor and any TorchRL loss module, torch's own optimiser, a step
budget or held-out early stopping."""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase, unravel_key
from tensordict.nn import InteractionType, TensorDictModule, TensorDictModuleBase, set_interaction_type
from torch import nn
from torchrl.objectives import BCLoss, LossModule

from .._checks import check_int, is_real
from ..keys import ITERATION
from ..modules import identity
from .data import check_data, check_device, check_intervention_weight, fit_data, intervention_weights, minibatches

__all__ = ["DEFAULT_STEPS", "EarlyStopping", "LossLearner", "TrainedActor", "total_loss"]

#: gradient steps per fit unless told otherwise (the ceiling when a learner stops early)
DEFAULT_STEPS = 2000


@dataclass(frozen=True)
class EarlyStopping:
    """Choose the number of gradient steps on held-out labels, then train on all of them.

    A fit holds out ``holdout`` of the pairs (at least ``min_holdout`` rows, else the fit trains ``min_steps``
    steps on all pairs), trains on the rest for at most the learner's ``steps`` (the ceiling), scores the held-out
    loss every ``every`` steps and stops after ``patience`` scores without a new best. The final fit starts again
    from the same initial weights on every pair, for the best score's step count but never fewer than
    ``min_steps`` (the floor): labels are the expensive thing, none is kept out of the expert.
    """

    holdout: float = 0.2
    every: int = 50
    patience: int = 5
    min_steps: int = 200
    min_holdout: int = 8

    def __post_init__(self) -> None:
        if not (is_real(self.holdout) and 0 < self.holdout < 1):
            raise ValueError(f"holdout must be a fraction in (0, 1), got {self.holdout!r}")
        for name in ("every", "patience", "min_steps", "min_holdout"):
            check_int(name, getattr(self, name), 1)

    def held_out(self, n: int) -> int | None:
        """How many of ``n`` pairs a fit holds out, or None where that would be more than half of them (the
        fit then trains ``min_steps`` on all pairs)."""
        held = max(self.min_holdout, round(self.holdout * n))
        return None if held > n // 2 else held


def total_loss(losses: TensorDictBase) -> torch.Tensor:
    """The sum of a TorchRL loss module's ``loss_*`` entries (what its sota recipes minimise)."""
    terms = [v for k, v in losses.items() if isinstance(k, str) and k.startswith("loss")]
    if not terms:
        raise ValueError(f"the loss module returned no 'loss_*' entry (it returned {list(losses.keys())})")
    return sum(t.sum() if t.ndim else t for t in terms)


class TrainedActor(nn.Module):
    """A trained actor as an expert: ``observation [*B, *obs] -> action [*B, *act]``, behind the standardisation
    it was trained with (``stats``: the observations' and actions' mean and std, or None). It answers on the
    caller's device (the observation moves to the actor's) and deterministically (a stochastic actor's mode)."""

    def __init__(
        self,
        actor: TensorDictModuleBase,
        observation_key: NestedKey,
        action_key: NestedKey,
        observation_shape,
        action_shape,
        stats: dict | None = None,
    ) -> None:
        super().__init__()
        self.actor = actor
        self.observation_key, self.action_key = observation_key, action_key
        self.observation_shape, self.action_shape = tuple(observation_shape), tuple(action_shape)
        self.standardized = stats is not None
        for name in ("x_mean", "x_std", "y_mean", "y_std"):
            self.register_buffer(name, None if stats is None else stats[name])

    def _device(self) -> torch.device:
        for t in (*self.actor.parameters(), *self.actor.buffers()):
            return t.device
        return torch.device("cpu")

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        device, here = observation.device, self._device()
        batch = observation.shape[: observation.ndim - len(self.observation_shape)]
        x = observation.to(device=here, dtype=torch.float32).reshape(-1, *self.observation_shape)
        if self.standardized:
            x = (x - self.x_mean) / self.x_std
        with set_interaction_type(InteractionType.DETERMINISTIC):
            y = self.actor(TensorDict({self.observation_key: x}, batch_size=x.shape[:1])).get(self.action_key)
        if self.standardized:
            y = y * self.y_std + self.y_mean
        return y.reshape(*batch, *self.action_shape).to(device)


def std_or_one(x: torch.Tensor) -> torch.Tensor:
    """Per-element std over dim 0 (1 where an element does not vary, or for a single row)."""
    if x.shape[0] < 2:
        return torch.ones_like(x[0])
    s = x.std(0)
    return torch.where(s > 1e-8, s, torch.ones_like(s))


def standardization(data: TensorDictBase, observation_key: NestedKey, action_key: NestedKey) -> dict:
    obs, act = data.get(observation_key), data.get(action_key)
    return {"x_mean": obs.mean(0), "x_std": std_or_one(obs), "y_mean": act.mean(0), "y_std": std_or_one(act)}


def _standardized(data: TensorDictBase, stats: dict, observation_key, action_key) -> TensorDictBase:
    out = data.clone(False)
    out.set(observation_key, (data.get(observation_key) - stats["x_mean"]) / stats["x_std"])
    out.set(action_key, (data.get(action_key) - stats["y_mean"]) / stats["y_std"])
    return out


def make_optimizer(params, lr: float, weight_decay: float, factory=None) -> torch.optim.Optimizer:
    """``factory(params)``, or torch's Adam, fused where every parameter allows it (CPU or CUDA floats: one kernel
    for all tensors, the fastest form at a small fit's sizes, ``python benchmarks/learner_fit.py``)."""
    params = list(params)
    if factory is not None:
        return factory(params)
    fused = bool(params) and all(p.is_floating_point() and p.device.type in ("cpu", "cuda") for p in params)
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True if fused else None)


def train_steps(
    loss: LossModule,
    data: TensorDictBase,
    steps: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    seed: int,
    weight: torch.Tensor | None = None,
    held_out: TensorDictBase | None = None,
    stopping: EarlyStopping | None = None,
    optimizer=None,
) -> int:
    """``steps`` optimiser steps of ``loss`` on minibatches of ``data`` (drawn from ``Generator(seed)``; with
    ``weight``, by weight); with ``held_out`` and ``stopping``: scored every ``stopping.every`` steps, stopped
    after ``stopping.patience`` scores without a new best. Returns the step count of the best score (``steps``
    without a held-out set)."""
    opt = make_optimizer(loss.parameters(), lr, weight_decay, optimizer)
    batches = minibatches(data.shape[0], steps, batch_size, torch.Generator().manual_seed(seed), weight)
    batches = batches.to(data.device)
    best, best_step, bad = math.inf, 0, 0
    for s in range(steps):
        value = total_loss(loss(data[batches[s]]))
        opt.zero_grad(set_to_none=True)
        value.backward()
        opt.step()
        if held_out is not None and (s + 1) % stopping.every == 0:
            with torch.no_grad():
                score = float(total_loss(loss(held_out)))
            if score < best:
                best, best_step, bad = score, s + 1, 0
            else:
                bad += 1
                if bad >= stopping.patience and s + 1 >= stopping.min_steps:
                    break
    return steps if held_out is None else max(best_step, 1)


def _reset_parameters(module: nn.Module, seed: int) -> None:
    """A fresh initialisation under ``torch.manual_seed(seed)``: tensordict's ``reset_parameters_recursive()``
    (every submodule's ``reset_parameters()``, once each, in module order)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        module.reset_parameters_recursive()


def _load_matching(module: nn.Module, state: dict) -> bool:
    """``module.load_state_dict(state)`` where every key and shape agree; False (nothing loaded) otherwise."""
    own = module.state_dict()
    if set(own) != set(state) or any(own[k].shape != state[k].shape for k in own):
        return False
    module.load_state_dict(state)
    return True


def trained_actor_of(module) -> TrainedActor | None:
    inner = getattr(module, "module", module)
    return inner if isinstance(inner, TrainedActor) else None


class LossLearner:
    """Train(D) for any TorchRL actor with any TorchRL loss module: each fit trains a fresh copy of
    ``loss`` (and so of its ``actor_network``) on the labelled pairs and returns the trained actor as the expert.

    ``actor`` reads the loop's ``observation_key`` and writes its ``action_key``; ``loss`` is a
    ``torchrl.objectives.LossModule`` built on it (default ``BCLoss(actor)``: mean squared error for a
    deterministic actor, the negative log-likelihood for a ``ProbabilisticActor``), and the sum of its ``loss_*``
    entries is minimised with torch's Adam (fused) or ``optimizer(params)``.

    Args:
        actor: a TensorDictModule (``Actor``, ``ProbabilisticActor``, a LeRobot policy wrapper, ...).
        loss: a LossModule whose ``actor_network`` is ``actor`` (default ``BCLoss(actor)``).
        steps: gradient steps per fit (default 2,000 when ``epochs`` is not given), whatever the number of pairs;
            the ceiling with ``early_stopping``.
        epochs: passes over the data instead (the steps then grow with the data).
        early_stopping: an :class:`EarlyStopping` (held-out labels choose the step count) or None.
        lr, weight_decay: Adam's (ignored with ``optimizer``).
        batch_size: the minibatch size (the whole data when it has fewer pairs).
        optimizer: ``params -> torch.optim.Optimizer`` (e.g. ``functools.partial(torch.optim.AdamW, lr=3e-4)``).
        standardize: train on standardised observations and actions (the expert undoes it); for an actor that
            has no normalisation of its own.
        reinitialize: each fit starts from a fresh initialisation (every submodule's ``reset_parameters()`` under
            ``seed``); False: from the actor's weights as given (fine-tuning a pretrained policy).
        warm_start: a loop that refits on growing data passes the previous fit as ``init``; the next fit starts
            from its weights (where their shapes agree).
        intervention_weight: minibatch rows drawn by each pair's ``("mmdil", "iteration")``: ``"balanced"``
            (half D_0, half the later labels) or w (a later label w times as likely); None: epoch after epoch.
        device: where the actor is trained and kept; the expert answers on the caller's device.
        seed: the initialisation and the minibatch order.

    Example:
        >>> import torch
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.objectives import BCLoss
        >>> actor = TensorDictModule(torch.nn.Linear(4, 2), in_keys=["observation"], out_keys=["action"])
        >>> learner = LossLearner(actor, BCLoss(actor), steps=50)
        >>> expert = learner.fit(torch.randn(64, 4), torch.rand(64, 2))
        >>> expert.module(torch.zeros(3, 4)).shape
        torch.Size([3, 2])
    """

    def __init__(
        self,
        actor: TensorDictModuleBase | None,
        loss: LossModule | None = None,
        *,
        steps: int | None = None,
        epochs: int | None = None,
        early_stopping: EarlyStopping | None = None,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        optimizer=None,
        standardize: bool = False,
        reinitialize: bool = True,
        warm_start: bool = False,
        intervention_weight: str | float | None = None,
        device=None,
        seed: int = 0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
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
        if isinstance(early_stopping, Mapping):  # a Hydra config's mapping of EarlyStopping's fields
            early_stopping = EarlyStopping(**early_stopping)
        if early_stopping is not None and not isinstance(early_stopping, EarlyStopping):
            raise ValueError(f"early_stopping must be an EarlyStopping or None, got {early_stopping!r}")
        if early_stopping is not None and self.steps is None:
            raise ValueError("early_stopping needs steps= (the ceiling), not epochs=")
        if optimizer is not None and not callable(optimizer):
            raise ValueError(f"optimizer must be a callable params -> torch.optim.Optimizer, got {optimizer!r}")
        for name, v in (("standardize", standardize), ("reinitialize", reinitialize), ("warm_start", warm_start)):
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be a bool, got {v!r}")
        if warm_start and self.steps is None:
            raise ValueError("warm_start=True needs steps= (a warm start with epochs= is not supported)")
        self.intervention_weight = check_intervention_weight(intervention_weight)
        if self.intervention_weight is not None and self.steps is None:
            raise ValueError("intervention_weight needs steps= (minibatches drawn by weight), not epochs=")
        self.early_stopping, self.optimizer = early_stopping, optimizer
        self.lr, self.weight_decay = float(lr), float(weight_decay)
        self.standardize, self.reinitialize, self.warm_start = standardize, reinitialize, warm_start
        self.device = None if device is None else str(check_device(device))
        self.seed = check_int("seed", seed)
        self.observation_key, self.action_key = observation_key, action_key
        self._actor, self._loss = None, None
        if actor is not None or type(self) is LossLearner:
            self._actor, self._loss = self._check_actor_and_loss(actor, loss)

    # ---------------------------------------------------------------- the actor and the loss
    def _check_actor_and_loss(self, actor, loss):
        if not isinstance(actor, TensorDictModuleBase):
            raise ValueError(
                f"actor must be a TensorDictModule reading {self.observation_key!r} and writing {self.action_key!r}, "
                f"got {type(actor).__name__}"
            )
        self._check_actor_keys(actor, self.observation_key, self.action_key)
        if loss is None:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # torchrl's note on target params BCLoss has none of
                loss = BCLoss(actor)
        if not isinstance(loss, LossModule):
            raise ValueError(
                f"loss must be a torchrl.objectives.LossModule built on the actor (e.g. BCLoss(actor)), got "
                f"{type(loss).__name__}"
            )
        if getattr(loss, "actor_network", None) is not actor or not hasattr(loss, "actor_network_params"):
            raise ValueError(
                "loss must be built on this actor: its actor_network must be the actor given (e.g. "
                "LossLearner(actor, BCLoss(actor)))"
            )
        keys = getattr(loss, "tensor_keys", None)
        if keys is not None and hasattr(keys, "action") and unravel_key(keys.action) != unravel_key(self.action_key):
            raise ValueError(
                f"loss reads the expert's action at {keys.action!r}, the loop writes it at action_key="
                f"{self.action_key!r}: call loss.set_keys(action={self.action_key!r})"
            )
        return actor, loss

    @staticmethod
    def _check_actor_keys(actor, observation_key, action_key) -> None:
        ins, outs = [unravel_key(k) for k in actor.in_keys], [unravel_key(k) for k in actor.out_keys]
        if unravel_key(observation_key) not in ins:
            raise ValueError(
                f"actor reads in_keys={list(actor.in_keys)}, not the loop's observation_key={observation_key!r}"
            )
        if unravel_key(action_key) not in outs:
            raise ValueError(f"actor writes out_keys={list(actor.out_keys)}, not the loop's action_key={action_key!r}")

    def check_keys(self, observation_key: NestedKey, action_key: NestedKey) -> None:
        """A loop's check, before the oracle is asked anything: the actor reads and writes the loop's keys."""
        for mine, theirs, name in (
            (self.observation_key, observation_key, "observation_key"),
            (self.action_key, action_key, "action_key"),
        ):
            if unravel_key(mine) != unravel_key(theirs):
                raise ValueError(
                    f"learner {type(self).__name__} was built with {name}={mine!r}, the loop uses {theirs!r}: build "
                    f"the actor and the learner with the loop's keys"
                )

    def _new_loss(self, data: TensorDictBase, seed: int) -> LossModule:
        """A fresh copy of the loss (its actor initialised under ``seed``, or as given), on the device."""
        loss = copy.deepcopy(self._loss)
        if self.reinitialize:
            _reset_parameters(loss.actor_network, seed)
        self._sync_params(loss)
        return loss.to(check_device(self.device))

    @staticmethod
    def _sync_params(loss: LossModule) -> None:
        """The loss trains ``actor_network_params``: copy the actor module's weights into them."""
        with torch.no_grad():
            loss.actor_network_params.data.update_(TensorDict.from_module(loss.actor_network).data)

    # ---------------------------------------------------------------- fitting
    def steps_for(self, n: int) -> int:
        """The gradient steps a fit on ``n`` pairs trains (the ceiling with early stopping)."""
        if self.steps is not None:
            return self.steps
        return self.epochs * -(-n // min(self.batch_size, n))

    def fit(self, data, actions=None, *, init=None, groups=None) -> TensorDictModule:
        """Train on the loop's TensorDict of labelled pairs (:class:`~torchrl_mmdil.learners.Learner`), or on
        ``observations [n, ...]`` and ``actions [n, ...]`` (``groups``: each pair's iteration). ``init``
        (``warm_start=True``): a module a previous fit returned, whose weights the training starts from."""
        data = fit_data(data, actions, groups, self.observation_key, self.action_key)
        data = check_data(data, self.observation_key, self.action_key, flat=self._flat)
        return self._fit(data, init if self.warm_start else None)

    #: the learner needs ``[n, d]`` observations and ``[n, k]`` actions (the MLP preset)
    _flat = False

    def _weight(self, data: TensorDictBase) -> torch.Tensor | None:
        if self.intervention_weight is None or ITERATION not in data.keys(True):
            return None
        w = intervention_weights(data.get(ITERATION).cpu(), self.intervention_weight)
        return w

    def _prepared(self, data):
        device = check_device(self.device)
        data = data.to(device)
        stats = standardization(data, self.observation_key, self.action_key) if self.standardize else None
        train = data if stats is None else _standardized(data, stats, self.observation_key, self.action_key)
        return train.select(*self._loss_keys(), strict=False), stats

    def _loss_keys(self):
        return [self.observation_key, self.action_key, ITERATION]

    def _start(self, loss: LossModule, init, member: int = 0) -> None:
        """Start ``loss``'s actor from member ``member`` of a previous fit's (a warm start), where shapes agree."""
        state = _member_state(init, member)
        if state is not None and _load_matching(loss.actor_network, state):
            self._sync_params(loss)

    def _fit(self, data: TensorDictBase, init) -> TensorDictModule:
        train, stats = self._prepared(data)
        loss, steps = self._train_one(train, self.seed, init, 0, self._weight(train))
        return self._module(self._actor_of(loss), train, stats, steps)

    def _train_one(self, train: TensorDictBase, seed: int, init, member: int, weight):
        """A fresh loss trained on ``train`` (early stopping: the step count chosen on held-out rows first);
        returns it and the steps it trained."""
        n, steps, stop = train.shape[0], self.steps_for(train.shape[0]), self.early_stopping
        if stop is not None:
            held = stop.held_out(n)
            if held is None:
                steps = min(steps, stop.min_steps)  # too few pairs to hold any out: the floor
            elif steps > stop.min_steps:
                order = torch.randperm(n, generator=torch.Generator().manual_seed(seed + n)).to(train.device)
                rest, out = order[held:], order[:held]
                trial = self._new_loss(train, seed)
                self._start(trial, init, member)
                best = train_steps(
                    trial, train[rest], steps, self.batch_size, self.lr, self.weight_decay, seed,
                    None if weight is None else weight[rest.cpu()], train[out], stop, self.optimizer,
                )  # fmt: skip
                steps = max(best, stop.min_steps)
        loss = self._new_loss(train, seed)
        self._start(loss, init, member)
        train_steps(loss, train, steps, self.batch_size, self.lr, self.weight_decay, seed, weight, None, None,
                    self.optimizer)  # fmt: skip
        return loss, steps

    @staticmethod
    def _actor_of(loss: LossModule) -> TensorDictModuleBase:
        """The loss's actor with the trained weights written into it."""
        actor = loss.actor_network
        with torch.no_grad():
            loss.actor_network_params.detach().to_module(actor, inplace=True)
        return actor

    def _module(self, actor, train: TensorDictBase, stats, steps: int) -> TensorDictModule:
        expert = TrainedActor(
            actor,
            self.observation_key,
            self.action_key,
            train.get(self.observation_key).shape[1:],
            train.get(self.action_key).shape[1:],
            stats,
        )
        expert.trained_steps = int(steps)  # what the fit trained (early stopping's choice), for a report
        expert.eval().requires_grad_(False)
        return TensorDictModule(expert, in_keys=[self.observation_key], out_keys=[self.action_key])

    def fingerprint(self) -> dict:
        """What a checkpoint records of this learner: its settings and what the actor and loss are."""
        out = {k: v for k, v in sorted(vars(self).items()) if not k.startswith("_")}
        out["early_stopping"] = None if self.early_stopping is None else repr(self.early_stopping)
        out["optimizer"] = None if self.optimizer is None else identity(self.optimizer)  # a lambda: its code
        if self._loss is not None:
            out["loss"] = (
                f"{type(self._loss).__qualname__}({self._loss.tensor_keys if hasattr(self._loss, 'tensor_keys') else ''})"
            )
            out["actor"] = repr(self._actor)
            out["actor_weights"] = _digest_state(self._actor.state_dict())
        return out


def _digest_state(state: dict) -> str:
    import hashlib

    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        h.update(state[k].detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def _member_state(module, member: int) -> dict | None:
    """Member ``member``'s actor ``state_dict`` of a module these learners fitted (a single fit is member 0), or
    None (no module, another kind, or too few members)."""
    if module is None:
        return None
    single = trained_actor_of(module)
    if single is not None:
        return single.actor.state_dict() if member == 0 else None
    inner = getattr(module, "module", module)
    state = getattr(inner, "member_state", None)
    return state(member) if callable(state) else None
