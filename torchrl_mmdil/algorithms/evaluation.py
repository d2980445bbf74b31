"""Testing a policy: ``evaluate`` runs it for a number of episodes on given seeds and returns each episode's
return (and, with ``details=True``, length, success and failure flags)."""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import NestedKey
from torchrl.envs import EnvBase

from .._checks import check_flag_keys, check_int
from ..modules import as_module

__all__ = ["evaluate", "SEEDINGS", "SUCCESS_KEYS"]


SEEDINGS = ("reset", "set_seed")


#: info keys read as an episode's success flag (the first the rollout has), as gymnasium envs report it
SUCCESS_KEYS = ("is_success", "success")


@torch.no_grad()
def evaluate(
    policy: Callable,
    env: EnvBase,
    episodes: int,
    max_steps: int,
    seed: int | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    seeding: str = "reset",
    details: bool = False,
    failure_keys: Sequence[str] = (),
) -> torch.Tensor | dict[str, torch.Tensor]:
    """Undiscounted return of ``episodes`` episodes of at most ``max_steps`` steps -> ``[episodes]``.

    ``seeding="reset"`` (default): episode j starts from the env's own ``reset(seed=seed + j)`` (for a
    gymnasium env: the same initial states as ``gym.make(id).reset(seed=seed + j)``, so the numbers compare
    with another library's on the same seeds). ``seeding="set_seed"``: ``env.set_seed(seed + r * n)`` before
    rollout r of a batched env of n copies (one seeded reset stream; what a ``SerialEnv``/``ParallelEnv``
    supports, and the protocol of the committed benchmark results). An episode ends at its first ``done``:
    nothing after it is counted, and a rollout stops once every env of it is done.

    ``details=True`` returns a dict of ``[episodes]`` tensors instead: ``"return"``, ``"length"`` (steps up to
    and including the first done), ``"success"`` (the env's ``is_success`` / ``success`` flag at any step up
    to the first done; NaN where the env reports none) and, for each of ``failure_keys`` (the env's boolean
    keys, e.g. ``"collision"``; a key the env does not have, or one that is not boolean, is refused), whether it was
    set in the episode.
    """
    episodes, max_steps = check_int("episodes", episodes, 1), check_int("max_steps", max_steps, 1)
    seed = check_int("seed", seed, allow_none=True)
    if seeding not in SEEDINGS:
        raise ValueError(f"seeding must be one of {SEEDINGS}, got {seeding!r}")
    failure_keys = check_flag_keys("failure_keys", failure_keys, env, reserved=("return", "length", "success"))
    policy = as_module(policy, observation_key, action_key)
    per = max(1, env.batch_size.numel())
    if seeding == "reset" and seed is not None and per > 1:
        raise ValueError(
            "seeding='reset' runs one env's reset(seed=...) per episode; for a batched env "
            f"(batch_size={tuple(env.batch_size)}) pass seeding='set_seed'"
        )
    out = {"return": [], "length": [], "success": [], **{k: [] for k in failure_keys}}
    for r in range((int(episodes) + per - 1) // per):
        start = None
        if seed is not None and seeding == "set_seed":
            env.set_seed(int(seed) + r * per)
        elif seed is not None:
            try:
                start = env.reset(seed=int(seed) + r)
            except TypeError as e:
                raise ValueError(f"the env's reset does not take a seed ({e}); pass seeding='set_seed'") from e
        td = env.rollout(
            int(max_steps),
            policy,
            break_when_any_done=False,
            break_when_all_done=True,
            auto_cast_to_device=True,
            auto_reset=start is None,
            tensordict=start,
        )
        td = td.reshape(per, -1) if env.batch_size.numel() else td.reshape(1, -1)
        reward = td.get(("next", "reward")).reshape(per, -1)
        done = td.get(("next", "done")).reshape(per, -1)
        alive = torch.ones_like(done)
        alive[:, 1:] = ~(done.cumsum(-1)[:, :-1].bool())  # steps up to and including the first done
        out["return"].append((reward * alive).sum(-1))
        out["length"].append(alive.sum(-1))
        key = next((("next", k) for k in SUCCESS_KEYS if ("next", k) in td.keys(True)), None)
        out["success"].append(
            torch.full((per,), float("nan"))
            if key is None
            else (td.get(key).reshape(per, -1).bool() & alive).any(-1).float()
        )
        for k in failure_keys:
            flag = td.get(("next", k), None)
            out[k].append(
                torch.zeros(per, dtype=torch.bool) if flag is None else (flag.reshape(per, -1).bool() & alive).any(-1)
            )
    result = {k: torch.cat(v)[: int(episodes)] for k, v in out.items()}
    return result if details else result["return"]
