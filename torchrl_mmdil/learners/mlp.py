"""``MLPLearner``: the default learner, a preset of :class:`~torchrl_mmdil.learners.LossLearner` — a torchrl
``MLP`` actor, ``BCLoss`` (mean squared error), standardised data, a fixed step budget."""

from __future__ import annotations

import warnings

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP
from torchrl.objectives import BCLoss, LossModule

from .._checks import is_integer
from .data import check_device
from .loss import EarlyStopping, LossLearner

__all__ = ["ACTIVATIONS", "MLPLearner"]

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "gelu": nn.GELU, "silu": nn.SiLU}


class MLPLearner(LossLearner):
    """An MLP (``torchrl.modules.MLP``) trained with TorchRL's ``BCLoss`` (mean squared error) and Adam on
    standardised observations and actions: :class:`LossLearner` with the actor built for the data's sizes.

    By default a fit trains ``steps`` (2,000) gradient steps whatever the number of pairs, so a fit on the few
    labels an interactive method collects is trained as far as one on many. ``early_stopping=EarlyStopping()``
    lets held-out labels choose the step count instead (at most ``steps``); on the benchmark's pendulum it was
    measured worse at 200-800 labels than the fixed budget (``--config-name label_efficiency_small_data``), so it
    is not the default. ``epochs=`` trains that many passes over the data (the committed ablation results were
    made with 200 epochs).

    Args:
        num_cells: the hidden layers' widths.
        epochs: passes over the data instead of ``steps``.
        lr, weight_decay: Adam's.
        batch_size: the minibatch size (the whole data when it has fewer pairs).
        seed: the initial weights and the minibatch order.
        steps: gradient steps per fit (the ceiling with early stopping; default 2,000).
        activation: ``"tanh"``, ``"relu"``, ``"elu"``, ``"gelu"`` or ``"silu"``.
        warm_start, intervention_weight, device, optimizer: as :class:`LossLearner`'s.
        early_stopping: an :class:`EarlyStopping` (``steps`` the ceiling) or None (default: exactly ``steps``).

    Example:
        >>> import torch
        >>> expert = MLPLearner(steps=20).fit(torch.randn(64, 4), torch.rand(64, 2))
        >>> expert.module(torch.zeros(3, 4)).shape
        torch.Size([3, 2])
    """

    _flat = True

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
        early_stopping: EarlyStopping | None = None,
        optimizer=None,
    ) -> None:
        super().__init__(
            None,
            steps=steps,
            epochs=epochs,
            early_stopping=early_stopping,
            lr=lr,
            weight_decay=weight_decay,
            batch_size=batch_size,
            optimizer=optimizer,
            standardize=True,
            warm_start=warm_start,
            intervention_weight=intervention_weight,
            device=device,
            seed=seed,
            observation_key=observation_key,
            action_key=action_key,
        )
        cells = (
            (num_cells,)
            if isinstance(num_cells, (str, bytes)) or not hasattr(num_cells, "__iter__")
            else tuple(num_cells)
        )
        if not all(is_integer(c) and c >= 1 for c in cells):
            raise ValueError(f"num_cells must be a sequence of ints >= 1, got {num_cells!r}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {tuple(ACTIVATIONS)}, got {activation!r}")
        self.num_cells, self.activation = tuple(int(c) for c in cells), activation

    def check_keys(self, observation_key, action_key) -> None:  # the actor is built with the learner's keys
        return None

    def _net(self, in_features: int, out_features: int, seed: int) -> nn.Module:
        """The torchrl ``MLP`` initialised under ``seed``."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return MLP(
                in_features=in_features,
                out_features=out_features,
                num_cells=list(self.num_cells),
                activation_class=ACTIVATIONS[self.activation],
            )

    def _new_loss(self, data: TensorDictBase, seed: int) -> LossModule:
        net = self._net(data.get(self.observation_key).shape[-1], data.get(self.action_key).shape[-1], seed)
        actor = TensorDictModule(net, in_keys=[self.observation_key], out_keys=[self.action_key])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # torchrl's note on target params, which BCLoss has none of
            loss = BCLoss(actor)
        if self.action_key != "action":
            loss.set_keys(action=self.action_key)
        return loss.to(check_device(self.device))
