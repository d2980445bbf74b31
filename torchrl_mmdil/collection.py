"""Collecting one iteration's batch, behind one protocol (:class:`Backend`) that a loop chooses once:

- :class:`InProcess`: a torchrl ``Collector`` in this process; labels stream to the gate's sink as given;
- :class:`ProcessWorkers`: a ``MultiSyncCollector`` over worker processes, the batch back whole;
- ``distributed.RayRounds``: Ray workers kept for a whole ``train()`` (``distributed`` imports this module,
  not the loops).

Also here: the workers' seeds and a probe that finds a worker that cannot start."""

from __future__ import annotations

import functools
from typing import Callable, Protocol, Sequence

import torch
from tensordict import TensorDictBase, unravel_key
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import Composite, TensorSpec, Unbounded
from torchrl.envs import EnvBase

from ._checks import check_int
from .keys import key_spec

__all__ = [
    "Backend",
    "InProcess",
    "ProcessWorkers",
    "collect",
    "PolicyChain",
    "asks_oracle",
    "chain_spec",
    "check_declared",
    "collect_workers",
    "declares_outputs",
    "undeclared_keys",
    "probe_workers",
    "seeded_env",
    "worker_seeds",
]


class Backend(Protocol):
    """Where a loop's batches come from: ``batch(chain, frames, seed)`` runs ``chain`` (the policy, the gate, the
    oracle) for ``frames`` steps from env seed ``seed``; ``close()`` ends what the backend kept (after each
    ``train``). ``streams``: True if every label reaches the gate's ``label_sink`` the moment it is given (the
    chain runs in this process); False if the batch comes back whole and the loop writes its labels."""

    streams: bool
    #: how many envs collect at once (the loop's frames per iteration must be a multiple of it)
    workers: int

    def batch(self, chain: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase: ...

    def probe(self, oracle: Callable) -> None:
        """Raise ``ValueError`` if a worker cannot start (before the oracle is asked anything)."""

    def close(self) -> None: ...


class InProcess:
    """Collect with a torchrl ``Collector`` on ``env``, in this process (:func:`collect`)."""

    streams = True
    workers = 1

    def __init__(self, env: EnvBase) -> None:
        self.env = env

    def batch(self, chain: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase:
        return collect(self.env, chain, frames, seed)

    def probe(self, oracle: Callable) -> None:
        pass  # the env is built: nothing to start

    def close(self) -> None:
        pass


class ProcessWorkers:
    """Collect over ``workers`` local processes, each with its own env from ``make_env`` (:func:`collect_workers`:
    a ``MultiSyncCollector`` built per batch)."""

    streams = False

    def __init__(self, make_env: Callable, workers: int) -> None:
        self.make_env, self.workers = make_env, check_int("workers", workers, 1)

    def batch(self, chain: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase:
        try:
            return collect_workers(self.make_env, chain, frames, seed, self.workers)
        except RuntimeError as e:  # torchrl reports a dead worker, not its exception
            e.add_note(
                "a worker process failed: its own traceback (e.g. an OracleError) is printed above "
                "(with workers=RayWorkers(n) the worker's exception itself is raised here)"
            )
            raise

    def probe(self, oracle: Callable) -> None:
        probe_workers(self.make_env, oracle)

    def close(self) -> None:
        pass


class PolicyChain(TensorDictSequential):
    """``TensorDictSequential(*modules)`` that declares what it writes: a complete ``spec`` for ``env``.

    A torchrl ``Collector`` (0.15) calls its policy once when it is built, to learn the keys it writes, unless the
    policy has a ``spec`` covering all its ``out_keys`` of which at least one key is not the env's own. In a chain
    with a gate that call would ask the oracle (a person, with a human oracle), count a query and spend the label
    budget; a ``PolicyChain`` with a gate is never called at construction (every gate writes ``("mmdil", ...)``
    keys; so does ``OracleDriver``). Each key's spec, in this order: a module's own ``spec``; the env's action
    spec for the action key(s); the ``("mmdil", ...)`` key table (``torchrl_mmdil.keys``); else what the modules
    before the first one that asks an oracle write on the env's fake tensordict (e.g. a learner's extra outputs:
    those modules are run once here, the oracle is not). A key still undeclared is refused, naming it.

    >>> collector = Collector(env, PolicyChain(env, policy, gate), frames_per_batch=100)  # doctest: +SKIP
    """

    def __init__(self, env: EnvBase, *modules: TensorDictModuleBase) -> None:
        if not isinstance(env, EnvBase):
            raise ValueError(f"env must be the torchrl EnvBase the chain runs on, got {env!r}")
        super().__init__(*modules)
        self.spec = chain_spec(env, self.out_keys, modules)


def asks_oracle(module) -> bool:
    """Whether ``module`` (or a module inside it) asks an oracle when called: a gate or an oracle driver."""
    inner = module.modules() if isinstance(module, torch.nn.Module) else [module]
    return any(getattr(m, "asks_oracle", False) for m in inner)


def _declared(env: EnvBase, key, modules: Sequence) -> TensorSpec | None:
    """A key's spec from a module's own spec, the env's action spec or the ``("mmdil", ...)`` table."""
    for m in modules:
        own = getattr(m, "spec", None)
        if isinstance(own, Composite) and key in own.keys(True) and own[key] is not None:
            return own[key]
    actions = env.full_action_spec
    if key in actions.keys(True):
        return actions[key]
    action_key = next(iter(actions.keys(True, True)), None)
    return None if action_key is None else key_spec(key, actions[action_key], env.batch_size)


def undeclared_keys(env: EnvBase, out_keys: Sequence, modules: Sequence = ()) -> list:
    """The keys of ``out_keys`` whose spec no module, env action spec or key table declares."""
    return [k for k in out_keys if _declared(env, k, modules) is None]


def chain_spec(env: EnvBase, out_keys: Sequence, modules: Sequence[TensorDictModuleBase] = ()) -> Composite:
    """The spec of every key in ``out_keys`` (see :class:`PolicyChain`), batch size ``env.batch_size``."""
    specs = {unravel_key(k): _declared(env, k, modules) for k in out_keys}
    missing = [k for k, v in specs.items() if v is None]
    if missing:  # what the modules before the first oracle write, run once on the env's fake tensordict
        td = env.fake_tensordict()
        with torch.no_grad():
            for m in modules:
                if asks_oracle(m):
                    break
                td = m(td)
        for k in missing:
            if k in td.keys(True):
                specs[k] = Unbounded(shape=td.get(k).shape, dtype=td.get(k).dtype, device=td.get(k).device)
    missing = [k for k, v in specs.items() if v is None]
    if missing:
        raise ValueError(
            f"the policy chain writes {missing[0]!r}, whose shape and dtype nobody declares (it is written at or "
            "after the gate): give the module that writes it a spec (a torchrl Composite with that key)"
        )
    return Composite(specs, shape=env.batch_size)


def declares_outputs(policy: TensorDictModuleBase) -> bool:
    """Whether a torchrl ``Collector`` will skip its construction-time call of ``policy`` (a complete spec)."""
    spec = getattr(policy, "spec", None)
    if not isinstance(spec, Composite) or any(v is None for v in spec.values(True, True)):
        return False
    keys = set(spec.keys(True, True))
    return all(unravel_key(k) in keys for k in getattr(policy, "out_keys", ()))


def check_declared(policy: TensorDictModuleBase) -> None:
    if not declares_outputs(policy):
        raise ValueError(
            "policy must declare what it writes (a torchrl Collector would otherwise call it once at construction, "
            "which asks the oracle): pass PolicyChain(env, *modules)"
        )


def collect(env: EnvBase, policy: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase:
    """One batch of ``frames`` steps from a fresh ``torchrl.collectors.Collector`` (env reset first); a policy
    that does not declare its outputs runs as ``PolicyChain(env, policy)`` (the collector never calls it at
    construction)."""
    frames, seed = check_int("frames", frames, 1), check_int("seed", seed, allow_none=True)
    if not declares_outputs(policy):
        policy = PolicyChain(env, policy)
    if seed is not None:
        env.set_seed(seed)
    # total_frames=-1: a collector that reaches total_frames closes the env, which we reuse next iteration
    collector = Collector(
        env, policy, frames_per_batch=int(frames), total_frames=-1, auto_register_policy_transforms=False
    )
    try:
        batch = next(iter(collector)).clone()
    finally:
        collector.shutdown(close_env=False)
    return batch


def collect_workers(
    make_env: Callable, policy: TensorDictModuleBase, frames: int, seed: int | None, workers: int
) -> TensorDictBase:
    """One batch of ``frames`` steps from a ``torchrl.collectors.MultiSyncCollector`` of ``workers``
    processes, each with its own env from ``make_env`` and a copy of ``policy`` (mixture, gate and oracle
    rebuilt in the worker from the pickled policy: the experts and index of this iteration). ``policy`` must
    declare what it writes (a :class:`PolicyChain`), so that no worker calls it at construction.

    Worker k's env is seeded as env k of ``SerialEnv(workers, make_env)`` with ``set_seed(seed)`` would be
    (seed, then torchrl's ``seed_generator`` chain), before the worker's first reset; the batch is
    ``[workers, frames // workers]``, in the same order as that SerialEnv's.
    """
    from torchrl.collectors import MultiSyncCollector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    if int(frames) < 1 or int(frames) % int(workers):
        raise ValueError(f"frames ({frames!r}) must be a positive multiple of workers ({workers})")
    check_declared(policy)
    seeds = worker_seeds(seed, workers)
    # a fresh collector (and policy copy) per iteration: the workers' private copy is what we want
    collector = MultiSyncCollector(
        [functools.partial(seeded_env, make_env, s) for s in seeds],
        policy,
        frames_per_batch=int(frames),
        total_frames=-1,
        auto_register_policy_transforms=False,
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )
    try:
        batch = next(iter(collector)).clone()
    finally:
        collector.shutdown()
    return batch


def probe_workers(make_env: Callable, oracle: Callable, timeout: float = 300.0) -> None:
    """Start one process the way the collector starts its workers (torchrl's start method, ``spawn`` by
    default), unpickle ``make_env`` and ``oracle`` there and build one env; raise ``ValueError`` with the
    child's error if it cannot (e.g. functions defined in a ``__main__`` that a spawned process cannot import,
    such as code piped to ``python -``), or if it has not answered in ``timeout`` seconds (the child is
    killed: a worker that cannot start never hangs the driver)."""
    import pickle

    from torchrl._utils import _get_mp_ctx

    try:
        payload = pickle.dumps((make_env, oracle))
    except Exception as e:  # noqa: BLE001 - any pickling error means the workers cannot get them
        raise ValueError(
            f"workers > 1: make_env and the oracle must be picklable for the worker processes: {e!r}"
        ) from e
    ctx = _get_mp_ctx()
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_probe_worker, args=(payload, child), daemon=True)
    proc.start()
    child.close()
    try:
        answer = parent.recv() if parent.poll(timeout) else f"no answer in {timeout:.0f} s"
    except EOFError:
        answer = f"the process died while starting (exit code {proc.exitcode}; its error is printed above)"
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(5)
        parent.close()
    if isinstance(answer, tuple) and answer[0] == "make_env":  # rebuilt fine; the user's make_env itself raised
        raise ValueError(
            f"workers > 1: make_env raised in a worker process ({ctx.get_start_method()}): {answer[1]}. "
            "Nothing was asked of the oracle."
        )
    if answer is not None:
        what = answer[1] if isinstance(answer, tuple) else answer
        raise ValueError(
            f"workers > 1: a worker process ({ctx.get_start_method()}) cannot start: {what}. Each worker rebuilds "
            "make_env and the oracle from a pickle: define them in an importable module (or a script "
            "file run with python, under `if __name__ == '__main__':`), not in code piped to python "
            "or typed at a prompt; or use workers=1. Nothing was asked of the oracle."
        )


def _probe_worker(payload: bytes, conn) -> None:
    import pickle

    stage = "unpickle"  # which step failed: rebuilding make_env and the oracle, or make_env itself
    try:
        make_env, _ = pickle.loads(payload)
        stage = "make_env"
        env = make_env()
        env.close()
        conn.send(None)
    except BaseException as e:  # noqa: BLE001 - reported to the driver
        conn.send((stage, f"{type(e).__name__}: {e}"))
    finally:
        conn.close()


def worker_seeds(seed: int | None, workers: int) -> list:
    """Worker k's env seed: env k's of ``SerialEnv(workers)`` after ``set_seed(seed)`` (torchrl's
    ``seed_generator`` chain from ``seed``); ``None`` for every worker when ``seed`` is None."""
    from torchrl._utils import seed_generator

    seeds = [None] * int(workers)
    if seed is not None:
        seeds[0] = int(seed)
        for k in range(1, int(workers)):
            seeds[k] = seed_generator(seeds[k - 1])
    return seeds


def seeded_env(make_env: Callable, seed: int | None) -> EnvBase:
    env = make_env()
    if seed is not None:
        env.set_seed(seed)
    return env
