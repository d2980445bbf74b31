"""ThriftyDAgger's second signal: a learned estimate that the episode will fail from this state.

A novelty gate asks where a state is unlike the data; it cannot tell a novel state that is harmless from a
familiar one the learner is about to crash from. ThriftyDAgger (Hoque et al. 2021) also asks where a learned
*risk* is high. :class:`FailureRisk` is that estimate from the collected rollouts: every training step is
labelled 1 when a failure happens within ``horizon`` steps of it in the same episode, 0 otherwise, and a
regressor fit on (state, label) estimates ``P(failure within horizon | state)`` (the MSE minimiser of a 0/1
target is its conditional probability). A failure is a step whose ``("next", key)`` flag is set for one of
``failure_keys`` (e.g. the wheelchair's ``collision``), or, with ``success_key``, an episode that ends
without success (a Meta-World episode cut at its horizon). Steps whose label the batch cannot tell (the end
of an episode still running when the batch stops, fewer than ``horizon`` steps from the end) are left out.

``NoveltyGate(..., risk=FailureRisk(...), risk_rate=r_risk)`` writes the estimate under ``("mmdil", "risk")``
and also asks where it exceeds its own threshold, tracked for ``r_risk`` (never asking a state whose estimate
is 0); ``RobotGatedDAgger(..., risk=..., risk_rate=...)`` feeds it every iteration's batch.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from ._checks import is_integer
from .learners import DecisionTreeLearner
from .modules import identity, tensor_function

__all__ = ["FailureRisk", "failure_labels"]


def _flag(batch: TensorDictBase, key) -> torch.Tensor:
    v = batch.get(("next", key), None)
    if v is None:
        raise KeyError(f"the batch has no ('next', {key!r}) flag")
    return v.reshape(batch.batch_size).bool()


def failure_labels(
    batch: TensorDictBase, failure_keys=(), success_key: str | None = None, horizon: int = 20
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(label, known)``, both ``[*B, T]`` bool for a collected batch (time last): a failure within ``horizon``
    steps from this one (this one included) in the same episode, and whether the batch tells.

    A failure at step t: a ``("next", key)`` flag of ``failure_keys`` set, or (``success_key``) the episode ending
    at t (``("next", "done")``) without ``("next", success_key)``. The label is unknown where no failure comes
    within the batch's rest of the episode, the episode does not end in the batch, and fewer than ``horizon``
    steps are left.
    """
    shape = batch.batch_size
    done = batch.get(("next", "done"), None)
    done = torch.zeros(shape, dtype=torch.bool) if done is None else done.reshape(shape).bool()
    fail = torch.zeros(shape, dtype=torch.bool)
    for key in failure_keys:
        fail |= _flag(batch, key)
    if success_key is not None:
        fail |= done & ~_flag(batch, success_key)
    T = shape[-1]
    t = torch.arange(T)
    never = torch.full(shape, T, dtype=torch.long)

    def next_at_or_after(mask):  # [*B, T]: the first step >= t where mask is set (T where none)
        return torch.where(mask, t, never).flip(-1).cummin(-1).values.flip(-1)

    end = next_at_or_after(done)  # the step that ends t's episode (T: not within the batch)
    hit = next_at_or_after(fail)  # the next failure, in this episode if it comes no later than its end
    label = (hit < T) & (hit <= end) & (hit - t < horizon)
    known = label | (end < T) | (T - t >= horizon)
    return label, known


class FailureRisk:
    """``P(failure within horizon steps | state)``, regressed on the rollouts it has observed (module docstring).

    Args:
        failure_keys: info flags that are failures (``("next", key)`` in the batch), e.g. ``["collision"]``.
        success_key: an info flag of success: an episode that ends without it is a failure (e.g. ``"success"``).
        horizon: how many steps ahead a failure makes a state risky.
        learner: what regresses the 0/1 labels on the states (any ``fit(observations, targets) -> module``);
            default ``DecisionTreeLearner(max_depth=8)``.
        observation_key: where the batch's states are.

    :meth:`observe` adds a batch's labelled steps; :meth:`fit` (the loop calls it whenever the data grow) refits
    on them; :meth:`score` is the estimate in [0, 1] (0 before any failure was seen).
    """

    def __init__(
        self,
        failure_keys=(),
        success_key: str | None = None,
        horizon: int = 20,
        learner=None,
        observation_key="observation",
    ) -> None:
        if isinstance(failure_keys, str) or not all(isinstance(k, str) for k in failure_keys):
            raise ValueError(f"failure_keys must be a sequence of info key names, got {failure_keys!r}")
        if success_key is not None and not isinstance(success_key, str):
            raise ValueError(f"success_key must be None or an info key name, got {success_key!r}")
        if not failure_keys and success_key is None:
            raise ValueError("a FailureRisk needs failure_keys (e.g. ['collision']) or a success_key (e.g. 'success')")
        if not (is_integer(horizon) and horizon >= 1):
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        if learner is not None and not hasattr(learner, "fit"):
            raise ValueError(f"learner must have fit(observations, targets), got {learner!r}")
        self.failure_keys, self.success_key, self.horizon = tuple(failure_keys), success_key, int(horizon)
        self.learner = DecisionTreeLearner(max_depth=8) if learner is None else learner
        self.observation_key = observation_key
        self.states: torch.Tensor | None = None  # [n, d] the observed steps whose label is known
        self.labels: torch.Tensor | None = None  # [n] float 0/1
        self._fn = None

    @property
    def keys(self) -> tuple:
        """The info flags it reads (an env must have them)."""
        return (*self.failure_keys, *([self.success_key] if self.success_key else []))

    def observe(self, batch: TensorDictBase) -> None:
        """Add the steps of a collected batch ``[*B, T]`` whose label is known."""
        if batch.batch_size.numel() == 0:
            return
        label, known = failure_labels(batch, self.failure_keys, self.success_key, self.horizon)
        obs = batch.get(self.observation_key)
        states = obs.reshape(-1, obs.shape[-1])[known.reshape(-1)].float()
        labels = label.reshape(-1)[known.reshape(-1)].float()
        self.states = states if self.states is None else torch.cat([self.states, states])
        self.labels = labels if self.labels is None else torch.cat([self.labels, labels])

    def fit(self, observations=None, actions=None) -> None:
        """Refit the estimate on every step observed (the labelled pairs the loop passes are not its data)."""
        if self.labels is None or not bool(self.labels.any()):  # no failure seen: the estimate is 0
            self._fn = None
            return
        module = self.learner.fit(self.states, self.labels.unsqueeze(-1))
        self._fn = tensor_function(module, "observation", "action")

    def score(self, states: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(states)
        x = x.reshape(-1, x.shape[-1]).float()
        if self._fn is None:
            return torch.zeros(x.shape[0])
        with torch.no_grad():
            return self._fn(x).reshape(-1).clamp(0.0, 1.0).float()

    def state_dict(self) -> dict:
        """The observed steps (a checkpoint stores them: a resumed run refits the same estimate)."""
        if self.states is None:
            return {}
        return {"states": self.states.clone(), "labels": self.labels.clone()}

    def load_state_dict(self, state: dict) -> None:
        self.states, self.labels = (state["states"].float(), state["labels"].float()) if state else (None, None)
        self.fit()

    def config(self) -> dict:
        return {
            "failure_keys": list(self.failure_keys),
            "success_key": self.success_key,
            "horizon": self.horizon,
            "learner": identity(self.learner),
        }

    def __repr__(self) -> str:
        keys = ", ".join(repr(k) for k in self.keys)
        return f"{type(self).__name__}({keys}, horizon={self.horizon})"
