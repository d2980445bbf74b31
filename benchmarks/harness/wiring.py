"""Config -> objects for the recipes (wiring only: envs, oracle, learner, logger)."""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import GymEnv, SerialEnv
from torchrl.envs.libs.gym import default_info_dict_reader
from torchrl.record.loggers import get_logger

from torchrl_mmdil.algorithms.common import as_module

import mmdil_envs  # noqa: F401  (registers the gymnasium ids)

logging.getLogger("torchrl").setLevel(logging.WARNING)


def _kwargs(node) -> dict:
    return OmegaConf.to_container(node, resolve=True) if node is not None else {}


def _gym(env_id: str, info_keys=(), **kwargs):
    env = GymEnv(env_id, **kwargs)
    if info_keys:  # e.g. collision / success flags of the wheelchair, into the collected batches
        env.set_info_dict_reader(default_info_dict_reader(list(info_keys)))
    return env


def make_env(env_cfg: DictConfig, method: str | None = None):
    """The training env: ``GymEnv(id, **train_kwargs)`` (noise off, as in the paper), plus
    ``dagger_kwargs`` for DAgger (the wheelchair's operator cut of runs heading into a collision)."""
    kwargs = _kwargs(env_cfg.get("train_kwargs"))
    if method == "dagger":
        kwargs.update(_kwargs(env_cfg.get("dagger_kwargs")))
    return _gym(env_cfg.id, tuple(env_cfg.get("info_keys") or ()), **kwargs)


def make_test_env(env_cfg: DictConfig, episodes: int):
    """Test episodes run side by side in a ``SerialEnv`` of ``test_batch`` envs (noise on), or one by one."""
    make = functools.partial(_gym, env_cfg.id, tuple(env_cfg.get("info_keys") or ()), **_kwargs(env_cfg.get("test_kwargs")))
    n = max(1, min(int(episodes), int(env_cfg.get("test_batch", 15))))
    return make() if n == 1 else SerialEnv(n, make)


def make_oracle(env_cfg: DictConfig):
    """The oracle: a function of the observation, or (``oracle_key`` set) a TensorDictModule reading
    that key, e.g. the wheelchair's privileged ``oracle_state``."""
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
    return get_logger(cfg.logger.backend, logger_name=str(Path(cfg.out_dir) / "logs"), experiment_name=name)


def setup(cfg: DictConfig) -> None:
    torch.manual_seed(int(cfg.seed))
    torch.set_num_threads(int(cfg.get("threads", 1)))  # tiny tensors: threads cost more than they give


def print_table(rows, columns=("iteration", "queries", "labels", "interventions", "cumulative_labels",
                               "num_experts", "test_reward_mean", "test_reward_std")) -> None:
    print(" ".join(f"{c:>17}" for c in columns))
    for r in rows:
        print(" ".join(f"{r[c]:>17.1f}" if isinstance(r[c], float) else f"{r[c]!s:>17}" for c in columns))
