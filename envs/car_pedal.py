"""Car velocity control with continuous pedals (TEXPLORE ``RobotCarVel``, task car2to7) and its oracle.

Specification: ``docs/environments.md``. Observation order (the source's, not the paper's):
``[target_velocity, velocity, throttle_target, brake_target]``; action ``[throttle, brake]`` in
``[0, 0.4] x [0, 1]``. One step, in the source's order: reward on the old velocity, pedals <- targets
(optional brake lag), velocity update, targets <- action (so an action acts one step later).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["CarPedalEnv", "car_oracle", "HZ", "G", "MAX_THROTTLE", "MAX_BRAKE", "MAX_VELOCITY"]

HZ = 10.0
G = 9.81
MAX_THROTTLE, MAX_BRAKE, MAX_VELOCITY = 0.4, 1.0, 12.0
_DRAG_OFFSET = 0.01 * 3.1**2  # 0.01 g + 0.01 * 3.1^2 - 0.01 g: with no pedal the car creeps to 3.1 m/s


def _accel(v, throttle, brake, throttle_gain=1.0, brake_gain=1.0):
    return _DRAG_OFFSET + G * throttle_gain * throttle - G * brake_gain * brake - 0.01 * v * v


def exclusive_pedals(throttle, brake):
    """Never both pressed: when both are > 0 the larger relative press wins, the other becomes 0."""
    throttle, brake = np.clip(throttle, 0.0, MAX_THROTTLE), np.clip(brake, 0.0, MAX_BRAKE)
    both = (throttle > 0) & (brake > 0)
    throttle_wins = throttle / MAX_THROTTLE >= brake / MAX_BRAKE
    return np.where(both & ~throttle_wins, 0.0, throttle), np.where(both & throttle_wins, 0.0, brake)


class CarPedalEnv(gym.Env):
    """Drive from 2 m/s to 7 m/s and hold it for T = 100 steps; reward -10 |v - v_target|.

    Args:
        lag: second-order brake actuator (the source's ``lag`` option).
        velocity_noise_std: Gaussian noise added to v after each update (test-time "wind"; default 0).
        gain_noise: per-episode factors U[1-g, 1+g] on the throttle and brake gains ("friction"; default 0).
        source_order: True (default) scores the old velocity and delays the action by one step, as the
            source does; False applies the action first and scores the new velocity.
        horizon: episode length (truncation); the task never terminates early.

    Example:
        >>> env = CarPedalEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.step(car_oracle(obs))[1] == -50.0
        ((4,), True)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        lag: bool = False,
        velocity_noise_std: float = 0.0,
        gain_noise: float = 0.0,
        source_order: bool = True,
        horizon: int = 100,
        initial_velocity: float = 2.0,
        target_velocity: float = 7.0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if velocity_noise_std < 0:
            raise ValueError(f"velocity_noise_std must be >= 0, got {velocity_noise_std!r}")
        if not 0 <= gain_noise < 1:
            raise ValueError(f"gain_noise must be in [0, 1), got {gain_noise!r}")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon!r}")
        for name, v in (("initial_velocity", initial_velocity), ("target_velocity", target_velocity)):
            if not 0 <= v <= MAX_VELOCITY:
                raise ValueError(f"{name} must be in [0, {MAX_VELOCITY}], got {v!r}")
        self.lag, self.source_order = bool(lag), bool(source_order)
        self.velocity_noise_std, self.gain_noise = float(velocity_noise_std), float(gain_noise)
        self.horizon = int(horizon)
        self.initial_velocity, self.target_velocity = float(initial_velocity), float(target_velocity)
        self.observation_space = spaces.Box(
            np.zeros(4, np.float32), np.array([MAX_VELOCITY, MAX_VELOCITY, MAX_THROTTLE, MAX_BRAKE], np.float32)
        )
        self.action_space = spaces.Box(np.zeros(2, np.float32), np.array([MAX_THROTTLE, MAX_BRAKE], np.float32))
        self._state_ready = False

    def _obs(self) -> np.ndarray:
        return np.array([self.target_velocity, self.v, self.throttle_target, self.brake_target], np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.v = self.initial_velocity
        self.throttle_target = 0.1 * float(self.np_random.integers(0, 5))
        self.brake_target = 0.0
        self.true_throttle, self.true_brake, self.brake_vel = self.throttle_target, self.brake_target, 0.0
        g = self.gain_noise
        self.throttle_gain = float(self.np_random.uniform(1 - g, 1 + g)) if g > 0 else 1.0
        self.brake_gain = float(self.np_random.uniform(1 - g, 1 + g)) if g > 0 else 1.0
        self.t = 0
        self._state_ready = True
        return self._obs(), {"velocity": self.v}

    def _set_targets(self, action) -> None:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (2,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 2 finite numbers [throttle, brake], got {action!r}")
        thr, brk = exclusive_pedals(action[0], action[1])
        self.throttle_target, self.brake_target = float(thr), float(brk)

    def _update_velocity(self) -> None:
        if self.lag:
            change = self.brake_vel / HZ
            self.brake_vel += (3.0 * (self.brake_target - self.true_brake) - self.brake_vel) * 3.0 / HZ
            self.true_brake += change
        else:
            self.true_brake = self.brake_target
        self.true_throttle = self.throttle_target
        self.true_brake = min(max(self.true_brake, 0.0), MAX_BRAKE)
        self.true_throttle = min(max(self.true_throttle, 0.0), MAX_THROTTLE)
        v = self.v + _accel(self.v, self.true_throttle, self.true_brake, self.throttle_gain, self.brake_gain) / HZ
        if self.velocity_noise_std > 0:
            v += self.velocity_noise_std * float(self.np_random.normal())
        self.v = min(max(v, 0.0), MAX_VELOCITY)

    def step(self, action):
        if not self._state_ready:
            raise RuntimeError("call reset() before step()")
        if self.source_order:
            reward = -10.0 * abs(self.v - self.target_velocity)
            self._update_velocity()
            self._set_targets(action)
        else:
            self._set_targets(action)
            self._update_velocity()
            reward = -10.0 * abs(self.v - self.target_velocity)
        self.t += 1
        return self._obs(), float(reward), False, self.t >= self.horizon, {"velocity": self.v}

    def render(self):
        """Gauges as an RGB image ``[240, 320, 3]``: the speed (bar, 0 to 12 m/s) with the target as a red
        line, and the two pedal targets (throttle green, brake red) as bars scaled to their ranges."""
        if self.render_mode != "rgb_array":
            return None
        H, W = 240, 320
        img = np.full((H, W, 3), 245, np.uint8)

        def bar(y0, y1, frac, colour):  # a horizontal gauge: frame, then the filled fraction
            img[y0:y1, 20:300] = 215
            img[y0:y1, 20 : 20 + int(round(280 * min(max(frac, 0.0), 1.0)))] = colour

        v = getattr(self, "v", self.initial_velocity)
        bar(30, 90, v / MAX_VELOCITY, (70, 110, 200))
        xt = 20 + int(round(280 * self.target_velocity / MAX_VELOCITY))
        img[22:98, max(xt - 2, 0) : xt + 2] = (220, 40, 40)  # the target speed
        for k in range(0, int(MAX_VELOCITY) + 1, 2):  # ticks every 2 m/s
            x = 20 + int(round(280 * k / MAX_VELOCITY))
            img[90:100, x : x + 1] = 60
        bar(130, 165, getattr(self, "throttle_target", 0.0) / MAX_THROTTLE, (60, 170, 80))
        bar(185, 220, getattr(self, "brake_target", 0.0) / MAX_BRAKE, (200, 60, 60))
        return img


def car_oracle(observation):
    """Dead-beat control on the nominal model, batched: ``[*B, 4] -> [*B, 2]`` (numpy or torch in, same out).

    Predicts v_{t+1} from the pedal targets already set, then presses what brings v_{t+2} to the target.
    """
    try:
        import torch  # only to hand back the caller's type; the env itself does not need torch
    except ImportError:  # pragma: no cover
        torch = None
    is_torch = torch is not None and isinstance(observation, torch.Tensor)
    obs = observation.detach().cpu().double().numpy() if is_torch else np.asarray(observation, dtype=np.float64)
    if obs.ndim == 0 or obs.shape[-1] != 4:
        raise ValueError(
            f"car_oracle expects the car's 4 features (target speed, speed, throttle, brake), got shape {obs.shape}"
        )
    vt, v, thr, brk = obs[..., 0], obs[..., 1], obs[..., 2], obs[..., 3]
    v1 = np.clip(v + _accel(v, thr, brk) / HZ, 0.0, MAX_VELOCITY)
    p = ((vt - v1) * HZ - 0.01 * (3.1**2 - v1 * v1)) / G
    action = np.stack(
        [np.where(p >= 0, np.minimum(p, MAX_THROTTLE), 0.0), np.where(p < 0, np.minimum(-p, MAX_BRAKE), 0.0)], axis=-1
    )
    if is_torch:
        return torch.as_tensor(action, dtype=observation.dtype, device=observation.device)
    return action.astype(np.float32)
