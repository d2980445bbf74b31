"""The mixture-of-experts policy: every state goes to the expert whose dataset is closest in MMD."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from . import _accel
from ._accel.trees import TreeBank, bank_actions
from ._checks import is_real
from .keys import EXPERT, LEARNER_ACTION, MMD, update_entries
from .learners import SklearnRegressorModule
from .mmd import MMDIndex
from .modules import as_module, tensor_function, tensor_module

__all__ = ["MMDMixturePolicy", "ROUTINGS"]

ROUTINGS = ("min", "calibrated", "soft")


# A policy step handles one state (or one per env): reshapes are done in numpy before a host array becomes
# a tensor, and torch's own reshape is skipped where the shape is already right (each costs more than the math).
def _tensor(x: np.ndarray, shape: tuple, device: torch.device) -> torch.Tensor:
    """A host array as a tensor of ``shape`` on ``device``."""
    t = torch.from_numpy(x.reshape(shape))
    return t if device.type == "cpu" else t.to(device)


def _unflatten(action: torch.Tensor, batch: torch.Size) -> torch.Tensor:
    """``[N, k]`` rows -> ``[*batch, k]``."""
    if len(batch) == 1:
        return action
    return action[0] if not batch else action.reshape(*batch, action.shape[-1])


class MMDMixturePolicy(TensorDictModuleBase):
    """pi_MMD: route each state to the expert whose dataset is closest in MMD and run that expert on it.

    Routing (``routing``):

    - ``"min"`` (the paper's Algorithm 1): ``k* = argmin_k MMD(s, D_k)``.
    - ``"calibrated"``: ``k* = argmin_k [MMD(s, D_k) - level_k]`` with ``level_k`` the mean of
      ``MMD(x, D_k)`` over D_k's own points (``MMDIndex.self_levels``). A one-point dataset has MMD 0 at its
      point while a spread-out D_0 never gets below its floor (about 0.1), so under ``"min"`` a tiny dataset
      captures a whole neighbourhood; relative to their own levels both compete fairly.
    - ``"soft"``: the actions of all experts blended with weights ``softmax(-(MMD(s, D_k) - level_k) /
      temperature)`` (experts whose weight is below 1e-4 for a row are not run on it).

    Each expert runs once per call, on the rows routed to it. Writes the executed-action key, the same
    action under ``("mmdil", "learner_action")``, the routed (for ``"soft"``: the heaviest) expert under
    ``("mmdil", "expert")`` and the state's familiarity ``min_k MMD(s, D_k)`` over every partition of the
    index under ``("mmdil", "mmd")`` (the gate's query test; with ``"min"`` routing and no pending partition
    this is ``MMD(s, D_{k*})`` exactly as in Algorithm 1).

    Args:
        experts: one module per partition of ``index``: TensorDictModules reading ``observation_key`` and
            writing ``action_key`` (what the learners return), or callables ``observation -> action``.
        index: the ``MMDIndex`` over the experts' datasets (expert k was trained for partition k). It may
            hold one partition more than there are experts: the *pending* dataset of corrections too few yet
            for an expert of their own (``MMDIL(min_expert_size=...)``); it counts as seen data for the MMD
            written for the gate but routes nothing.
        routing: ``"min"``, ``"calibrated"`` or ``"soft"`` (above).
        temperature: the soft-routing temperature in MMD units (> 0).

    Example:
        >>> import torch
        >>> from torchrl_mmdil import MMDIndex, DecisionTreeLearner
        >>> from tensordict import TensorDict
        >>> index = MMDIndex(); x0, x1 = torch.randn(40, 2), torch.randn(40, 2) + 4
        >>> _ = index.add_partition(x0); _ = index.add_partition(x1)
        >>> learner = DecisionTreeLearner(max_depth=2)
        >>> experts = [learner.fit(x0, torch.zeros(40, 1)), learner.fit(x1, torch.ones(40, 1))]
        >>> policy = MMDMixturePolicy(experts, index)
        >>> td = policy(TensorDict(observation=torch.tensor([[0.0, 0.0], [4.0, 4.0]]), batch_size=[2]))
        >>> td["mmdil", "expert"].tolist(), td["action"].squeeze(-1).tolist()
        ([0, 1], [0.0, 1.0])
    """

    def __init__(
        self,
        experts: Sequence[Callable],
        index: MMDIndex,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        routing: str = "min",
        temperature: float = 0.05,
    ) -> None:
        super().__init__()
        if not isinstance(index, MMDIndex):
            raise ValueError(f"index must be the MMDIndex over the experts' datasets, got {index!r}")
        experts = list(experts)
        if not experts:
            raise ValueError("experts is empty: the mixture needs at least one expert")
        if index.num_partitions not in (len(experts), len(experts) + 1):
            raise ValueError(
                f"experts has {len(experts)} entries but index has {index.num_partitions} partitions "
                "(one per expert, plus at most one pending partition)"
            )
        if routing not in ROUTINGS:
            raise ValueError(f"routing must be one of {ROUTINGS}, got {routing!r}")
        if not (is_real(temperature) and math.isfinite(temperature) and temperature > 0):
            raise ValueError(f"temperature must be a positive number, got {temperature!r}")
        self.experts = nn.ModuleList([as_module(e, observation_key, action_key, name="expert") for e in experts])
        self.index = index
        self.routing, self.temperature = routing, float(temperature)
        self.observation_key, self.action_key = observation_key, action_key
        self.in_keys = [observation_key]
        self.out_keys = [action_key, LEARNER_ACTION, EXPERT, MMD]
        self._clear_caches()

    def _clear_caches(self) -> None:
        """A step's caches, rebuilt on first use: each expert's tensor path (``_fns``), the experts as one
        ``TreeBank`` and the expert set it was built for, the float32 self levels and the levels they copy."""
        self._fns: dict = {}
        self._bank, self._bank_for = None, None
        self._levels32, self._levels_of = None, None

    @property
    def num_experts(self) -> int:
        return len(self.experts)

    def add_expert(self, expert: Callable) -> None:
        """Append the expert trained for the index's newest partition."""
        if self.index.num_partitions != len(self.experts) + 1:
            raise ValueError(
                f"add the expert's partition to the index first ({self.index.num_partitions} partitions, {len(self.experts)} experts)"
            )
        self.experts.append(as_module(expert, self.observation_key, self.action_key, name="expert"))

    def scores(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(routing scores [N, K_experts], familiarity min_k MMD(s, D_k) [N])`` for ``[N, d]`` states."""
        scores, familiarity = self._scores(self.index.index_array(observation))
        return torch.from_numpy(scores).to(observation.device), torch.from_numpy(familiarity).to(observation.device)

    def route(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(k*, familiarity)`` for ``[*B, d]`` observations (k*: the heaviest expert under soft routing)."""
        batch, device = observation.shape[:-1], observation.device
        scores, familiarity = self._scores(self.index.index_array(observation.reshape(-1, observation.shape[-1])))
        return _tensor(scores.argmin(-1), batch, device), _tensor(familiarity, batch, device)

    # Routing is decided on the host, in numpy: a [N, K] problem whose handful of ops cost less there than
    # their torch dispatch on a policy step (one state); the experts then run where the data is.
    def _scores(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``[N, P]`` MMDs -> (routing scores ``[N, K]`` float32, familiarity ``[N]`` float32)."""
        familiarity = m.min(-1)
        k = len(self.experts)
        scores = m[:, :k]
        if self.routing != "min" and k > 1:  # one expert: nothing to compare
            levels = self.index.self_levels
            if self._levels_of is not levels:  # float32 copy, once per change of the index
                self._levels32, self._levels_of = levels[:k].cpu().numpy().astype(np.float32), levels
            scores = scores - self._levels32
        return scores, familiarity

    def _weights(self, scores: np.ndarray) -> np.ndarray:
        """Soft routing's ``[N, K]`` float64 weights: the softmax of ``-scores / temperature``, weights below
        1e-4 dropped and the rest renormalised."""
        w = scores.astype(np.float64)  # a copy, then in place
        w /= -self.temperature
        w -= w.max(-1, keepdims=True)
        np.exp(w, out=w)
        w /= w.sum(-1, keepdims=True)
        w *= w >= 1e-4  # times 1.0 or 0.0: the weight itself or +0.0
        w /= w.sum(-1, keepdims=True)
        return w

    def act(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        batch, device = observation.shape[:-1], observation.device
        flat = observation.reshape(-1, observation.shape[-1])
        m = self.index.index_array(flat)
        if len(self.experts) == 1:  # one expert: every row is its (any routing gives weight 1 to it)
            familiarity = _tensor(m.min(-1), batch, device)
            return (
                _unflatten(self._run(0, flat), batch),
                torch.zeros(batch, dtype=torch.long, device=device),
                familiarity,
            )
        scores, familiarity = self._scores(m)
        familiarity = _tensor(familiarity, batch, device)
        k = scores.argmin(-1)
        weights = self._weights(scores) if self.routing == "soft" else None
        bank = self._tree_bank()
        if bank is not None and flat.shape[0]:  # fast path: every expert a tree, one walk over the trees needed
            action = bank_actions(bank, flat.detach().cpu().numpy(), k, weights)
            return _tensor(action, (*batch, action.shape[-1]), device), _tensor(k, batch, device), familiarity
        return _unflatten(self._loop(flat, k, weights), batch), _tensor(k, batch, device), familiarity

    def _loop(self, flat: torch.Tensor, k: np.ndarray, weights: np.ndarray | None) -> torch.Tensor:
        """Only the experts some row is routed to (soft: has weight on), each run once on its own rows."""
        active = np.unique(k) if weights is None else np.nonzero((weights > 0).any(0))[0]
        action = None
        for e in active.tolist():
            rows_np = np.nonzero(k == e if weights is None else weights[:, e] > 0)[0]
            rows = torch.from_numpy(rows_np).to(flat.device)
            a = self._run(e, flat[rows])
            if action is None:
                action = a.new_full((flat.shape[0], a.shape[-1]), float("nan") if weights is None else 0.0)
            if weights is None:
                action[rows] = a.to(action.dtype)
            else:
                w = torch.from_numpy(weights[rows_np, e, None]).to(flat.device)
                action[rows] += (w * a.double()).to(action.dtype)
        if action is None:  # empty batch: ask expert 0 for the action width
            action = self._run(0, flat[:0])
        return action

    def _tree_bank(self):
        """The experts as one ``TreeBank`` when they are all fitted trees (built once per expert set); None
        with the fast paths off (the per-expert loop, :meth:`_loop`, is the reference)."""
        if not _accel._ENABLED:
            return None
        key = tuple(self.experts._modules.values())  # compared by identity first: cheap when nothing changed
        if self._bank_for != key:
            inner = [tensor_module(m, self.observation_key, self.action_key) for m in self.experts]
            trees = len(inner) > 1 and all(isinstance(m, SklearnRegressorModule) for m in inner)
            self._bank = TreeBank.of([m.estimator for m in inner], [m.action_dim for m in inner]) if trees else None
            self._bank_for = key
        return self._bank

    def _run(self, e: int, observation: torch.Tensor) -> torch.Tensor:
        module = self.experts._modules[str(e)]  # a ModuleList's own keys (indexing it costs more)
        cached = self._fns.get(e)
        if cached is None or cached[0] is not module:  # the tensor path of each expert, found once
            cached = self._fns[e] = (module, tensor_function(module, self.observation_key, self.action_key))
        return torch.as_tensor(cached[1](observation), device=observation.device)

    _CACHES = ("_fns", "_bank", "_bank_for", "_levels32", "_levels_of")

    def __getstate__(self):  # the caches are rebuilt on first use (and may hold closures that do not pickle)
        state = dict(super().__getstate__())
        for key in self._CACHES:
            state.pop(key, None)
        return state

    def __setstate__(self, state) -> None:
        super().__setstate__(state)
        self._clear_caches()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action, k, best = self.act(tensordict.get(self.observation_key))
        tensordict.set(self.action_key, action)
        update_entries(tensordict, {LEARNER_ACTION[1]: action.clone(), EXPERT[1]: k, MMD[1]: best})
        return tensordict

    def prefix(self, k: int) -> "MMDMixturePolicy":
        """The mixture of the first ``k`` experts (the policy as it was after they were trained)."""
        return MMDMixturePolicy(
            list(self.experts[:k]),
            self.index.prefix(k),
            self.observation_key,
            self.action_key,
            self.routing,
            self.temperature,
        )
