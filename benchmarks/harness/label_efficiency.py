"""The label-efficiency benchmark: tasks x methods x learners x seeds, test every iteration, tabulate costs.

A *task* is an env family with its oracle, gate thresholds and test protocol. The test metric is either the
undiscounted test return (``test="return"``, higher is better, compared with the oracle's return on the same
test seeds) or, for the navigation tasks, the oracle intervention ratio of assisted test runs
(``test="assisted"``, lower is better, the oracle's own being 0). Cost is counted both ways: oracle queries
(answers asked for) and labels (answers trained on).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import torch

from torchrl_mmdil.algorithms import evaluate, oracle_demonstrations

from .experiment import LABELS, MethodSpec, adopt_context, iteration_done, aggregate, clear_process_envs, make_algorithm, map_jobs, process_env
from .navigation import assisted_metrics, training_safety

__all__ = ["Task", "run_benchmark", "summarise", "summary_markdown", "within"]

BUDGETS = (200, 400, 800)
TOLERANCES = (0.05, 0.10)


@dataclass
class Task:
    """One benchmark task. ``make_env(method)`` builds the training env (DAgger's may cut runs heading into
    a collision), ``make_test_env()`` the test env; both are called once per worker process."""

    name: str
    make_env: Callable[[str], object]
    make_test_env: Callable[[], object]
    oracle: Callable
    alpha: float
    gamma: float
    frames_per_iteration: int
    iterations: int
    test: str = "return"  # "return" | "assisted"
    test_episodes: int = 10
    test_max_steps: int = 100
    demo_frames: int | None = None
    mistake: Callable | None = field(default=None, repr=False)  # assisted runs: the test-time mistake rule

    def __post_init__(self):
        if self.test not in ("return", "assisted"):
            raise ValueError(f"test must be 'return' or 'assisted', got {self.test!r}")


def within(metric: float, oracle: float, tol: float, test: str) -> bool:
    """Whether a test metric is within ``tol`` of the oracle: a return at most ``tol * |oracle|`` below it,
    or an intervention ratio of at most ``tol``."""
    if metric is None or (isinstance(metric, float) and math.isnan(metric)):
        return False
    if test == "assisted":
        return metric <= tol
    return oracle - metric <= tol * abs(oracle)


_CTX: dict = {}  # inherited by forked workers


def _test(task: Task, policy) -> dict:
    test_env = process_env(f"{task.name}/test", task.make_test_env)
    if task.test == "assisted":
        metrics, _ = assisted_metrics(policy, test_env, task.oracle, task.gamma, task.test_episodes,
                                      task.test_max_steps, _CTX["test_seed"], mistake=task.mistake)
        return {"metric": metrics["intervention_ratio_mean"], "metric_std": metrics["intervention_ratio_std"],
                "test_collision": metrics["test_collision"], "test_success": metrics["test_success"]}
    ret = evaluate(policy, test_env, task.test_episodes, task.test_max_steps, seed=_CTX["test_seed"],
                   seeding="set_seed")  # the committed results' protocol
    return {"metric": ret.mean().item(), "metric_std": ret.std(correction=0).item()}


def _run(job: tuple, ctx: dict | None = None) -> list[dict]:
    adopt_context(_CTX, ctx)
    task_name, method, learner_name, seed = job
    task: Task = _CTX["tasks"][task_name]
    env = process_env(f"{task_name}/train/{method}", lambda: task.make_env(method))
    start = time.perf_counter()
    spec = MethodSpec(method, alpha=task.alpha, gamma=task.gamma, index_kwargs=_CTX["index_kwargs"],
                      mmdil_options=_CTX["mmdil_options"].get(method))
    algo = make_algorithm(spec, env, task.oracle, _CTX["make_learner"][learner_name](), task.frames_per_iteration,
                          seed=seed)
    demo = oracle_demonstrations(env, task.oracle, task.demo_frames or task.frames_per_iteration, seed)
    records = algo.train(task.iterations, demonstrations=demo, on_iteration=iteration_done)
    train_s = time.perf_counter() - start
    rows, queries = [], 0
    for r in records:
        queries += r.queries
        rows.append({"task": task_name, "method": method, "learner": learner_name, "seed": seed, **r.as_dict(),
                     "cumulative_queries": queries, **_test(task, r.policy), **training_safety(r.rollout)})
    for row in rows:
        row["train_wall_s"] = train_s
    return rows


def run_benchmark(tasks: Sequence[Task], methods: Sequence[str], make_learner: dict, seeds: Sequence[int], *,
                  test_seed: int = 10_000, index_kwargs: dict | None = None, mmdil_options: dict | None = None,
                  workers: int = 1, backend: str = "fork", progress: bool = True) -> dict:
    """Every (task, method, learner, seed) run; returns ``{"rows": [...], "oracle": {task: (mean, std)}}``.

    ``make_learner``: name -> factory. ``mmdil_options``: per method name, overrides of MMD-IL's mixture
    options (ablations); ``backend``: as ``experiment.map_jobs``'s. Results do not depend on ``workers`` (every run seeds its envs and learner).
    """
    _CTX.update(tasks={t.name: t for t in tasks}, make_learner=dict(make_learner), test_seed=int(test_seed),
                index_kwargs=index_kwargs, mmdil_options=dict(mmdil_options or {}))
    clear_process_envs()
    oracle = {}
    for t in tasks:
        if t.test == "return":
            ret = evaluate(t.oracle, process_env(f"{t.name}/test", t.make_test_env), t.test_episodes, t.test_max_steps,
                           seed=int(test_seed), seeding="set_seed")
            oracle[t.name] = (ret.mean().item(), ret.std(correction=0).item())
        else:
            oracle[t.name] = (0.0, 0.0)  # the oracle never needs itself
    clear_process_envs()  # workers build their own
    jobs = [(t.name, m, ln, s) for t in tasks for ln in make_learner for m in methods for s in seeds]
    results = map_jobs(_run, jobs, workers, progress, desc="label efficiency", backend=backend, context=_CTX)
    return {"rows": [r for rows in results for r in rows], "oracle": oracle}


def _mean_std(vals: list[float]) -> tuple[float, float]:
    if not vals:
        return float("nan"), float("nan")
    t = torch.tensor(vals, dtype=torch.float64)
    return t.mean().item(), t.std(correction=0).item()


def summarise(results: dict, tests: dict[str, str]) -> list[dict]:
    """One row per (task, learner, method): labels and queries to come within 5 % / 10 % of the oracle
    (per seed, the first iteration that does; mean over the seeds that got there, and how many did), the
    metric at label budgets (per seed, the policy of the last iteration whose cumulative labels fit the
    budget), the final metric and costs, training safety events and wall time."""
    rows, oracle = results["rows"], results["oracle"]
    out = []
    keys = sorted({(r["task"], r["learner"], r["method"]) for r in rows},
                  key=lambda k: (k[0], k[1], list(LABELS).index(k[2]) if k[2] in LABELS else 99, k[2]))
    for task, learner, method in keys:
        sel = [r for r in rows if (r["task"], r["learner"], r["method"]) == (task, learner, method)]
        seeds = sorted({r["seed"] for r in sel})
        per_seed = {s: sorted([r for r in sel if r["seed"] == s], key=lambda r: r["iteration"]) for s in seeds}
        om = oracle[task][0]
        row = {"task": task, "learner": learner, "method": method, "seeds": len(seeds), "oracle": om}
        for tol in TOLERANCES:
            got = [next((r for r in runs if within(r["metric"], om, tol, tests[task])), None) for runs in per_seed.values()]
            hit = [g for g in got if g is not None]
            row[f"labels_to_{tol:.0%}"] = _mean_std([g["cumulative_labels"] for g in hit])[0]
            row[f"queries_to_{tol:.0%}"] = _mean_std([g["cumulative_queries"] for g in hit])[0]
            row[f"reached_{tol:.0%}"] = len(hit)
        for b in BUDGETS:
            vals = []
            for runs in per_seed.values():
                fit = [r for r in runs if r["cumulative_labels"] <= b]
                if fit:
                    vals.append(fit[-1]["metric"])
            row[f"metric_at_{b}"], row[f"metric_at_{b}_std"] = _mean_std(vals) if len(vals) == len(seeds) else (float("nan"), float("nan"))
        last = [runs[-1] for runs in per_seed.values()]
        row["final_metric"], row["final_metric_std"] = _mean_std([r["metric"] for r in last])
        row["final_labels"] = _mean_std([r["cumulative_labels"] for r in last])[0]
        row["final_queries"] = _mean_std([r["cumulative_queries"] for r in last])[0]
        row["final_experts"] = _mean_std([r["num_experts"] for r in last])[0]
        for k in ("train_collision", "train_out_of_track", "train_cut"):
            row[k] = sum(r.get(k, 0) for r in sel)
        row["train_wall_s"] = _mean_std([runs[0]["train_wall_s"] for runs in per_seed.values()])[0]
        out.append(row)
    return out


def _fmt(v, digits=0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:,.{digits}f}"


def summary_markdown(summary: list[dict], tests: dict[str, str]) -> str:
    """The summary as markdown, one table per learner."""
    lines = []
    for learner in sorted({r["learner"] for r in summary}):
        lines += [f"### learner: {learner}", "",
                  "| task | method | labels to 5 % (seeds) | labels to 10 % (seeds) | queries to 5 % | "
                  + " | ".join(f"metric @ {b} labels" for b in BUDGETS)
                  + " | final metric | final labels | final queries | experts | train collisions / departures / cuts | train s/run |",
                  "|" + "---|" * (11 + len(BUDGETS))]
        for r in (x for x in summary if x["learner"] == learner):
            d = 3 if tests[r["task"]] == "assisted" else 1
            n = r["seeds"]
            lines.append(
                f"| {r['task']} (oracle {_fmt(r['oracle'], d)}) | {LABELS.get(r['method'], r['method'])} | "
                f"{_fmt(r['labels_to_5%'])} ({r['reached_5%']}/{n}) | {_fmt(r['labels_to_10%'])} ({r['reached_10%']}/{n}) | "
                f"{_fmt(r['queries_to_5%'])} | "
                + " | ".join(f"{_fmt(r[f'metric_at_{b}'], d)}" for b in BUDGETS)
                + f" | {_fmt(r['final_metric'], d)} ± {_fmt(r['final_metric_std'], d)} | {_fmt(r['final_labels'])} | "
                f"{_fmt(r['final_queries'])} | {_fmt(r['final_experts'], 1)} | "
                f"{r['train_collision']} / {r['train_out_of_track']} / {r['train_cut']} | {_fmt(r['train_wall_s'], 1)} |")
        lines.append("")
    return "\n".join(lines)


def curves(rows: Sequence[dict], task: str, learner: str) -> dict:
    """Per method: mean cumulative labels, mean and std metric over seeds, per iteration."""
    out = {}
    sel = [r for r in rows if r["task"] == task and r["learner"] == learner]
    for m in sorted({r["method"] for r in sel}, key=lambda m: list(LABELS).index(m) if m in LABELS else 99):
        x = {a["iteration"]: a["mean"] for a in aggregate([r for r in sel if r["method"] == m], ["iteration"], "cumulative_labels")}
        y = {a["iteration"]: (a["mean"], a["std"]) for a in aggregate([r for r in sel if r["method"] == m], ["iteration"], "metric")}
        its = sorted(x)
        out[m] = ([x[i] for i in its], [y[i][0] for i in its], [y[i][1] for i in its])
    return out
