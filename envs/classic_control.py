"""Scripted oracles for gymnasium control tasks that are not in the paper (benchmark tasks).

- ``pendulum_oracle`` for ``Pendulum-v1`` (observation ``[cos th, sin th, th_dot]``, torque in [-2, 2]):
  energy pumping far from upright, a PD law near it.
- ``mountain_car_oracle`` for ``MountainCarContinuous-v0`` (observation ``[position, velocity]``, force in
  [-1, 1]): push along the velocity (bang-bang energy pumping), so the car swings up to the flag.
- ``lunar_lander_oracle`` for ``LunarLanderContinuous-v3`` (needs ``box2d``, extra ``[recipes]``): two PD
  loops, attitude toward a tilt that brings the lander over the pad, and throttle toward a glide height
  that shrinks with the distance to the pad.

Both are batched (``[*B, d] -> [*B, k]``) and hand back the caller's type (numpy or torch); no torchrl.
Their test returns over 20 seeds are in ``benchmarks/results/label_efficiency/oracles.md``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pendulum_oracle", "mountain_car_oracle", "lunar_lander_oracle"]

# Pendulum-v1's dynamics: th_ddot = 3 g / (2 l) sin th + 3 / (m l^2) u with g = 10, m = l = 1
_PEND_GRAVITY, _PEND_GAIN, _PEND_MAX_TORQUE = 15.0, 3.0, 2.0


def check_width(oracle: str, obs, width: int, what: str) -> None:
    """A shipped oracle answers only the observations it was written for: a wrong width is refused, not answered
    with finite actions that would pass as labels."""
    shape = np.shape(obs)
    if len(shape) == 0 or shape[-1] != width:
        raise ValueError(f"{oracle} expects {what} ({width} features), got an observation of shape {tuple(shape)}")


def _as_numpy(observation):
    try:
        import torch  # only to hand back the caller's type
    except ImportError:  # pragma: no cover
        torch = None
    is_torch = torch is not None and isinstance(observation, torch.Tensor)
    obs = observation.detach().cpu().double().numpy() if is_torch else np.asarray(observation, dtype=np.float64)

    def back(action):
        if is_torch:
            return torch.as_tensor(action, dtype=observation.dtype, device=observation.device)
        return action.astype(np.float32)

    return obs, back


def pendulum_oracle(observation, energy_gain: float = 0.5, kp: float = 10.0, kd: float = 2.0, capture: float = 0.6):
    """Swing up and balance: ``u = energy_gain (E* - E) th_dot`` (clipped), and ``u = -kp th - kd th_dot``
    once ``|th| < capture``. ``E = th_dot^2 / 2 + 15 cos th`` is the pendulum's energy; upright at rest
    ``E* = 15``, and ``dE/dt = 3 u th_dot``, so the pumping law drives E to E*."""
    obs, back = _as_numpy(observation)
    check_width("pendulum_oracle", obs, 3, "Pendulum-v1's cos, sin and angular velocity")
    c, s, w = obs[..., 0], obs[..., 1], obs[..., 2]
    th = np.arctan2(s, c)
    energy = 0.5 * w * w + _PEND_GRAVITY * c
    pump = energy_gain * (_PEND_GRAVITY - energy) * w
    balance = -kp * th - kd * w
    u = np.where(np.abs(th) < capture, balance, pump)
    return back(np.clip(u, -_PEND_MAX_TORQUE, _PEND_MAX_TORQUE)[..., None])


def mountain_car_oracle(observation):
    """Full force along the velocity (to the right at rest): each swing adds energy until the car
    reaches the flag at x = 0.45."""
    obs, back = _as_numpy(observation)
    check_width("mountain_car_oracle", obs, 2, "MountainCarContinuous-v0's position and velocity")
    v = obs[..., 1]
    return back(np.where(v >= 0.0, 1.0, -1.0)[..., None])


def lunar_lander_oracle(observation):
    """PD lander: tilt target ``clip(0.5 x + vx, +-0.4)`` (lean toward the pad, damp drift), glide height
    ``0.55 |x|``; lateral command ``-20 [(tilt - angle) / 2 - angular_velocity]``, main command
    ``20 [(height - y) / 2 - vy / 2] - 1``; once a leg touches, only the descent is damped."""
    obs, back = _as_numpy(observation)
    check_width("lunar_lander_oracle", obs, 8, "LunarLanderContinuous-v3's state")
    x, y, vx, vy, ang, w = (obs[..., i] for i in range(6))
    legs = (obs[..., 6] > 0.5) | (obs[..., 7] > 0.5)
    tilt = np.clip(0.5 * x + vx, -0.4, 0.4)
    turn = np.where(legs, 0.0, 0.5 * (tilt - ang) - w)
    lift = np.where(legs, -0.5 * vy, 0.5 * (0.55 * np.abs(x) - y) - 0.5 * vy)
    action = np.stack([20.0 * lift - 1.0, -20.0 * turn], axis=-1)
    return back(np.clip(action, -1.0, 1.0))


def panda_reach_oracle(observation, gain: float = 10.0):
    """panda-gym's ``PandaReach-v3`` behind gymnasium's ``FlattenObservation`` (keys in sorted order:
    achieved_goal 0:3, desired_goal 3:6, observation 6:12): move the end effector straight at the goal,
    ``a = clip(gain (desired - achieved), -1, 1)`` (the env moves it 0.05 per unit of action)."""
    obs, back = _as_numpy(observation)
    check_width("panda_reach_oracle", obs, 12, "PandaReach-v3's flattened features")
    return back(np.clip(gain * (obs[..., 3:6] - obs[..., 0:3]), -1.0, 1.0))
