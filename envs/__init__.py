"""Environments of the MMD-IL paper as gymnasium envs (package ``mmdil_envs``; no torchrl import).

Registered ids: ``mmdil/CarPedal-v0``. Reach them from TorchRL with ``GymEnv("mmdil/CarPedal-v0")``
after ``import mmdil_envs``.
"""

import gymnasium as gym

from .car_pedal import CarPedalEnv, car_oracle

__all__ = ["CarPedalEnv", "car_oracle"]

if "mmdil/CarPedal-v0" not in gym.registry:
    gym.register(id="mmdil/CarPedal-v0", entry_point="mmdil_envs.car_pedal:CarPedalEnv")
