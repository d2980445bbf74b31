"""Environments of the MMD-IL paper as gymnasium envs (package ``mmdil_envs``; no torchrl import).

Registered ids: ``mmdil/CarPedal-v0``, ``mmdil/WheelchairStatic-v0``, ``mmdil/WheelchairPedestrian-v0``.
Scripted oracles for gymnasium's ``Pendulum-v1``, ``MountainCarContinuous-v0`` and
``LunarLanderContinuous-v3`` (benchmark tasks not in the paper): ``pendulum_oracle``,
``mountain_car_oracle``, ``lunar_lander_oracle``. Meta-World tasks with their own scripted experts:
``mmdil/MetaWorld-v0`` (``task="reach-v3"``, ...) and ``MetaWorldOracle(task)`` (the ``[metaworld]`` extra).
``panda_reach_oracle`` for panda-gym's ``PandaReach-v3`` (flattened), and ``SeedEveryReset``: a wrapper that seeds
every reset, for envs (panda-gym) whose unseeded resets draw fresh entropy. Reach the ids from TorchRL with ``GymEnv("mmdil/CarPedal-v0")`` after ``import mmdil_envs``. pybullet is
imported only when a wheelchair env is built.
"""

try:
    import gymnasium as gym
except ImportError as e:  # the envs are an extra of the plugin
    raise ImportError(
        f"mmdil_envs needs gymnasium (and pybullet for the wheelchair): pip install 'torchrl-mmdil[envs]' ({e})"
    ) from e

from .car_pedal import CarPedalEnv, car_oracle
from .classic_control import lunar_lander_oracle, mountain_car_oracle, panda_reach_oracle, pendulum_oracle
from .metaworld import MetaWorldOracle, make_metaworld
from .navigation_oracle import ImminentDanger, NavigationOracle, imminent_danger, navigation_oracle
from .wheelchair import WheelchairEnv
from .wrappers import NumpyInfo, SeedEveryReset

__all__ = [
    "CarPedalEnv",
    "car_oracle",
    "pendulum_oracle",
    "mountain_car_oracle",
    "lunar_lander_oracle",
    "WheelchairEnv",
    "NavigationOracle",
    "navigation_oracle",
    "ImminentDanger",
    "imminent_danger",
    "MetaWorldOracle",
    "make_metaworld",
    "panda_reach_oracle",
    "SeedEveryReset",
    "NumpyInfo",
]

_IDS = {
    "mmdil/CarPedal-v0": ("mmdil_envs.car_pedal:CarPedalEnv", {}),
    "mmdil/WheelchairStatic-v0": ("mmdil_envs.wheelchair:WheelchairEnv", {"variant": "static"}),
    "mmdil/WheelchairPedestrian-v0": ("mmdil_envs.wheelchair:WheelchairEnv", {"variant": "pedestrian"}),
    # Meta-World's MT1 task (task=...), cut at 150 steps, ending at success; needs the [metaworld] extra
    "mmdil/MetaWorld-v0": ("mmdil_envs.metaworld:make_metaworld", {}),
}
for _id, (_entry, _kwargs) in _IDS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, kwargs=_kwargs)
