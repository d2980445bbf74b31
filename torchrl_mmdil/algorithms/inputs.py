"""What a loop checks of its arguments before the oracle is asked anything: the env and its keys, the
collection backend, the gate, the learner's keys, a monitor, demonstrations (D_0 given as pairs or a dataset),
``train``'s own arguments."""

from __future__ import annotations

import copy

import torch
from tensordict import NestedKey, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from .._checks import check_int, is_integer
from ..collection import Backend, ProcessWorkers, undeclared_keys
from ..distributed import RayRounds, RayWorkers
from ..intervention import OracleGate
from ..modules import callable_name
from ..session import check_loggable

__all__ = [
    "LOOP_ARGUMENTS",
    "loop_arguments",
    "check_demonstrations",
    "check_env_keys",
    "check_module_keys",
    "check_monitor",
    "choose_backend",
    "check_gate",
    "check_given_gate",
    "check_train_arguments",
    "options_set",
    "env_from",
    "with_keys",
]


#: the arguments a method passes on to the loop as it was given them (its own signature lists them for its users)
LOOP_ARGUMENTS = ("env", "oracle", "frames_per_iteration", "observation_key", "action_key", "seed", "progress")
LOOP_ARGUMENTS += ("workers", "safety_keys", "monitor", "backend")


def loop_arguments(given: dict) -> dict:
    """The loop's own arguments (:data:`LOOP_ARGUMENTS`) from a method's ``locals()``."""
    return {name: given[name] for name in LOOP_ARGUMENTS}


def with_keys(learner, observation_key: NestedKey, action_key: NestedKey):
    """The learner, given the loop's keys: a learner with ``observation_key`` / ``action_key`` attributes
    (``DecisionTreeLearner``, ``MLPLearner``) that differ is copied with the loop's (the user's object is
    left alone); any learner's modules are checked against them at every fit."""
    if not hasattr(learner, "fit"):
        raise ValueError(f"learner must have a fit(data) method, got {learner!r}")
    check = getattr(learner, "check_keys", None)
    if callable(check):  # a learner whose actor is built with keys of its own (LossLearner) says if they fit
        check(observation_key, action_key)
    if not (hasattr(learner, "observation_key") and hasattr(learner, "action_key")):
        return learner
    if (unravel_key(learner.observation_key), unravel_key(learner.action_key)) == (
        unravel_key(observation_key),
        unravel_key(action_key),
    ):
        return learner
    learner = copy.copy(learner)
    learner.observation_key, learner.action_key = observation_key, action_key
    return learner


def choose_backend(env, workers, backend) -> Backend | None:
    """The collection backend ``backend=`` gives, or the one ``workers=`` names (its shorthand): 1 this process
    (None: the loop's ``InProcess``), an int > 1 local processes (``ProcessWorkers``), a ``RayWorkers`` of n > 1 Ray
    workers (``RayRounds``); these build their envs from ``env``, which must then be a callable making one."""
    if backend is not None:
        if workers != 1:
            raise ValueError(f"give workers= or backend=, not both (got workers={workers!r} and backend={backend!r})")
        missing = [m for m in ("batch", "probe", "close", "streams", "workers") if not hasattr(backend, m)]
        if missing or not (is_integer(backend.workers) and backend.workers >= 1):
            raise ValueError(
                "backend must be a collection backend (torchrl_mmdil.collection.InProcess, ProcessWorkers, "
                f"torchrl_mmdil.distributed.RayRounds or one with batch, probe, close, streams and workers >= 1), "
                f"got {backend!r}" + (f" (it has no {missing})" if missing else "")
            )
        return backend
    n = workers.n if isinstance(workers, RayWorkers) else workers
    if not (is_integer(n) and n >= 1):
        raise ValueError(f"workers must be an int >= 1 or a RayWorkers, got {workers!r}")
    if n == 1:
        return None
    if isinstance(env, EnvBase) or not callable(env):
        raise ValueError(
            f"workers > 1 needs env as a callable making one env (each worker builds its own), got {type(env).__name__}"
        )
    return RayRounds(env, workers) if isinstance(workers, RayWorkers) else ProcessWorkers(env, int(n))


def env_from(env) -> EnvBase:
    if isinstance(env, EnvBase):
        return env
    if callable(env):
        return env()
    raise ValueError(f"env must be a torchrl EnvBase or a callable returning one, got {env!r}")


def check_monitor(monitor, loop) -> None:
    """A ``monitor`` the loop can run: a TensorDictModule with declared outputs, for a loop with learner-driven
    steps to watch, in this process (refused here, not after a person has driven D_0)."""
    if monitor is not None and not isinstance(monitor, TensorDictModuleBase):
        raise ValueError(f"monitor must be a TensorDictModule (e.g. HumanOracle.monitor()) or None, got {monitor!r}")
    if monitor is not None and not loop.watches:
        raise ValueError(f"monitor: {loop.name} has the oracle drive every step, there is no learner's step to watch")
    if monitor is not None and loop.workers > 1:  # refused here, not after a person has driven D_0
        raise ValueError("monitor (a person's window) runs in this process: use workers=1 with a monitor")
    undeclared = [] if monitor is None else undeclared_keys(loop.env, monitor.out_keys, [monitor])
    if undeclared:  # found before D_0: the chain is built at iteration 1, after the oracle drove D_0
        raise ValueError(
            f"monitor writes {undeclared}, whose shapes and dtypes it does not declare: give it a spec "
            "(a torchrl Composite with those keys)"
        )


def check_module_keys(module, learner, observation_key: NestedKey, action_key: NestedKey) -> None:
    """A learner's fit reads the loop's observation key and writes its action key (a module that does not is
    refused, naming the learner)."""
    if isinstance(module, TensorDictModuleBase):
        keys = (
            ("observation_key", observation_key, module.in_keys),
            ("action_key", action_key, module.out_keys),
        )
        for name, key, have in keys:
            if unravel_key(key) not in [unravel_key(k) for k in have]:
                raise ValueError(
                    f"the learner {type(learner).__name__} returned a module with in_keys="
                    f"{list(module.in_keys)}, out_keys={list(module.out_keys)}: it does not use the "
                    f"loop's {name}={key!r}; give the learner the loop's keys"
                )


def check_env_keys(env: EnvBase, observation_key: NestedKey, action_key: NestedKey) -> None:
    """The env has the loop's observation and action keys, each with a feature dimension (checked when
    ``train`` starts)."""
    for name, key, spec in (
        ("observation", observation_key, env.full_observation_spec),
        ("action", action_key, env.full_action_spec),
    ):
        if key not in spec.keys(include_nested=True):
            raise ValueError(
                f"the env has no {name} key {key!r} ({name}_key); its {name} keys: {list(spec.keys(True, True))}"
            )
        if len(spec[key].shape) <= len(env.batch_size):
            raise ValueError(
                f"the env's {name} {key!r} has shape {tuple(spec[key].shape)}: no feature dimension "
                f"(a scalar {name}); give it one, e.g. torchrl's UnsqueezeTransform(-1)"
            )


def check_demonstrations(demo, env: EnvBase, observation_key: NestedKey, action_key: NestedKey) -> TensorDictBase:
    """Demonstrations and env agree on the observation and action widths, with one clear message; returns
    them with the env's floating dtypes (a float64 numpy demonstration for a float32 env is cast)."""
    if not isinstance(demo, TensorDictBase):
        from ..export import demonstrations_from, is_dataset

        if not is_dataset(demo):
            raise ValueError(
                "demonstrations must be a TensorDict of (observation, action) pairs, a LeRobot or a Minari dataset (the "
                f"object or its directory), got {type(demo).__name__}"
            )
        demo = demonstrations_from(demo, observation_key, action_key)
    for name, key, spec in (
        ("observation", observation_key, env.full_observation_spec),
        ("action", action_key, env.full_action_spec),
    ):
        if key not in demo.keys(include_nested=True):
            raise ValueError(f"demonstrations have no {name} key {key!r}; keys: {list(demo.keys(True, True))}")
        want = spec[key].shape[-1:]
        got = demo.get(key).shape[-1:]
        if want != got:
            raise ValueError(f"demonstrations' {name} {key!r} has width {tuple(got)}, the env's is {tuple(want)}")
        if not demo.get(key).is_floating_point():
            raise ValueError(f"demonstrations' {name} {key!r} has dtype {demo.get(key).dtype}; expected floating point")
        if not torch.isfinite(demo.get(key)).all():
            raise ValueError(f"demonstrations' {name} {key!r} contain NaN or infinite values")
    if demo.batch_size.numel() == 0:
        raise ValueError("demonstrations are empty: D_0 needs at least one (observation, action) pair")
    out = demo.select(observation_key, action_key).reshape(-1)
    for key, spec in (
        (observation_key, env.full_observation_spec),
        (action_key, env.full_action_spec),
    ):
        dtype = spec[key].dtype
        if dtype.is_floating_point and out.get(key).dtype != dtype:
            out.set(key, out.get(key).to(dtype))
    return out


def check_train_arguments(
    loop, iterations, label_budget, demonstration_frames, checkpoint_dir, keep_partial, on_iteration, record_steps
) -> tuple[int, int | None, int | None]:
    """``InteractiveLoop.train``'s arguments, and the env's keys, before anything is asked of the oracle:
    ``(iterations, label_budget, demonstration_frames)`` as ints (or None)."""
    if on_iteration is not None and not callable(on_iteration):
        raise ValueError(f"on_iteration must be a callable or None, got {on_iteration!r}")
    iterations = check_int("iterations", iterations, 0)
    label_budget = check_int("label_budget", label_budget, 1, allow_none=True)
    if not isinstance(keep_partial, bool):
        raise ValueError(f"keep_partial must be True or False, got {keep_partial!r}")
    if not isinstance(record_steps, bool):
        raise ValueError(f"record_steps must be True or False, got {record_steps!r}")
    if record_steps and checkpoint_dir is None:
        raise ValueError("record_steps=True keeps the steps in checkpoint_dir: give one")
    if record_steps:
        check_loggable(loop.env, loop.safety_keys)
    check_env_keys(loop.env, loop.observation_key, loop.action_key)
    demonstration_frames = check_int("demonstration_frames", demonstration_frames, 1, allow_none=True)
    return int(iterations), label_budget, demonstration_frames


def check_gate(gate, loop) -> None:
    """A loop's ``gate``: None (the oracle drives every step) or an ``OracleGate`` built with the loop's oracle and
    keys (it drives D_0; the gate asks it in every iteration)."""
    if gate is None:
        return
    if not isinstance(gate, OracleGate):
        raise ValueError(
            f"gate must be an OracleGate (OracleIntervention, NoveltyGate, DAggerMixture) or None, got {gate!r}"
        )
    for name, mine, theirs in (
        ("observation_key", loop.observation_key, gate.observation_key),
        ("action_key", loop.action_key, gate.action_key),
    ):
        if unravel_key(mine) != unravel_key(theirs):
            raise ValueError(f"gate reads {name}={theirs!r}, the loop's {name} is {mine!r}")
    if not gate.asks(loop.oracle):
        theirs, mine = gate.oracle_name, callable_name(loop.oracle)
        which = (
            f"gate asks a {theirs} that is not the loop's oracle (two oracles of one name)"
            if theirs == mine
            else f"gate asks {theirs}, the loop's oracle is {mine}"
        )
        raise ValueError(
            f"{which}: build the gate with the loop's oracle itself (it drives D_0; the gate asks it in every "
            "iteration)"
        )


def check_given_gate(gate, kind: type, loop, options: dict) -> None:
    """``gate=``: a gate of the method's ``kind``, with none of the gate's own options given to the method as well
    (``options``: those the caller set, name -> value)."""
    if not isinstance(gate, kind):
        raise ValueError(f"gate must be a {kind.__name__} for {loop.name}, got {type(gate).__name__}")
    if options:
        raise ValueError(
            f"gate= is given, and so are {sorted(options)}: they are the gate's options; set them on the gate"
        )


def options_set(options: dict, **with_defaults) -> dict:
    """The gate options a caller set: those not None, and those (value, default) that differ from the default."""
    out = {k: v for k, v in options.items() if v is not None}
    out.update({k: v for k, (v, default) in with_defaults.items() if v != default})
    return out
