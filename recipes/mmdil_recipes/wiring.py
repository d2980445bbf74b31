"""Config -> objects for the recipes (wiring only: envs, oracle, learner, logger)."""

from __future__ import annotations

import functools
import logging
import os
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import GymEnv, GymWrapper, SerialEnv
from torchrl.envs.libs.gym import default_info_dict_reader
from torchrl.record.loggers import get_logger

import mmdil_envs  # noqa: F401  (registers the gymnasium ids)
from torchrl_mmdil.modules import as_module

logging.getLogger("torchrl").setLevel(logging.WARNING)


def _kwargs(node) -> dict:
    return OmegaConf.to_container(node, resolve=True) if node is not None else {}


def _wrappers(env_cfg: DictConfig) -> dict:
    out = {k: env_cfg.get(k, False) for k in ("flatten", "seed_every_reset", "numpy_info")}
    for k, v in out.items():
        if not isinstance(v, bool):
            raise ValueError(f"env.{k} must be true or false, got {v!r}")
    return out


#: the package an env id's ``module:`` prefix imports -> the extra that installs it
EXTRAS = {"panda_gym": "panda", "metaworld": "metaworld", "Box2D": "recipes", "mmdil_envs": "envs"}


def _gym(
    env_id: str, info_keys=(), flatten: bool = False, seed_every_reset: bool = False, numpy_info: bool = False, **kwargs
):
    try:
        return _make_gym(env_id, info_keys, flatten, seed_every_reset, numpy_info, **kwargs)
    except ModuleNotFoundError as e:  # panda_gym:PandaReach-v3 without panda-gym: name the extra
        name = e.name or getattr(e.__cause__, "name", None) or ""  # gymnasium re-raises the import's error
        extra = EXTRAS.get(name.split(".")[0])
        if extra is None:
            raise
        raise ModuleNotFoundError(f"env {env_id!r} needs {name}: pip install 'torchrl-mmdil[{extra}]' ({e})") from e


def _make_gym(
    env_id: str, info_keys=(), flatten: bool = False, seed_every_reset: bool = False, numpy_info: bool = False, **kwargs
):
    """``GymEnv(env_id, **kwargs)``; ``flatten``: a dict observation as one vector (gymnasium's
    ``FlattenObservation``, keys in sorted order); ``seed_every_reset``: every reset seeded from the run's seed
    (``mmdil_envs.SeedEveryReset``, for envs whose unseeded resets draw fresh entropy, e.g. panda-gym);
    ``numpy_info``: Python info values as numpy scalars (``mmdil_envs.NumpyInfo``: torchrl's info reader reads
    ``.dtype``). Any of the three builds ``GymWrapper(<wrappers>(gymnasium.make(env_id, **kwargs)))``."""
    if flatten or seed_every_reset or numpy_info:
        import gymnasium as gym
        from gymnasium.wrappers import FlattenObservation

        from mmdil_envs import NumpyInfo, SeedEveryReset

        base = gym.make(env_id, **kwargs)
        base = NumpyInfo(base) if numpy_info else base
        base = FlattenObservation(base) if flatten else base
        env = GymWrapper(SeedEveryReset(base) if seed_every_reset else base)
    else:
        env = GymEnv(env_id, **kwargs)
    if info_keys:  # e.g. collision / success flags of the wheelchair, into the collected batches
        env.set_info_dict_reader(default_info_dict_reader(list(info_keys)))
    return env


def make_env(env_cfg: DictConfig, method: str | None = None, render: bool = False):
    """The training env: ``GymEnv(id, **train_kwargs)`` (noise off, as in the paper), plus
    ``dagger_kwargs`` for DAgger (the wheelchair's operator cut of runs heading into a collision);
    ``render``: with ``render_mode="rgb_array"`` (a person's window shows its frames)."""
    kwargs = _kwargs(env_cfg.get("train_kwargs"))
    if method == "dagger":
        kwargs.update(_kwargs(env_cfg.get("dagger_kwargs")))
    if render:
        kwargs["render_mode"] = "rgb_array"
    return _gym(env_cfg.id, tuple(env_cfg.get("info_keys") or ()), **_wrappers(env_cfg), **kwargs)


def make_test_env(env_cfg: DictConfig, episodes: int):
    """Test episodes run side by side in a ``SerialEnv`` of ``test_batch`` envs (noise on), or one by one."""
    make = functools.partial(
        _gym,
        env_cfg.id,
        tuple(env_cfg.get("info_keys") or ()),
        **_wrappers(env_cfg),
        **_kwargs(env_cfg.get("test_kwargs")),
    )
    n = max(1, min(int(episodes), int(env_cfg.get("test_batch", 15))))
    return make() if n == 1 else SerialEnv(n, make)


def make_oracle(env_cfg: DictConfig):
    """The oracle: a function of the observation, or (``oracle_key`` set) a TensorDictModule reading
    that key, e.g. the wheelchair's privileged ``oracle_state``."""
    if env_cfg.get("oracle_kwargs") is not None:  # a class: built with them (Meta-World's MetaWorldOracle(task))
        fn = hydra.utils.get_class(env_cfg.oracle)(**_kwargs(env_cfg.oracle_kwargs))
    else:
        fn = hydra.utils.get_method(env_cfg.oracle)
    key = env_cfg.get("oracle_key")
    return as_module(fn, observation_key=key) if key else fn


def make_learner(learner_cfg: DictConfig, max_depth="keep"):
    node = OmegaConf.to_container(learner_cfg, resolve=True)
    if max_depth != "keep":
        node["max_depth"] = max_depth
    return hydra.utils.instantiate(node)


def make_logger(cfg: DictConfig, name: str):
    if not cfg.logger.backend:
        return None
    kwargs = {}
    if (
        cfg.logger.backend == "wandb"
    ):  # offline unless WANDB_MODE says otherwise: no account needed; `wandb sync` uploads
        os.environ.setdefault("WANDB_MODE", "offline")
        kwargs = {"project": "torchrl-mmdil"}
    try:
        return get_logger(
            cfg.logger.backend, logger_name=str(Path(cfg.out_dir) / "logs"), experiment_name=name, **kwargs
        )
    except ImportError as e:
        raise ImportError(
            f"logger.backend={cfg.logger.backend} needs its package: pip install 'torchrl-mmdil[loggers]' ({e})"
        ) from e


def setup(cfg: DictConfig) -> None:
    torch.manual_seed(int(cfg.seed))
    torch.set_num_threads(int(cfg.get("threads", 1)))  # tiny tensors: threads cost more than they give


def print_table(
    rows,
    columns=(
        "iteration",
        "queries",
        "labels",
        "interventions",
        "cumulative_labels",
        "num_experts",
        "test_reward_mean",
        "test_reward_std",
    ),
) -> None:
    if rows and "test_reward_mean" not in rows[0]:  # assisted test runs: the intervention ratio instead
        columns = tuple(c for c in columns if not c.startswith("test_reward")) + (
            "intervention_ratio_mean",
            "test_collision",
        )
    print(" ".join(f"{c:>17}" for c in columns))
    for r in rows:
        print(
            " ".join(
                f"{r[c]:>17.3f}"
                if isinstance(r[c], float) and c.startswith("intervention")
                else f"{r[c]:>17.1f}"
                if isinstance(r[c], float)
                else f"{r[c]!s:>17}"
                for c in columns
            )
        )


def make_human(cfg: DictConfig, env):
    """A person as the oracle (``oracle=human``): ``HumanOracle`` on the env's frames, with the env's keymap
    and control rate; ``human.input=scripted`` lets the env's scripted oracle play the person (dry runs)."""
    from torchrl_mmdil.human import HumanOracle, ScriptedInput

    spec = env.action_spec
    low, high = spec.space.low.numpy(), spec.space.high.numpy()
    h = cfg.human
    inp = h.input
    key = "observation"
    if inp == "scripted":  # the scripted oracle reads what it always reads (the wheelchair's: the true poses)
        fn = hydra.utils.get_method(cfg.env.oracle)
        key = cfg.env.get("oracle_key") or key
        inp = ScriptedInput(lambda obs: np.asarray(fn(obs[None]))[0], low, high)
    return HumanOracle(
        low,
        high,
        render=_live_render(env._env),
        input=inp,
        keymap=h.keymap or cfg.env.get("keymap", "car"),
        control_hz=float(cfg.env.get("control_hz", 10.0)),
        realtime=bool(h.realtime),
        cue=bool(h.cue),
        observation_key=key,
    )


def _live_render(gym_env):
    """The env's frame for the person's window; the wheelchair's with the path driven since the last reset."""
    base = gym_env.unwrapped
    if not isinstance(base, mmdil_envs.WheelchairEnv):  # the car: its gauges
        return gym_env.render
    path = []

    def render():
        pose = (float(base.x), float(base.y))
        if path and abs(pose[0] - path[-1][0]) + abs(pose[1] - path[-1][1]) > 1.0:  # a reset: a new run
            path.clear()
        path.append(pose)
        return base.render(path=np.asarray(path))

    return render
