"""Run a method for N iterations, test every iteration's policy, and tabulate the costs (what recipes call).

Everything here is plain Python on torchrl objects: a recipe turns its Hydra config into these arguments,
and a notebook can call the same functions.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import torch
from torchrl.envs import EnvBase

from torchrl_mmdil.algorithms import BC, MMDIL, DAgger, HGDAgger, RobotGatedDAgger, evaluate
from torchrl_mmdil.algorithms.evaluation import SUCCESS_KEYS
from torchrl_mmdil.intervention import OracleIntervention
from torchrl_mmdil.learners import EnsembleLearner, LossLearner
from torchrl_mmdil.mmd import MMDIndex
from torchrl_mmdil.risk import FailureRisk

from .methods import (
    GATE_OPTIONS,
    GATED_NOVELTY,
    REGISTRY,
    RISK_OPTIONS,
    ROBOT_GATED,
    MethodName,
)

__all__ = [
    "ray_runtime_env",
    "write_versions",
    "MethodSpec",
    "TestProtocol",
    "make_algorithm",
    "run_method",
    "score_records",
    "write_csv",
    "aggregate",
    "COLUMNS",
    "process_env",
    "clear_process_envs",
    "map_jobs",
    "adopt_context",
    "iteration_done",
    "BACKENDS",
    "write_markdown",
]

COLUMNS = [
    "task",
    "method",
    "learner",
    "alpha",
    "max_depth",
    "seed",
    "iteration",
    "queries",
    "labels",
    "interventions",
    "steps",
    "cumulative_labels",
    "cumulative_queries",
    "num_experts",
    "test_reward_mean",
    "test_reward_std",
]


def _no_oracle(obs):  # a gate built only to check its options is never called
    raise AssertionError("not called")


@dataclass(frozen=True)
class MethodSpec:
    """Which loop and how it is set: ``method`` one of ``METHODS`` ("mmdil" is ``MMDIL`` with its default
    variant, "mmdil_paper" the paper's Algorithm 1, "mmdil:<tag>" an ablation of the default with
    ``mmdil_options``); the gate's ``alpha``/``gamma``/``norm`` (MMD-IL, HG-DAgger), DAgger's
    ``beta_schedule``, the ``MMDIndex`` arguments, the mixture options that override the variant's (MMD-IL) and
    the gate's hand-over options (a robot-gated method: ``always_ask_novel``, ``hold``).
    A robot-gated method (``ROBOT_GATED``) given a ``query_rate`` r asks at that target rate instead of at
    ``alpha`` (a result row names it ``"<method>@<r>"``, and a benchmark config may name it so: the rate is read
    from the name once, here); ``"gated_*"`` are ``RobotGatedDAgger`` with the MMD, ensemble or k-NN novelty."""

    method: str
    alpha: float = 0.0
    gamma: float = 0.0
    norm: float = 1
    beta_schedule: str | float = "zero"
    index_kwargs: dict | None = None
    mmdil_options: dict | None = None
    gate_options: dict | None = None
    query_rate: float | None = None

    #: the method as result rows name it, rate included (bad names and rates are refused when the spec is made)
    name: MethodName = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        name = MethodName.parse(self.method)
        if self.query_rate is not None:
            name = name.at(self.query_rate)
        # one spelling: the rate in its field, the method without it (``"mmdil@0.2"`` == ``"mmdil", query_rate=0.2``)
        object.__setattr__(self, "name", name)  # a frozen dataclass sets them this way
        object.__setattr__(self, "method", str(name.without_rate))
        object.__setattr__(self, "query_rate", name.query_rate)
        if self.mmdil_options and not self.name.is_mmdil:
            raise ValueError(f"mmdil_options are MMD-IL's mixture options; {self.method!r} is not MMD-IL")
        if self.gate_options:
            if self.base not in ROBOT_GATED:
                raise ValueError(f"gate_options are a robot-gated method's ({ROBOT_GATED}); got {self.method!r}")
            unknown = sorted(set(self.gate_options) - set(GATE_OPTIONS))
            if unknown:
                raise ValueError(f"gate_options of {self.method!r}: unknown {unknown}; known: {list(GATE_OPTIONS)}")
            gate = {k: v for k, v in self.gate_options.items() if k not in RISK_OPTIONS}
            threshold = dict(alpha=self.alpha) if self.query_rate is None else dict(query_rate=self.query_rate)
            OracleIntervention(_no_oracle, **threshold, **gate)  # its values checked as the gate will
            risk = {k: v for k, v in self.gate_options.items() if k in RISK_OPTIONS}
            if risk:
                if self.base not in GATED_NOVELTY or self.query_rate is None:
                    raise ValueError(
                        f"{list(risk)}: the risk gate is a robot-gated peer's at a rate, not {self.method!r}"
                    )
                rate = risk.get("risk_rate")
                if not (isinstance(rate, (int, float)) and not isinstance(rate, bool) and 0 < rate <= self.query_rate):
                    raise ValueError(f"risk_rate of {self.method!r} must be in (0, {self.query_rate}], got {rate!r}")
                FailureRisk(["x"], horizon=risk.get("risk_horizon", 20))  # the horizon checked as the risk will

    @property
    def base(self) -> str:
        return self.name.base

    @property
    def reported_alpha(self) -> float | None:
        """alpha as the result rows report it (None for the methods without a fixed query threshold)."""
        return self.alpha if self.name.has_alpha and self.query_rate is None else None


@dataclass(frozen=True)
class TestProtocol:
    """How every iteration's policy is tested: ``episodes`` episodes of at most ``max_steps`` steps on
    ``env`` from ``seed`` (the same seeds for every policy and method: common random numbers), every
    ``every``-th iteration's policy and the last."""

    env: object
    episodes: int = 15
    max_steps: int = 100
    seed: int = 10_000
    every: int = 1

    def __post_init__(self) -> None:
        for name in ("episodes", "max_steps", "every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"TestProtocol {name} must be an int >= 1, got {v!r}")


def make_algorithm(
    spec: MethodSpec,
    env,
    oracle: Callable,
    learner,
    frames_per_iteration: int,
    *,
    seed: int = 0,
    progress: bool = False,
    workers=1,
    safety_keys=(),
    monitor=None,
):
    """The loop ``spec`` names. ``workers``: an int > 1 collects over that many local processes, a
    ``RayWorkers`` over Ray workers (``env`` then a callable making one env); ``monitor``: as the loops'."""
    if not isinstance(spec, MethodSpec):
        raise ValueError(f"spec must be a MethodSpec, got {spec!r}")
    common = dict(
        frames_per_iteration=frames_per_iteration,
        seed=seed,
        progress=progress,
        workers=workers,
        safety_keys=safety_keys,
        monitor=monitor,
    )
    threshold = dict(alpha=spec.alpha) if spec.query_rate is None else dict(alpha=None, query_rate=spec.query_rate)
    options = dict(spec.gate_options or {})
    risk = {k: options.pop(k) for k in RISK_OPTIONS if k in options}
    threshold.update(options)
    if risk:
        threshold.update(risk=make_risk(env, safety_keys, risk.get("risk_horizon", 20)), risk_rate=risk["risk_rate"])
    method = REGISTRY[spec.base]
    if method.loop == "gated":
        if method.ensemble_policy:  # ThriftyDAgger's design: one training for the policy and the gate
            batched = isinstance(learner, LossLearner)  # else one fit per member
            learner = EnsembleLearner(learner, members=5, batched=batched)
        return RobotGatedDAgger(
            env, oracle, learner, gamma=spec.gamma, norm=spec.norm, novelty=method.novelty, **threshold, **common
        )
    if method.loop == "mmdil":
        return MMDIL(
            env,
            oracle,
            learner,
            **threshold,
            gamma=spec.gamma,
            norm=spec.norm,
            index=MMDIndex(**(spec.index_kwargs or {})),
            variant=method.variant,
            **(spec.mmdil_options or {}),
            **common,
        )
    if method.loop == "hgdagger":
        return HGDAgger(env, oracle, learner, gamma=spec.gamma, norm=spec.norm, **common)
    if method.loop == "dagger":
        return DAgger(env, oracle, learner, beta_schedule=spec.beta_schedule, **common)
    return BC(env, oracle, learner, **common)


def make_risk(env, safety_keys, horizon: int = 20) -> FailureRisk:
    """The risk estimate on an env's flags: its safety flags (``safety_keys`` the env has, e.g. the wheelchair's
    collision and departure) as failures, or, where it has none, an episode ending without its success flag
    (``"is_success"`` as panda-gym writes it, or ``"success"`` as Meta-World does). An env with neither is
    refused."""
    if callable(env) and not isinstance(env, EnvBase):  # a factory (workers): one env, for its spec
        made = env()
        have = set(made.full_observation_spec.keys(True, True))
        made.close()
    else:
        have = set(env.full_observation_spec.keys(True, True))
    failures = [k for k in safety_keys if k in have]
    if failures:
        return FailureRisk(failures, horizon=horizon)
    for key in SUCCESS_KEYS:
        if key in have:
            return FailureRisk(success_key=key, horizon=horizon)
    raise ValueError(
        f"risk_rate: the env has no failure flag ({list(safety_keys)}) and no success flag ({list(SUCCESS_KEYS)}) "
        "to learn a risk from"
    )


def run_method(
    spec: MethodSpec,
    env,
    oracle: Callable,
    learner,
    iterations: int,
    frames_per_iteration: int,
    *,
    test: TestProtocol | None = None,
    demonstration_frames: int | None = None,
    seed: int = 0,
    label_budget: int | None = None,
    logger=None,
    progress: bool = False,
    checkpoint_dir: str | None = None,
) -> list[dict]:
    """Train the loop ``spec`` names and return one row per iteration (0 = the demonstration), each
    policy tested as ``test`` says (:func:`score_records`). ``logger``: any
    ``torchrl.record.loggers.Logger`` (each numeric column per iteration); ``checkpoint_dir``: as
    ``train``'s (a run that finds one there resumes after its last iteration)."""
    algo = make_algorithm(spec, env, oracle, learner, frames_per_iteration, seed=seed, progress=progress)
    # the loop drives the demonstration itself (env seed ``seed``), so a resumed run asks the oracle for none
    records = algo.train(
        iterations,
        demonstration_frames=demonstration_frames or frames_per_iteration,
        label_budget=label_budget,
        checkpoint_dir=checkpoint_dir,
        on_iteration=iteration_done,
    )
    return score_records(
        records, spec, test, max_depth=getattr(learner, "max_depth", None), seed=seed, logger=logger, progress=progress
    )


def score_records(
    records,
    spec: MethodSpec,
    test: TestProtocol | None = None,
    *,
    max_depth=None,
    seed: int = 0,
    logger=None,
    progress: bool = False,
) -> list[dict]:
    """One row per record: its counts, and (with a ``test``) the test return of its policy; each numeric
    column logged per iteration. ``progress``: a bar over the tested policies (the test phase can take
    longer than training)."""
    from tqdm.auto import tqdm

    rows = []
    queries = 0
    desc = f"test ({test.episodes} episodes per policy)" if test is not None else "records"
    for r in tqdm(records, desc=desc, disable=not (progress and test is not None)):
        queries += r.queries
        row = {
            "method": str(spec.name),
            "alpha": spec.reported_alpha,
            "max_depth": max_depth,
            "seed": seed,
            **r.as_dict(),
            "cumulative_queries": queries,
            "test_reward_mean": float("nan"),
            "test_reward_std": float("nan"),
        }
        if test is not None and (r.iteration % test.every == 0 or r is records[-1]):
            ret = evaluate(
                r.policy, test.env, test.episodes, test.max_steps, seed=test.seed, seeding="set_seed"
            )  # the committed results' protocol
            row["test_reward_mean"], row["test_reward_std"] = ret.mean().item(), ret.std(correction=0).item()
        rows.append(row)
        if logger is not None:
            for k, v in row.items():
                if (
                    isinstance(v, (int, float))
                    and not isinstance(v, bool)
                    and k != "iteration"
                    and not (isinstance(v, float) and math.isnan(v))
                ):
                    logger.log_scalar(k, float(v), step=int(r.iteration))
    return rows


def write_markdown(lines: Sequence[str], out) -> str:
    """Write ``lines`` (a markdown table and its caption) to ``out`` (its folder made) and return the text."""
    text = "\n".join(lines) + "\n"
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(text)
    return text


def read_cell(v: str):
    """A CSV cell back to the value :func:`write_csv` wrote: an int, a float (``str`` of either round-trips
    exactly), None for an empty cell, else the text."""
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return None if v == "" else v


def write_versions(directory: str | Path) -> Path:
    """Write ``directory/versions.json``: the versions the results beside it were made with (Python, torchrl-mmdil,
    torch, torchrl, tensordict; ``torchrl_mmdil.versions.written_with``)."""
    import json

    from torchrl_mmdil.versions import written_with

    path = Path(directory) / "versions.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(written_with(), indent=1) + "\n")
    return path


def write_csv(rows: Sequence[dict], path: str | Path) -> Path:
    """Write rows (dicts) to ``path`` with the union of their keys as the header (COLUMNS first)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = [c for c in COLUMNS if any(c in r for r in rows)] + sorted({k for r in rows for k in r} - set(COLUMNS))
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in keys})
    return path


def aggregate(rows: Iterable[dict], by: Sequence[str], value: str) -> list[dict]:
    """Mean, std (over rows, e.g. over seeds) and count of ``value`` per group of ``by`` columns."""
    groups: dict[tuple, list[float]] = {}
    for r in rows:
        v = r.get(value)
        if v is None or (isinstance(v, float) and math.isnan(v)):
            continue
        groups.setdefault(tuple(r.get(b) for b in by), []).append(float(v))
    out = []
    for key, vals in groups.items():
        t = torch.tensor(vals, dtype=torch.float64)
        out.append({**dict(zip(by, key)), "mean": t.mean().item(), "std": t.std(correction=0).item(), "n": len(vals)})
    return out


_PROCESS_ENVS: dict = {}


def process_env(name: str, factory: Callable):
    """The env ``name``, built by ``factory()`` once per process. Batched envs share buffers, so an env
    must never be stepped from two forked processes: every worker builds its own."""
    key = (os.getpid(), name)
    if key not in _PROCESS_ENVS:
        _PROCESS_ENVS[key] = factory()
    return _PROCESS_ENVS[key]


def clear_process_envs() -> None:
    """Forget the envs of :func:`process_env` (a new experiment brings new factories)."""
    _PROCESS_ENVS.clear()


BACKENDS = ("fork", "joblib", "ray")


def _experiment(context: dict | None) -> dict:
    import uuid

    return {**(context or {}), "_token": uuid.uuid4().hex}  # one experiment's context


def ray_runtime_env() -> dict:
    """The Ray ``runtime_env`` that brings the packages of this repository that are not installed (``mmdil_recipes``,
    and ``mmdil_harness`` where a benchmark imported it) to every Ray worker, local or on a cluster: the jobs and env
    factories refer to their functions by module, and a Ray worker has only the driver's script folder on its path."""
    import sys

    return {"py_modules": [sys.modules[m] for m in ("mmdil_recipes", "mmdil_harness") if m in sys.modules]}


def _map_ray(fn: Callable, jobs: Sequence, workers: int, context: dict, bar: dict) -> list:
    """Ray tasks of one CPU each, at most ``workers`` in flight; results in job order."""
    import ray
    from tqdm.auto import tqdm

    started = not ray.is_initialized()
    if started:  # a local instance for this call ($RAY_ADDRESS: that cluster)
        ray.init(include_dashboard=False, logging_level="warning", runtime_env=ray_runtime_env())
    try:
        task, ctx = ray.remote(num_cpus=1)(fn), ray.put(context)
        refs, pending = [], []
        with tqdm(**bar) as progress:
            for job in jobs:
                if len(pending) >= workers:
                    done, pending = ray.wait(pending, num_returns=1)
                    progress.update(len(done))
                refs.append(task.remote(job, ctx=ctx))
                pending.append(refs[-1])
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                progress.update(len(done))
        return ray.get(refs)
    finally:
        if started:
            ray.shutdown()


def adopt_context(module_ctx: dict, ctx: dict | None) -> None:
    """In a joblib / Ray worker: make ``ctx`` (sent with the job) the module's context; a new experiment's
    context (another token) also drops the envs :func:`process_env` built for the previous one."""
    if ctx is None or module_ctx.get("_token") == ctx.get("_token"):
        return
    torch.set_num_threads(1)  # one thread per worker, as with fork (results do not depend on the pool)
    clear_process_envs()
    module_ctx.clear()
    module_ctx.update(ctx)


def map_jobs(
    fn: Callable,
    jobs: Sequence,
    workers: int = 1,
    progress: bool = True,
    desc: str = "runs",
    *,
    backend: str = "fork",
    context: dict | None = None,
) -> list:
    """``[fn(job) for job in jobs]`` in order, with a tqdm bar; over ``workers`` processes when > 1.

    ``backend``: "fork" — processes forked from this one, which inherit ``fn`` and the module state it
    reads (``context``), so nothing but the jobs and results is pickled; "joblib" — joblib's own (loky)
    worker processes; "ray" — one Ray task per job (one CPU each) on the running Ray runtime (or a local
    one started for this call), at most ``workers`` in flight. With "joblib" and "ray", ``fn`` is called as
    ``fn(job, ctx=context)``: the context travels with each job (cloudpickle). Every worker runs one torch
    thread (an inherited OpenMP pool can hang, and results must not depend on the thread count). With
    "fork" the bar also shows the iterations finished inside the runs (runs report them with
    :func:`iteration_done`, e.g. as ``train(on_iteration=iteration_done)``).
    """
    from tqdm.auto import tqdm

    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    bar = dict(total=len(jobs), desc=desc, disable=not progress)
    if backend == "joblib":
        import joblib

        ctx = _experiment(context)
        calls = (joblib.delayed(fn)(job, ctx=ctx) for job in jobs)
        with joblib.parallel_config(backend="loky", n_jobs=int(workers), inner_max_num_threads=1):
            return list(tqdm(joblib.Parallel(return_as="generator")(calls), **bar))
    if backend == "ray":
        return _map_ray(fn, jobs, int(workers), _experiment(context), bar)
    import multiprocessing
    import threading

    global _ITERATIONS
    _ITERATIONS = multiprocessing.get_context("fork").Value("q", 0)  # forked workers inherit it
    with tqdm(**bar) as progress:
        stop = threading.Event()

        def watch():  # the iterations finished inside the runs, as the bar's postfix
            while not stop.wait(0.5):
                progress.set_postfix(iterations=_ITERATIONS.value, refresh=True)

        watcher = threading.Thread(target=watch, daemon=True)
        if progress.disable is False:
            watcher.start()
        try:
            with contextlib.ExitStack() as stack:
                results = map(fn, jobs)
                if int(workers) > 1:
                    pool = stack.enter_context(
                        multiprocessing.get_context("fork").Pool(
                            int(workers), initializer=torch.set_num_threads, initargs=(1,)
                        )
                    )
                    results = pool.imap(fn, jobs)
                out = []
                for r in results:
                    out.append(r)
                    progress.update(1)
                return out
        finally:
            stop.set()
            _ITERATIONS = None


_ITERATIONS = None  # map_jobs' counter of iterations finished inside its runs (shared with forked workers)


def iteration_done(record=None) -> None:
    """``train(on_iteration=...)`` of a run inside :func:`map_jobs`: counts towards its bar's postfix."""
    counter = _ITERATIONS
    if counter is not None:
        with counter.get_lock():
            counter.value += 1
