"""The privileged expert that drives the wheelchair: a sampling MPC over (v, omega) on the true poses.

For each state (batched), 90 constant commands (6 speeds x 15 turn rates) are rolled out for 2.5 s from
the current (v, omega) with acceleration limits (so the chosen first step is smooth, no wiggling), the
pedestrian extrapolated at constant velocity (stopped by the walls). Each rollout is scored by: a large
penalty for touching an obstacle, the pedestrian or a wall (earlier is worse), a clearance penalty, a pedestrian-distance
penalty, a keep-right term while the pedestrian is ahead, progress towards the goal, the final heading
and the change of command. The oracle executes the first step of the best rollout.
"""

from __future__ import annotations

import numpy as np

from .wheelchair import (
    DT,
    GOAL_X,
    LENGTH,
    ORACLE_STATE_DIM,
    V_MAX,
    W_MAX,
    predicted_clearance,
    trajectory_clearance,
    unpack_oracle_state,
)

__all__ = ["NavigationOracle", "navigation_oracle", "ImminentDanger", "imminent_danger"]


def _to_numpy(a):
    try:
        import torch
    except ImportError:  # pragma: no cover
        torch = None
    if torch is not None and isinstance(a, torch.Tensor):
        return a.detach().cpu().double().numpy(), True
    return np.asarray(a, np.float64), False


class ImminentDanger:
    """The paper's test-time notion of a mistake: "the policy is going to hit an obstacle or leave the track".

    Callable ``(oracle_state [*B, 19], action [*B, 2]) -> bool [*B]``: True where holding ``action`` (the
    env applies it at once: v = a_0 V_MAX, omega = (2 a_1 - 1) W_MAX) for ``horizon_s`` brings the robot's
    edge within ``margin`` of an obstacle, the pedestrian (extrapolated at constant velocity) or a wall, or
    past an end of the hallway. Batched numpy (torch tensors in, a torch bool tensor out).
    """

    def __init__(self, horizon_s: float = 0.8, margin: float = 0.05) -> None:
        if not horizon_s > 0:
            raise ValueError(f"horizon_s must be > 0, got {horizon_s!r}")
        if not margin >= 0:
            raise ValueError(f"margin must be >= 0, got {margin!r}")
        self.T, self.margin = max(1, int(round(horizon_s / DT))), float(margin)

    def __call__(self, oracle_state, action):
        s, is_torch = _to_numpy(oracle_state)
        a, _ = _to_numpy(action)
        batch = s.shape[:-1]
        if a.shape[:-1] != batch or a.shape[-1] != 2:
            raise ValueError(f"action must be [*B, 2] for oracle_state {tuple(s.shape)}, got {tuple(a.shape)}")
        s, a = s.reshape(-1, s.shape[-1]), np.clip(a.reshape(-1, 2), 0.0, 1.0)
        clear, x = predicted_clearance(s, V_MAX * a[:, 0], W_MAX * (2.0 * a[:, 1] - 1.0), self.T)
        danger = ((clear < self.margin) | (x < 0.0) | (x > LENGTH)).any(-1).reshape(batch)
        if is_torch:
            import torch

            return torch.as_tensor(danger, device=oracle_state.device)
        return danger


class NavigationOracle:
    """Callable: ``oracle_state [*B, 19] -> action [*B, 2]`` in [0, 1]^2 (numpy or torch in, same out)."""

    def __init__(
        self,
        horizon_s: float = 2.5,
        speeds: int = 6,
        turns: int = 15,
        accel: float = 1.0,
        ang_accel: float = 3.0,
        margin: float = 0.08,
    ) -> None:
        self.T = int(round(horizon_s / DT))
        v, w = np.meshgrid(np.linspace(0, V_MAX, speeds), np.linspace(-W_MAX, W_MAX, turns), indexing="ij")
        self.v_cmd, self.w_cmd = v.reshape(-1), w.reshape(-1)  # [K]
        self.dv, self.dw = accel * DT, ang_accel * DT
        self.margin = margin

    def fingerprint(self) -> dict:
        """What a checkpoint records of this oracle: the planner's settings."""
        return {"T": self.T, "speeds": len(set(self.v_cmd.tolist())), "turns": len(set(self.w_cmd.tolist())),
                "dv": self.dv, "dw": self.dw, "margin": self.margin}  # fmt: skip

    def plan(self, s: np.ndarray) -> np.ndarray:
        st = unpack_oracle_state(s)
        x0, y0, th0 = (st["robot"][:, i : i + 1] for i in range(3))  # [N, 1]
        v0, w0 = st["vel"][:, 0:1], st["vel"][:, 1:2]
        T = self.T
        t = np.arange(1, T + 1)[None, None, :]  # [1, 1, T]
        # commands ramp from (v0, w0) to the candidate under the acceleration limits
        v = v0[:, :, None] + np.clip(self.v_cmd[None, :, None] - v0[:, :, None], -self.dv * t, self.dv * t)
        w = w0[:, :, None] + np.clip(self.w_cmd[None, :, None] - w0[:, :, None], -self.dw * t, self.dw * t)
        th = th0[:, :, None] + np.cumsum(w * DT, axis=-1)  # [N, K, T]
        x = x0[:, :, None] + np.cumsum(v * np.cos(th) * DT, axis=-1)
        y = y0[:, :, None] + np.cumsum(v * np.sin(th) * DT, axis=-1)
        # clearance to obstacles, pedestrian (constant velocity) and walls, robot edge to surface [N, K, T]
        d_obs, d_ped, d_wall = trajectory_clearance(st, x, y, t[0, 0])
        clear = np.minimum(np.minimum(d_obs, d_ped), d_wall)
        ped, on = st["ped"], st["ped_on"][:, None, None] > 0.5
        hit = np.cumsum(clear < self.margin, axis=-1) > 0  # from the first contact on
        cost = 1000.0 * hit.sum(-1) / T + 500.0 * hit[..., -1]
        alive = ~hit
        cost += 2.0 * (np.exp(-np.maximum(clear, 0) / 0.15) * alive).sum(-1) / T
        cost += 3.0 * (np.exp(-np.maximum(d_ped, 0) / 0.4) * alive).sum(-1) / T
        ahead = on[..., 0] & ((ped[:, 0:1] - x0) > 0) & ((ped[:, 0:1] - x0) < 7.0)  # [N, 1]
        cost += 2.0 * ahead * (np.maximum(y + 0.45, 0.0) * alive).mean(-1)  # keep right (-y) to pass
        x_end = np.minimum(x[..., -1], GOAL_X + 0.5)
        cost -= 4.0 * (x_end - x0)  # progress
        cost += 0.5 * (1.0 - np.cos(th[..., -1]))  # face the goal
        cost += 0.4 * np.abs(self.v_cmd[None] - v0) + 0.15 * np.abs(self.w_cmd[None] - w0)  # smooth
        best = cost.argmin(-1)
        rows = np.arange(s.shape[0])
        v1, w1 = v[rows, best, 0], w[rows, best, 0]
        return np.stack([v1 / V_MAX, (w1 / W_MAX + 1.0) / 2.0], -1).clip(0.0, 1.0)

    def __call__(self, oracle_state):
        s, is_torch = _to_numpy(oracle_state)
        if s.ndim == 0 or s.shape[-1] != ORACLE_STATE_DIM:
            raise ValueError(
                f"the navigation oracle reads the privileged oracle_state ({ORACLE_STATE_DIM} features), got shape "
                f"{tuple(s.shape)} (the sensor observation? give oracle_key='oracle_state')"
            )
        batch = s.shape[:-1]
        a = self.plan(s.reshape(-1, s.shape[-1])).reshape(*batch, 2)
        if is_torch:
            import torch

            return torch.as_tensor(a, dtype=torch.float32, device=oracle_state.device)
        return a.astype(np.float32)


navigation_oracle = NavigationOracle()


imminent_danger = ImminentDanger()
