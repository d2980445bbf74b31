"""Meta-World manipulation tasks (Yu et al. 2019; ``metaworld`` 3.1 on MuJoCo) with their own scripted experts.

Nothing of Meta-World is copied: the env is ``gymnasium.make("Meta-World/MT1", env_name=task, seed=seed)``
and the oracle is the task's scripted policy from ``metaworld.policies.ENV_POLICY_MAP``, which reads only the
39-D observation. What this module adds:

- :func:`make_metaworld` (registered as ``mmdil/MetaWorld-v0``, ``task=`` names the task, so
  ``torchrl.envs.GymEnv("mmdil/MetaWorld-v0", task="reach-v3")`` works): the MT1 env cut at ``horizon``
  steps, and, with ``success_ends=True`` (default), an episode *terminates* at its first ``info["success"]``
  (the task is done; without it the arm would idle to the horizon). Observations stay float64, as
  Meta-World gives them.
- :class:`MetaWorldOracle`: the scripted policy as an oracle of our contract, batched ``[n, 39] -> [n, 4]``
  float32 (each row answered by the policy's ``get_action``, clipped to the action bounds [-1, 1];
  deterministic: the policies have no randomness).

``metaworld`` and ``mujoco`` come with the ``[metaworld]`` extra (CPU only, headless).
"""

from __future__ import annotations

import numbers
import warnings

import gymnasium as gym
import numpy as np

from .wrappers import numpy_info

__all__ = ["make_metaworld", "MetaWorldOracle", "SuccessEnds", "TASKS", "HORIZON"]

#: the benchmark's tasks (each expert succeeds from reset(seed=s) within ~50-100 steps)
TASKS = ("reach-v3", "push-v3", "drawer-close-v3", "button-press-v3", "window-open-v3")
#: the benchmark's episode cut
HORIZON = 150


def _metaworld():
    try:
        import metaworld  # noqa: F401  (registers Meta-World/MT1 with gymnasium)
        from metaworld.policies import ENV_POLICY_MAP
    except ImportError as e:
        raise ImportError(
            f"the Meta-World tasks need metaworld and mujoco: pip install 'torchrl-mmdil[metaworld]' ({e})"
        ) from e
    return ENV_POLICY_MAP


class SuccessEnds(gym.Wrapper):
    """Terminate an episode at its first step with ``info["success"]``, give the info values as numpy scalars
    (what ``torchrl``'s ``default_info_dict_reader(["success"])`` reads), and make ``reset(seed=s)`` seed the
    episode as gymnasium's contract says.

    Meta-World 3.1's ``reset`` ignores its ``seed`` ("use seed() instead"), and unless ``seeded_rand_vec`` is set
    it draws the object and goal positions from the *global* ``numpy.random``: without this wrapper every run's
    episodes depended on whatever had used the global generator before (two forked benchmark workers drew the
    same episodes for different seeds). Here the env draws them from its own generator
    (``seeded_rand_vec = True``), which ``reset(seed=s)`` re-seeds (``unwrapped.seed(s)``); an unseeded reset
    continues that stream."""

    def __init__(self, env: gym.Env, ends: bool = True) -> None:
        super().__init__(env)
        self.ends = bool(ends)
        self.env.unwrapped.seeded_rand_vec = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.env.unwrapped.seed(int(seed))
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, numpy_info(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = bool(terminated or (self.ends and float(info.get("success", 0.0)) >= 1.0))
        return obs, reward, done, truncated, numpy_info(info)


def make_metaworld(
    task: str = "reach-v3", seed: int = 0, horizon: int = HORIZON, success_ends: bool = True, **kwargs
) -> gym.Env:
    """``gym.make("Meta-World/MT1", env_name=task, seed=seed, max_episode_steps=horizon)`` in :class:`SuccessEnds`
    (``success_ends=False``: the episode runs to the horizon, the info still numpy)."""
    policies = _metaworld()
    if task not in policies:
        raise ValueError(f"task must be a Meta-World task with a scripted policy, got {task!r}; e.g. {TASKS}")
    if not (isinstance(horizon, numbers.Integral) and not isinstance(horizon, (bool, np.bool_)) and horizon >= 1):
        raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")  # numpy integers are integers too
    if not (isinstance(seed, numbers.Integral) and not isinstance(seed, (bool, np.bool_))):
        raise ValueError(f"seed must be an int, got {seed!r}")  # 1.5 was truncated to 1
    horizon, seed = int(horizon), int(seed)
    # gymnasium's passive checker warns on the first reset and step that the observation is outside Meta-World's
    # declared observation space (its bounds are narrower than what its own tasks reach): nothing a user can act on
    kwargs.setdefault("disable_env_checker", True)
    env = gym.make("Meta-World/MT1", env_name=task, seed=int(seed), max_episode_steps=horizon, **kwargs)
    return SuccessEnds(env, ends=success_ends)


class MetaWorldOracle:
    """The task's scripted Meta-World policy as a batched oracle: ``[*B, 39]`` observations -> ``[*B, 4]`` float32.

    Example:
        >>> import torch  # doctest: +SKIP
        >>> oracle = MetaWorldOracle("reach-v3")  # doctest: +SKIP
        >>> oracle(torch.zeros(3, 39)).shape  # doctest: +SKIP
        torch.Size([3, 4])
    """

    def __init__(self, task: str) -> None:
        policies = _metaworld()
        if task not in policies:
            raise ValueError(f"task must be a Meta-World task with a scripted policy, got {task!r}; e.g. {TASKS}")
        self.task = task
        self.policy = policies[task]()
        self.__name__ = f"metaworld_oracle[{task}]"

    def fingerprint(self) -> dict:
        """What a checkpoint records of this oracle: the task (its scripted policy is Meta-World's)."""
        return {"task": self.task}

    def __call__(self, observation):
        import torch

        obs = torch.as_tensor(observation)
        if obs.ndim == 0 or obs.shape[-1] != 39:
            raise ValueError(
                f"{self!r} expects Meta-World's 39 features, got an observation of shape {tuple(obs.shape)}"
            )
        rows = obs.reshape(-1, obs.shape[-1]).detach().cpu().double().numpy()
        # the scripted policies answer one observation at a time (numpy); each row is that answer
        with warnings.catch_warnings():  # "Constant(s) may be too high": the policies' own note that the env clips
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high", category=UserWarning)
            actions = np.stack([self.policy.get_action(row) for row in rows]) if rows.shape[0] else np.zeros((0, 4))
        actions = np.clip(actions, -1.0, 1.0).astype(np.float32)
        return torch.from_numpy(actions).reshape(*obs.shape[:-1], actions.shape[-1]).to(obs.device)

    def __repr__(self) -> str:
        return f"MetaWorldOracle({self.task!r})"
