"""Collection on Ray workers: torchrl's ``RayCollector``, kept for a whole ``train()``.

Each Ray worker (an actor, local or on another node of a cluster) holds one env and a
:class:`RoundCollector` (a ``torchrl.collectors.Collector``). Every iteration ("round") the driver sends
the new policy chain (mixture + gate + oracle: this iteration's experts and MMD index, pickled by Ray)
and the env seed, the worker seeds and resets its env, and one synchronous batch comes back
(``[workers, frames // workers]``, worker k's seed chained as env k of a ``SerialEnv`` would be, as
for ``MultiSyncCollector``). The policy is *rebuilt* in the workers each round, not weight-synced: a new
round brings new expert modules (trees have no parameters), so there is nothing to sync in place. What
is kept is the process, its imports and its env, so a round costs a round trip instead of a start-up.

Ray is an optional dependency (``pip install torchrl-mmdil[distributed]``). Point the driver at a
cluster with ``ray.init(address=...)`` before ``train`` (or ``RAY_ADDRESS``); without one a local Ray
instance is started and stopped with the loop's collector.
"""

from __future__ import annotations

import contextlib
import functools
import numbers
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Callable

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector

from .collection import check_declared, seeded_env, worker_seeds

__all__ = ["RayWorkers", "RoundCollector", "RayRounds"]

#: ``ray.init`` arguments used when no Ray runtime is running (``address=None`` honours ``RAY_ADDRESS``)
DEFAULT_RAY_INIT = {"address": None, "include_dashboard": False, "logging_level": "warning", "log_to_driver": True}


class _Slot(TensorDictModuleBase):
    """The collector's policy: a fixed module (same keys every round) whose chain a round replaces."""

    def __init__(self, chain: TensorDictModuleBase) -> None:
        super().__init__()
        self.in_keys, self.out_keys = list(chain.in_keys), list(chain.out_keys)
        self.spec = chain.spec  # declared (a PolicyChain): the collector never calls it at construction
        self.chain = chain

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.chain(tensordict)


class RoundCollector(Collector):
    """A ``Collector`` whose policy chain and env seed are replaced at the start of each round
    (:meth:`start_round`); the env and the process stay. Built by ``RayCollector`` in each Ray worker."""

    def __init__(self, create_env_fn, policy: TensorDictModuleBase | None = None, **kwargs) -> None:
        if not isinstance(policy, TensorDictModuleBase):
            raise ValueError(f"policy must be a TensorDictModuleBase (the loop's chain), got {type(policy).__name__}")
        check_declared(policy)  # each worker's collector must not call it when built (it would ask the oracle)
        self._round_slot = _Slot(policy)
        super().__init__(create_env_fn, self._round_slot, **kwargs)

    def __bool__(self) -> bool:  # Ray tests the actor's truth when storing a task's error; len() is inf here
        return True

    def __repr__(self) -> str:  # Ray prints an actor's repr when it starts (its log prefix): one short line
        return "RoundCollector()"  # a constant: Ray also calls it while storing a task's error, mid-failure

    def start_round(self, chain: TensorDictModuleBase, seed: int | None) -> None:
        """This round's chain; the env seeded with ``seed`` (if given) and reset, as a fresh collector's."""
        if list(chain.out_keys) != self._round_slot.out_keys or list(chain.in_keys) != self._round_slot.in_keys:
            raise ValueError("a round's chain must read and write the keys of the first round's chain")
        self._round_slot.chain = chain
        if seed is not None:
            self.env.set_seed(int(seed))
        self.reset()


@dataclass(frozen=True)
class RayWorkers:
    """Collect each iteration over ``n`` Ray workers: pass as a loop's ``workers=`` (an int means local
    processes, torchrl's ``MultiSyncCollector``).

    ``ray_init``: ``ray.init`` arguments used when no Ray runtime is running yet (merged over
    :data:`DEFAULT_RAY_INIT`; e.g. ``{"address": "auto"}`` joins a cluster started with ``ray start``);
    ``actor_options``: each worker's Ray resources (default ``{"num_cpus": 1}``).

    >>> MMDIL(make_env, oracle, learner, alpha=0.1, gamma=0.2, frames_per_iteration=400,
    ...       workers=RayWorkers(4, ray_init={"address": "auto"}))  # doctest: +SKIP
    """

    n: int
    ray_init: dict | None = None
    actor_options: dict | None = None

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, numbers.Integral) or self.n < 1:
            raise ValueError(f"RayWorkers n must be an int >= 1, got {self.n!r}")
        for name in ("ray_init", "actor_options"):
            if getattr(self, name) is not None and not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"RayWorkers {name} must be a dict or None, got {getattr(self, name)!r}")
        import importlib.util

        if importlib.util.find_spec("ray") is None:  # found here, before any demonstration is driven
            raise ImportError("RayWorkers needs Ray: pip install 'torchrl-mmdil[distributed]'")


#: the ``actor_options`` keys a Ray task accepts too (the probe runs as a task with the workers' resources)
_TASK_OPTIONS = ("num_cpus", "num_gpus", "resources", "memory", "runtime_env", "accelerator_type", "label_selector")


def _build_env_in_worker(make_env: Callable, oracle: Callable) -> str | None:
    """Run in a Ray worker by :meth:`RayRounds.probe`: None if ``make_env()`` builds an env there, else its error."""
    try:
        make_env().close()
    except BaseException as e:  # noqa: BLE001 - reported to the driver
        return f"{type(e).__name__}: {e}"
    return None


def _first_words(error: BaseException) -> str:
    """A Ray error as the worker's own exception says it (``RayTaskError.cause``), else its first line."""
    cause = getattr(error, "cause", None)
    if isinstance(cause, BaseException):
        return f"{type(cause).__name__}: {cause}"
    return f"{type(error).__name__}: {str(error).strip().splitlines()[0] if str(error).strip() else ''}"


@contextlib.contextmanager
def _worker_errors_first():
    """Re-raise an exception raised in a Ray worker (a ``RayTaskError``, whose message is the worker's coloured
    traceback with the error's own words at its end) as the worker's own exception type with its own message
    first; the Ray error, traceback and all, stays its ``__cause__``."""
    import ray.exceptions

    try:
        yield
    except ray.exceptions.RayTaskError as error:
        cause = getattr(error, "cause", None)
        if not isinstance(cause, Exception):
            raise
        try:
            plain = type(cause)(f"{cause} (raised in a Ray worker; its traceback is the cause below)")
        except Exception:  # noqa: BLE001 - an exception type that cannot be rebuilt from a message: Ray's own
            raise error from None
        raise plain from error


class RayRounds:
    """One iteration's batch per :meth:`batch` call, from ``ray.n`` Ray workers kept across calls.

    The workers (a torchrl ``RayCollector`` of :class:`RoundCollector`) are made at the first call and
    again only when the frames per batch or the chain's keys change; :meth:`close` stops them (and the
    local Ray instance, if this collector started it). Workers asking for more CPUs than the Ray cluster
    has are refused with a ``ValueError`` (they would wait forever to be placed). The collection ``Backend``
    (``torchrl_mmdil.collection``) of a loop with ``workers=RayWorkers(n)``.
    """

    streams = False  # the batch comes back whole; the loop writes its labels

    def __init__(self, make_env: Callable, ray: RayWorkers) -> None:
        try:
            import ray as _ray  # noqa: F401
        except ImportError as e:
            raise ImportError("RayWorkers needs Ray: pip install 'torchrl-mmdil[distributed]'") from e
        if not callable(make_env):
            raise ValueError(f"make_env must be a callable making one env, got {make_env!r}")
        if not isinstance(ray, RayWorkers):
            raise ValueError(f"ray must be a RayWorkers, got {ray!r}")
        self.make_env, self.workers = make_env, ray.n
        self.ray_init = {**DEFAULT_RAY_INIT, **(ray.ray_init or {})}
        self.remote_config = {"num_cpus": 1, **(ray.actor_options or {})}
        self._collector = None
        self._iterator = None
        self._key = None
        self._owns_ray = False

    def batch(self, policy: TensorDictModuleBase, frames: int, seed: int | None) -> TensorDictBase:
        """``frames`` steps of ``policy`` (``[workers, frames // workers]``); worker k's env seeded as env k of a
        ``SerialEnv(workers)`` after ``set_seed(seed)`` (``collection.worker_seeds``), as ``collect_workers``."""
        import ray
        from torchrl.collectors.distributed import RayCollector

        if int(frames) < 1 or int(frames) % self.workers:
            raise ValueError(f"frames ({frames!r}) must be a positive multiple of workers ({self.workers})")
        check_declared(policy)
        seeds = worker_seeds(seed, self.workers)
        key = (int(frames), tuple(map(str, policy.in_keys)), tuple(map(str, policy.out_keys)))
        if self._collector is None or key != self._key:
            self.close()
            self._check_resources()
            # no weight sync (the chain is sent whole each round), so torchrl's weight warnings do not apply
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*weight")
                self._collector = RayCollector(
                    [functools.partial(seeded_env, self.make_env, s) for s in seeds],
                    policy,
                    collector_class=RoundCollector,
                    frames_per_batch=int(frames),
                    total_frames=2**62,
                    sync=True,
                    num_collectors=self.workers,
                    ray_init_config=self.ray_init,
                    remote_configs=self.remote_config,
                    weight_sync_schemes={},
                    collector_kwargs={"auto_register_policy_transforms": False},
                )
            self._key = key
            self._iterator = iter(self._collector)
        chain = ray.put(policy)  # pickled once, fetched by every worker
        with _worker_errors_first():
            ray.get([c.start_round.remote(chain, s) for c, s in zip(self._collector.remote_collectors, seeds)])
            with warnings.catch_warnings():  # (the first batch warns that no weights were synced: none are)
                warnings.filterwarnings("ignore", message=".*weight synchronization")
                return next(self._iterator).clone()

    def probe(self, oracle: Callable, timeout: float = 300.0) -> None:
        """Before anything is asked of the oracle: start Ray if needed, check its CPUs, and build one env from
        ``make_env`` in a Ray worker (a task with the workers' resources and runtime env), with ``oracle``
        shipped beside it as the workers get it; raise ``ValueError`` with the worker's own error if it cannot
        (a ``make_env`` that raises there, an object Ray cannot ship or rebuild), or if it has not answered in
        ``timeout`` seconds. On failure the Ray instance this collector started is stopped, so the process
        exits (a ``RayCollector`` whose actors died kept it waiting forever)."""
        import ray

        try:
            self._check_resources()
            options = {k: v for k, v in self.remote_config.items() if k in _TASK_OPTIONS}
            ref = ray.remote(**options)(_build_env_in_worker).remote(self.make_env, oracle)
            ready, _ = ray.wait([ref], timeout=timeout)
            stage = "make_env"  # what failed: make_env itself in the worker, or shipping make_env and the oracle there
            if not ready:
                ray.cancel(ref, force=True)
                answer = f"no answer in {timeout:.0f} s"
            else:
                try:
                    answer = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - what Ray could not ship or rebuild in the worker
                    stage, answer = "ship", _first_words(e)
        except BaseException:
            self.close()
            raise
        if answer is not None:
            self.close()
            what = (
                "cannot build the env from make_env"
                if stage == "make_env"
                else "cannot rebuild make_env and the oracle sent to it"
            )
            raise ValueError(f"RayWorkers: a Ray worker {what}: {answer}. Nothing was asked of the oracle.")

    def _check_resources(self) -> None:
        """Start Ray if needed, and refuse (instead of waiting forever for actors that cannot be placed)
        when the cluster has fewer CPUs than the workers ask for."""
        import ray

        if not ray.is_initialized():
            ray.init(**self.ray_init)
            self._owns_ray = True
        need = self.workers * float(self.remote_config.get("num_cpus", 1) or 0)
        have = float(ray.cluster_resources().get("CPU", 0))
        if need > have:
            raise ValueError(
                f"RayWorkers({self.workers}) asks for {need:g} CPUs (actor_options num_cpus="
                f"{self.remote_config.get('num_cpus')} each) but the Ray cluster has {have:g}: "
                "lower n or actor_options['num_cpus'] (e.g. 0.5 for two workers per core)"
            )

    def close(self) -> None:
        if self._collector is not None:
            collector, self._collector, self._iterator = self._collector, None, None
            collector.shutdown()
        if getattr(self, "_owns_ray", False):  # the local Ray instance this collector started
            import ray

            self._owns_ray = False
            ray.shutdown()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
