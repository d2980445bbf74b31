"""Run a method for N iterations, test every iteration's policy, and tabulate the costs (what recipes call).

Everything here is plain Python on torchrl objects: a recipe turns its Hydra config into these arguments,
and a notebook can call the same functions.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Callable, Iterable, Sequence

import torch

from torchrl_mmdil.algorithms import BC, MMDIL, DAgger, HGDAgger, evaluate
from torchrl_mmdil.mmd import MMDIndex

__all__ = ["METHODS", "LABELS", "make_algorithm", "run_method", "score_records", "write_csv", "aggregate", "COLUMNS", "process_env", "clear_process_envs", "map_jobs", "adopt_context", "BACKENDS"]

COLUMNS = ["task", "method", "learner", "alpha", "max_depth", "seed", "iteration", "queries", "labels", "interventions", "steps",
           "cumulative_labels", "cumulative_queries", "num_experts", "test_reward_mean", "test_reward_std"]


METHODS = ("mmdil", "mmdil_paper", "hgdagger", "dagger", "bc")
LABELS = {"mmdil": "MMD-IL (default)", "mmdil_paper": "MMD-IL (paper)", "hgdagger": "HG-DAgger", "dagger": "DAgger",
          "bc": "BC"}


def make_algorithm(method: str, env, oracle: Callable, learner, frames_per_iteration: int, *, alpha: float = 0.0,
                   gamma: float = 0.0, norm: float = 1, beta_schedule="zero", index_kwargs: dict | None = None,
                   mmdil_options: dict | None = None, seed: int = 0, progress: bool = False, workers=1):
    """The loop of ``method`` (one of ``METHODS``): "mmdil" is ``MMDIL`` with its default variant,
    "mmdil_paper" the paper's Algorithm 1; ``mmdil_options`` override the variant's mixture options;
    ``workers``: an int > 1 collects over that many local processes, a ``RayWorkers`` over Ray workers
    (``env`` then a callable making one env)."""
    base = method.split(":")[0]  # "mmdil:<tag>": an ablation of the default with mmdil_options
    if base not in METHODS or (base != method and base != "mmdil"):
        raise ValueError(f"method must be one of {METHODS} (or 'mmdil:<tag>'), got {method!r}")
    method = base
    if method in ("mmdil", "mmdil_paper"):
        return MMDIL(env, oracle, learner, alpha=alpha, gamma=gamma, norm=norm, frames_per_iteration=frames_per_iteration,
                     index=MMDIndex(**(index_kwargs or {})), seed=seed, progress=progress, workers=workers,
                     variant="paper" if method == "mmdil_paper" else "default", **(mmdil_options or {}))
    if method == "hgdagger":
        return HGDAgger(env, oracle, learner, gamma=gamma, norm=norm, frames_per_iteration=frames_per_iteration,
                        seed=seed, progress=progress, workers=workers)
    if method == "dagger":
        return DAgger(env, oracle, learner, frames_per_iteration=frames_per_iteration, beta_schedule=beta_schedule,
                      seed=seed, progress=progress, workers=workers)
    return BC(env, oracle, learner, frames_per_iteration=frames_per_iteration, seed=seed, progress=progress,
              workers=workers)


def run_method(method: str, env, oracle: Callable, learner, iterations: int, frames_per_iteration: int, *,
               test_env=None, test_episodes: int = 15, test_max_steps: int | None = None, test_seed: int = 10_000,
               alpha: float = 0.0, gamma: float = 0.0, norm: float = 1, beta_schedule="zero",
               index_kwargs: dict | None = None, mmdil_options: dict | None = None,
               demonstration_frames: int | None = None, seed: int = 0, label_budget: int | None = None,
               test_every: int = 1, logger=None, progress: bool = False, checkpoint_dir: str | None = None,
               mmdil_variant: str | None = None) -> list[dict]:
    """Train ``method`` (one of ``METHODS``) and return one row per iteration (0 = the demonstration).

    Every ``test_every``-th iteration's policy (and the last) runs ``test_episodes`` episodes on
    ``test_env`` from ``test_seed`` (the same seeds for every policy and method: common random numbers).
    ``logger`` is any ``torchrl.record.loggers.Logger``; each numeric column is logged per iteration.
    ``checkpoint_dir``: as ``train``'s (a run that finds one there resumes after its last iteration).
    ``mmdil_variant``: for "mmdil", the ``MMDIL`` variant ("paper" is the same as method "mmdil_paper").
    """
    if int(test_every) < 1:
        raise ValueError(f"test_every must be >= 1, got {test_every!r}")
    algo = make_algorithm(method, env, oracle, learner, frames_per_iteration, alpha=alpha, gamma=gamma, norm=norm,
                          beta_schedule=beta_schedule, index_kwargs=index_kwargs, mmdil_options=mmdil_options,
                          seed=seed, progress=progress)
    if mmdil_variant is not None and method == "mmdil":
        method = {"paper": "mmdil_paper", "default": "mmdil"}.get(mmdil_variant)
        if method is None:
            raise ValueError(f"mmdil_variant must be 'paper' or 'default', got {mmdil_variant!r}")
        algo = make_algorithm(method, env, oracle, learner, frames_per_iteration, alpha=alpha, gamma=gamma, norm=norm,
                              index_kwargs=index_kwargs, mmdil_options=mmdil_options, seed=seed, progress=progress)
    # the loop drives the demonstration itself (env seed ``seed``), so a resumed run asks the oracle for none
    records = algo.train(iterations, demonstration_frames=demonstration_frames or frames_per_iteration,
                         label_budget=label_budget, checkpoint_dir=checkpoint_dir)
    return score_records(records, method, test_env=test_env, test_episodes=test_episodes,
                         test_max_steps=test_max_steps or frames_per_iteration, test_seed=test_seed, alpha=alpha,
                         max_depth=getattr(learner, "max_depth", None), seed=seed, test_every=test_every, logger=logger,
                         progress=progress)


def score_records(records, method: str, *, test_env=None, test_episodes: int = 15, test_max_steps: int = 100,
                  test_seed: int = 10_000, alpha: float | None = None, max_depth=None, seed: int = 0,
                  test_every: int = 1, logger=None, progress: bool = False) -> list[dict]:
    """One row per record: its counts, and the test return of its policy (every ``test_every``-th and the
    last) over ``test_episodes`` episodes from ``test_seed``; each numeric column logged per iteration.
    ``progress``: a bar over the tested policies (the test phase can take longer than training)."""
    from tqdm.auto import tqdm

    rows = []
    queries = 0
    for r in tqdm(records, desc=f"test ({test_episodes} episodes per policy)", disable=not (progress and test_env is not None)):
        queries += r.queries
        row = {"method": method, "alpha": alpha if method.startswith("mmdil") else None,
               "max_depth": max_depth, "seed": seed, **r.as_dict(),
               "cumulative_queries": queries, "test_reward_mean": float("nan"), "test_reward_std": float("nan")}
        if test_env is not None and (r.iteration % int(test_every) == 0 or r is records[-1]):
            ret = evaluate(r.policy, test_env, test_episodes, test_max_steps, seed=test_seed,
                           seeding="set_seed")  # the committed results' protocol
            row["test_reward_mean"], row["test_reward_std"] = ret.mean().item(), ret.std(correction=0).item()
        rows.append(row)
        if logger is not None:
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "iteration" and not (isinstance(v, float) and math.isnan(v)):
                    logger.log_scalar(k, float(v), step=int(r.iteration))
    return rows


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


def _map_ray(fn: Callable, jobs: Sequence, workers: int, context: dict, bar: dict) -> list:
    """Ray tasks of one CPU each, at most ``workers`` in flight; results in job order."""
    import ray
    from tqdm.auto import tqdm

    started = not ray.is_initialized()
    if started:  # a local instance for this call ($RAY_ADDRESS: that cluster)
        ray.init(include_dashboard=False, logging_level="warning")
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


def map_jobs(fn: Callable, jobs: Sequence, workers: int = 1, progress: bool = True, desc: str = "runs", *,
             backend: str = "fork", context: dict | None = None) -> list:
    """``[fn(job) for job in jobs]`` in order, with a tqdm bar; over ``workers`` processes when > 1.

    ``backend``: "fork" — processes forked from this one, which inherit ``fn`` and the module state it
    reads (``context``), so nothing but the jobs and results is pickled; "joblib" — joblib's own (loky)
    worker processes; "ray" — one Ray task per job (one CPU each) on the running Ray runtime (or a local
    one started for this call), at most ``workers`` in flight. With "joblib" and "ray", ``fn`` is called as
    ``fn(job, ctx=context)``: the context travels with each job (cloudpickle). Every worker runs one torch
    thread (an inherited OpenMP pool can hang, and results must not depend on the thread count).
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
    if int(workers) > 1:
        import multiprocessing

        with multiprocessing.get_context("fork").Pool(int(workers), initializer=torch.set_num_threads, initargs=(1,)) as pool:
            return list(tqdm(pool.imap(fn, jobs), **bar))
    return [fn(j) for j in tqdm(jobs, **bar)]
