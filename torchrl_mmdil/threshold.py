"""A query threshold tracked online so that a gate asks the oracle at a target rate r.

A robot-gated gate asks where a state's novelty score (MMD-IL: the familiarity ``min_k MMD(s, D_k)``)
exceeds a threshold. A fixed threshold alpha does not transfer between tasks: the same alpha asks at 5 % of
the steps of one task and 97 % of another's. :class:`QueryRateThreshold` sets the threshold from the scores
themselves, for a target fraction ``rate`` of queried steps:

    theta_t = Q_{l_t}(W_t)                  the l_t-quantile of the window W_t of recent scores
    queried = score > theta_t               (a NaN score is unfamiliar: queried)
    l_{t+1} = clip(l_t + step_size * (q_t - r n_t), -step_size n_t, 1 + step_size n_t)
                                            q_t of the step's n_t scored rows queried (adaptive conformal update)

``l_0 = 1 - r``. ``Q_l(W)`` is the empirical quantile: the ``ceil(l |W|)``-th smallest score of W (the largest
when ``l >= 1``, ``-inf`` when ``l <= 0`` or W is empty). W holds the scores this threshold saw, the most
recent ``window`` of them; :meth:`refresh` replaces it by the scores of given states *under the current data*
(the loops call it at the start of every iteration with the previous iteration's states re-scored, since new
data make every state more familiar: ThriftyDAgger re-estimates its novelty quantile the same way).

The quantile alone gives about r when the scores of the coming steps look like the window's; the level
update corrects what it does not: over T rows, ``|queried - r T| = |l_T - l_0| / step_size`` as long as the
clip does not act. Below l = 0 every row is asked, so l never falls under ``-step_size r n`` by itself; above
l = 1 the threshold is the window's largest score, so only a state more novel than every score in the window
is asked — always, whatever the rate (``always_ask_novel=True``, the default: a safety choice). Such states,
and NaN scores (queried, but left out of ``q`` and ``n``: they say nothing about the rate the threshold sets),
are the only way past 1 + step_size n; the clip stops the level there, so a run of them cannot starve the steps
after it. Unless they keep coming, the realised rate is within ``(1 / step_size + n) / T`` of r whatever else
the scores do.

A state more novel than the whole window is what the steps of a new policy often are (on 39-D states every
iteration's states are new), and then they keep coming: the rate overshoots. ``always_ask_novel=False`` is the
strict budget: at ``l >= 1`` the threshold is ``+inf`` (no finite score is asked), so the level comes back
below 1 by itself and the bound above holds whatever the scores do (NaN scores are still asked).

Example:
    >>> import torch
    >>> t = QueryRateThreshold(rate=0.25)
    >>> t.refresh(torch.tensor([0.1, 0.2, 0.3, 0.4]))
    >>> t.threshold()  # the ceil(0.75 * 4) = 3rd smallest
    0.30000001192092896
    >>> t(torch.tensor([0.35, 0.05])).tolist()  # asks where the score exceeds it
    [True, False]
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ._checks import is_integer, is_real

__all__ = ["QueryRateThreshold", "empirical_quantile"]


def empirical_quantile(scores: np.ndarray, level: float) -> float:
    """The ``ceil(level * n)``-th smallest of ``n`` finite scores (``-inf`` for ``level <= 0`` or no scores,
    the largest for ``level >= 1``)."""
    n = scores.size
    if n == 0 or level <= 0:
        return -math.inf
    k = min(n, max(1, math.ceil(level * n)))
    return float(np.partition(scores, k - 1)[k - 1])


class QueryRateThreshold:
    """The threshold for a target query rate (the rule in the module docstring).

    Args:
        rate: the target fraction of queried steps, in (0, 1].
        window: how many recent scores W keeps (the oldest are dropped first).
        step_size: the adaptive update's step (per row) on the quantile level.
        always_ask_novel: at a level ``>= 1``, ask a state more novel than every score in the window (True) or
            no finite score (False: the strict budget; module docstring).
        floor: the threshold is never below it (``None``: no floor); a risk estimate's threshold has floor 0, so
            a state with no estimated risk is never asked for its risk (the realised rate is then at most r;
            while the threshold is at the floor the level does not fall, so no deficit piles up into a burst).

    Called with a step's scores ``[*B]``, it returns the queried mask and updates itself; :meth:`threshold`
    is the threshold in effect for the next step.
    """

    def __init__(
        self,
        rate: float,
        window: int = 2000,
        step_size: float = 0.05,
        *,
        always_ask_novel: bool = True,
        floor: float | None = None,
    ) -> None:
        if not (is_real(rate) and 0 < rate <= 1):
            raise ValueError(f"query_rate must be a number in (0, 1], got {rate!r}")
        if not (is_integer(window) and window >= 1):
            raise ValueError(f"window must be an int >= 1, got {window!r}")
        if not (is_real(step_size) and math.isfinite(step_size) and step_size >= 0):
            raise ValueError(f"step_size must be a finite number >= 0, got {step_size!r}")
        if not isinstance(always_ask_novel, bool):
            raise ValueError(f"always_ask_novel must be True or False, got {always_ask_novel!r}")
        self.always_ask_novel = always_ask_novel
        if floor is not None and not (is_real(floor) and math.isfinite(floor)):
            raise ValueError(f"floor must be None or a finite number, got {floor!r}")
        self.floor = None if floor is None else float(floor)
        self.rate, self.window, self.step_size = float(rate), int(window), float(step_size)
        self.level = 1.0 - self.rate
        self.scores = np.zeros(0, dtype=np.float64)  # W, oldest first
        self.asked = 0  # rows queried since construction
        self.seen = 0  # rows seen since construction

    def threshold(self) -> float:
        """theta: the ``level``-quantile of the window (``+inf`` at a level ``>= 1`` under the strict budget)."""
        if not self.always_ask_novel and self.level >= 1.0:
            return math.inf
        theta = empirical_quantile(self.scores, self.level)
        return theta if self.floor is None else max(theta, self.floor)

    def refresh(self, scores) -> None:
        """W <- the finite ``scores`` given (e.g. the last iteration's states scored against the current data)."""
        s = np.asarray(torch.as_tensor(scores).detach().cpu().double().reshape(-1))
        self.scores = s[np.isfinite(s)][-self.window :].copy()

    def decide(self, scores: torch.Tensor) -> torch.Tensor:
        """The queried mask of one step's scores under the threshold in effect (``score > theta``, NaN queried);
        nothing moves (:meth:`observe` does, with the rows finally asked)."""
        return ~(scores <= self.threshold())  # NaN: not <= anything, so queried

    def __call__(self, scores: torch.Tensor) -> torch.Tensor:
        """:meth:`decide`, then :meth:`observe` the step."""
        queried = self.decide(scores)
        self.observe(scores, queried)
        return queried

    def observe(self, scores: torch.Tensor, queried: torch.Tensor) -> None:
        """Account for one step (decided here, or by a collector worker's copy): append its finite scores to W and
        move the level by ``step_size * (queried - rate * rows)`` over its scored rows, clipped (module docstring)."""
        s = np.asarray(scores.detach().cpu().double().reshape(-1))
        q_all = np.asarray(queried.detach().cpu().reshape(-1), dtype=bool)
        finite = np.isfinite(s)
        n, q = int(finite.sum()), int(q_all[finite].sum())
        level = self.level + self.step_size * (q - self.rate * n)
        if self.floor is not None and level < self.level and self.threshold() <= self.floor:
            level = self.level  # at the floor a lower level asks no more: it would only pile up (a burst later)
        self.level = min(max(level, -self.step_size * n), 1.0 + self.step_size * n) if n else self.level
        self.asked += int(q_all.sum())
        self.seen += s.size
        if n:
            self.scores = np.concatenate([self.scores, s[finite]])[-self.window :]

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        return {
            "level": torch.tensor(self.level, dtype=torch.float64),
            "scores": torch.from_numpy(self.scores.copy()),
            "counts": torch.tensor([self.asked, self.seen], dtype=torch.int64),
        }

    def load_state_dict(self, state: dict, batch: int = 1) -> None:
        """Restore what :meth:`state_dict` gave, checked first: a finite level within the clip's reach for steps
        of up to ``batch`` rows, finite scores, counts ``0 <= asked <= seen`` (``ValueError`` otherwise)."""
        level, scores, counts = state["level"], state["scores"], state["counts"]
        reach = self.step_size * max(1, int(batch))
        if not (torch.is_tensor(level) and level.numel() == 1 and math.isfinite(float(level))):
            raise ValueError(f"the threshold's level must be one finite number, got {level!r}")
        if not -reach - 1e-9 <= float(level) <= 1.0 + reach + 1e-9:
            raise ValueError(f"the threshold's level {float(level)} is outside [{-reach}, {1 + reach}], where it stays")
        if not (torch.is_tensor(scores) and scores.ndim == 1 and bool(torch.isfinite(scores).all())):
            raise ValueError("the threshold's window must be a 1-D tensor of finite scores")
        if not (torch.is_tensor(counts) and counts.shape == (2,) and not counts.is_floating_point()):
            raise ValueError(f"the threshold's counts must be two integers (asked, seen), got {counts!r}")
        asked, seen = (int(v) for v in counts)
        if not 0 <= asked <= seen:
            raise ValueError(f"the threshold's counts must satisfy 0 <= asked <= seen, got {asked}, {seen}")
        self.level = float(level)
        self.scores = scores.double().numpy().copy()[-self.window :]
        self.asked, self.seen = asked, seen

    def __repr__(self) -> str:
        extra = ("" if self.always_ask_novel else ", always_ask_novel=False") + (
            "" if self.floor is None else f", floor={self.floor}"
        )
        return f"{type(self).__name__}(rate={self.rate}, window={self.window}, step_size={self.step_size}{extra})"
