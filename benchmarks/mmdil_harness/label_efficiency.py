"""The label-efficiency benchmark: tasks x methods x learners x seeds, test every iteration, tabulate costs.

A *task* is an env family with its oracle, gate thresholds and test protocol. The test metric is either the
undiscounted test return (``test="return"``, higher is better, compared with the oracle's return on the same
test seeds) or, for the navigation tasks, the oracle intervention ratio of assisted test runs
(``test="assisted"``, lower is better, the oracle's own being 0). Cost is counted both ways: oracle queries
(answers asked for) and labels (answers trained on).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import torch

from mmdil_recipes.experiment import (
    MethodSpec,
    adopt_context,
    aggregate,
    clear_process_envs,
    iteration_done,
    make_algorithm,
    make_risk,
    map_jobs,
    process_env,
    read_cell,
)
from mmdil_recipes.methods import LABELS, ROBOT_GATED, MethodName, method_label
from mmdil_recipes.navigation import assisted_metrics, training_safety
from torchrl_mmdil.algorithms import evaluate
from torchrl_mmdil.oracle import oracle_demonstrations

__all__ = [
    "DIGESTS",
    "Task",
    "check_digests",
    "PROTOCOLS",
    "iteration_frames",
    "run_benchmark",
    "summarise",
    "summary_markdown",
    "attention_markdown",
    "within",
    "write_digests",
    "normalised",
    "area_vs_queries",
    "SAFETY_KEYS",
]

BUDGETS = (200, 400, 800)
#: test metrics: the test return (higher is better), the assisted runs' intervention ratio (lower), the success rate
TESTS = ("return", "assisted", "success")
#: the envs' boolean info keys counted per iteration by who was driving (0 where a task has none)
SAFETY_KEYS = ("collision", "out_of_track")
TOLERANCES = (0.05, 0.10)
#: how the methods are made comparable: the same robot steps per iteration, or the same oracle attention
PROTOCOLS = ("equal_steps", "equal_attention")


def iteration_frames(method: str, frames: int, protocol: str = "equal_steps", cap: float = 10.0) -> int:
    """The steps one iteration of ``method`` collects when the task's iterations are ``frames`` steps.

    ``"equal_steps"``: ``frames`` for every method. ``"equal_attention"``: a robot-gated method at a target
    rate r (``"<method>@<r>"``; asked at about a fraction r of its steps) collects ``ceil(frames / r)`` steps,
    at most ``cap * frames``, so that it asks the oracle about as often per iteration as HG-DAgger and DAgger,
    which watch all ``frames`` steps; every other method (those, BC, a fixed alpha) collects ``frames``. D_0 is
    the same for all.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")
    if not (isinstance(cap, (int, float)) and not isinstance(cap, bool) and math.isfinite(cap) and cap >= 1):
        raise ValueError(f"attention_cap must be a number >= 1 (steps per iteration, in units of frames), got {cap!r}")
    rate = MethodName.parse(method).query_rate
    if protocol == "equal_steps" or rate is None:
        return int(frames)
    return int(min(math.ceil(frames / rate - 1e-9), math.floor(cap * frames)))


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
    test: str = "return"  # "return" | "assisted" | "success"
    test_episodes: int = 10
    test_max_steps: int = 100
    demo_frames: int | None = None
    mistake: Callable | None = field(default=None, repr=False)  # assisted runs: the test-time mistake rule

    def __post_init__(self):
        if self.test not in TESTS:
            raise ValueError(f"test must be one of {TESTS}, got {self.test!r}")


def within(metric: float, oracle: float, tol: float, test: str) -> bool:
    """Whether a test metric is within ``tol`` of the oracle: a return at most ``tol * |oracle|`` below it,
    an intervention ratio of at most ``tol``, or a success rate at most ``tol`` below the oracle's."""
    if metric is None or (isinstance(metric, float) and math.isnan(metric)):
        return False
    if test == "assisted":
        return metric <= tol
    if test == "success":
        return oracle - metric <= tol + 1e-9
    return oracle - metric <= tol * abs(oracle)


_CTX: dict = {}  # inherited by forked workers


def _test(task: Task, policy) -> dict:
    test_env = process_env(f"{task.name}/test", task.make_test_env)
    if task.test == "assisted":
        metrics, _ = assisted_metrics(
            policy,
            test_env,
            task.oracle,
            task.gamma,
            task.test_episodes,
            task.test_max_steps,
            _CTX["test_seed"],
            mistake=task.mistake,
        )
        return {
            "metric": metrics["intervention_ratio_mean"],
            "metric_std": metrics["intervention_ratio_std"],
            "test_collision": metrics["test_collision"],
            "test_success": metrics["test_success"],
        }
    if task.test == "success":  # episode j from reset(seed=test_seed + j), as a gymnasium loop would
        out = evaluate(policy, test_env, task.test_episodes, task.test_max_steps, seed=_CTX["test_seed"], details=True)
        return {
            "metric": out["success"].mean().item(),
            "metric_std": out["success"].std(correction=0).item(),
            "test_return": out["return"].mean().item(),
            "test_length": out["length"].float().mean().item(),
        }
    ret = evaluate(
        policy, test_env, task.test_episodes, task.test_max_steps, seed=_CTX["test_seed"], seeding="set_seed"
    )  # the committed results' protocol
    return {"metric": ret.mean().item(), "metric_std": ret.std(correction=0).item()}


def _run(job: tuple, ctx: dict | None = None) -> list[dict]:
    adopt_context(_CTX, ctx)
    task_name, method, learner_name, seed = job
    task: Task = _CTX["tasks"][task_name]
    env = process_env(f"{task_name}/train/{method}", lambda: task.make_env(method))
    start = time.perf_counter()
    have = env.full_observation_spec.keys(True, True)
    present = tuple(k for k in SAFETY_KEYS if k in have)  # the loops refuse a flag the env lacks
    absent = {f"{k}_{who}": 0 for k in SAFETY_KEYS if k not in have for who in ("learner", "oracle")}  # 0: none
    spec = MethodSpec(
        method,
        alpha=task.alpha,
        gamma=task.gamma,
        index_kwargs=_CTX["index_kwargs"],
        mmdil_options=_CTX["mmdil_options"].get(method),
        gate_options=_CTX["gate_options"].get(method),
    )
    algo = make_algorithm(
        spec,
        env,
        task.oracle,
        _CTX["make_learner"][learner_name](),
        iteration_frames(method, task.frames_per_iteration, _CTX["protocol"], _CTX["attention_cap"]),
        seed=seed,
        safety_keys=present,
    )
    demo = oracle_demonstrations(env, task.oracle, task.demo_frames or task.frames_per_iteration, seed)
    records = algo.train(task.iterations, demonstrations=demo, on_iteration=iteration_done)
    train_s = time.perf_counter() - start
    rows, tested = [], None
    for r in records:
        # an iteration that added no label left the policy as it was (nothing absorbed, nothing refit): its test
        # is the previous iteration's, the same numbers (retest_unchanged=True tests it again: the check)
        if tested is None or r.labels or _CTX["retest_unchanged"]:
            tested = _test(task, r.policy)
        rows.append(
            {
                "task": task_name,
                "method": method,
                "learner": learner_name,
                "seed": seed,
                **r.as_dict(),
                **r.burden(),
                **absent,
                **tested,
                **training_safety(r.rollout),
                "fit_s": r.fit_s,
            }
        )
    for row in rows:
        row["train_wall_s"] = train_s
    return rows


def run_benchmark(
    tasks: Sequence[Task],
    methods: Sequence[str],
    make_learner: dict,
    seeds: Sequence[int],
    *,
    test_seed: int = 10_000,
    index_kwargs: dict | None = None,
    mmdil_options: dict | None = None,
    gate_options: dict | None = None,
    protocol: str = "equal_steps",
    attention_cap: float = 10.0,
    workers: int = 1,
    backend: str = "fork",
    progress: bool = True,
    reuse: dict | None = None,
    retest_unchanged: bool = False,
) -> dict:
    """Every (task, method, learner, seed) run; returns ``{"rows": [...], "oracle": {task: (mean, std)}}``.

    ``make_learner``: name -> factory. ``mmdil_options``: per method name, overrides of MMD-IL's mixture
    options (ablations); ``gate_options``: per method name, a robot-gated method's gate options
    (``always_ask_novel``, ``hold``); ``protocol`` / ``attention_cap``: the steps each method collects per
    iteration (:func:`iteration_frames`); ``backend``: as ``experiment.map_jobs``'s. Results do not depend on ``workers`` (every run seeds its envs and learner).
    ``reuse``: ``(task, method, learner, seed) -> rows`` of runs done before with the same settings
    (:func:`read_runs`); those jobs are not run again and their rows take their place in the job order.
    ``retest_unchanged``: test the policy of an iteration that added no label again (False: its rows take the
    previous iteration's test numbers, which are what a test again gives: that policy is the previous one).
    """
    if not isinstance(retest_unchanged, bool):
        raise ValueError(f"retest_unchanged must be True or False, got {retest_unchanged!r}")
    for method in methods:  # every setting checked before any oracle is asked (a bad one found late loses runs)
        MethodSpec(
            method,
            mmdil_options=(mmdil_options or {}).get(method),
            gate_options=(gate_options or {}).get(method),
        )
        iteration_frames(method, 1, protocol, attention_cap)
        name = MethodName.parse(method)
        if name.tag is not None and not ((mmdil_options or {}).get(method) or (gate_options or {}).get(method)):
            raise ValueError(f"method {method!r} has a tag but no mmdil_options / gate_options say what it changes")
    _CTX.update(
        tasks={t.name: t for t in tasks},
        make_learner=dict(make_learner),
        test_seed=int(test_seed),
        index_kwargs=index_kwargs,
        mmdil_options=dict(mmdil_options or {}),
        gate_options=dict(gate_options or {}),
        protocol=protocol,
        attention_cap=attention_cap,
        retest_unchanged=retest_unchanged,
    )
    clear_process_envs()
    risky = [m for m in methods if "risk_rate" in ((gate_options or {}).get(m) or {})]
    for t in tasks if risky else ():  # a risk gate needs the task's flags: found before any oracle is asked
        try:
            make_risk(process_env(f"{t.name}/test", t.make_test_env), SAFETY_KEYS)
        except ValueError as e:
            raise ValueError(f"task {t.name!r}, methods {risky}: {e}") from None
    oracle = {}
    for t in tasks:
        if t.test == "success":
            out = evaluate(
                t.oracle,
                process_env(f"{t.name}/test", t.make_test_env),
                t.test_episodes,
                t.test_max_steps,
                seed=int(test_seed),
                details=True,
            )
            oracle[t.name] = (out["success"].mean().item(), out["success"].std(correction=0).item())
        elif t.test == "return":
            ret = evaluate(
                t.oracle,
                process_env(f"{t.name}/test", t.make_test_env),
                t.test_episodes,
                t.test_max_steps,
                seed=int(test_seed),
                seeding="set_seed",
            )
            oracle[t.name] = (ret.mean().item(), ret.std(correction=0).item())
        else:
            oracle[t.name] = (0.0, 0.0)  # the oracle never needs itself
    clear_process_envs()  # workers build their own
    jobs = [(t.name, m, ln, s) for t in tasks for ln in make_learner for m in methods for s in seeds]
    reuse = reuse or {}
    todo = [j for j in jobs if j not in reuse]
    results = dict(
        zip(todo, map_jobs(_run, todo, workers, progress, desc="label efficiency", backend=backend, context=_CTX))
    )
    return {"rows": [r for j in jobs for r in (reuse[j] if j in reuse else results[j])], "oracle": oracle}


def _raw_runs(run_dir) -> dict:
    """``(task, method, learner, seed) -> rows`` of a finished run's ``iterations.csv`` as its cells' text."""
    path = Path(run_dir) / "iterations.csv"
    if not path.is_file():
        raise ValueError(f"reuse: {run_dir} has no iterations.csv")
    runs: dict = {}
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            row = {k: v for k, v in r.items() if v != ""}
            job = (row.get("task"), row.get("method"), row.get("learner"), read_cell(row.get("seed", "")))
            runs.setdefault(job, []).append(row)
    return runs


def read_runs(run_dir) -> dict:
    """``(task, method, learner, seed) -> rows`` from a finished run's ``iterations.csv`` (empty cells left out,
    as the keys a run did not write)."""
    return {job: [{k: read_cell(v) for k, v in r.items()} for r in rows] for job, rows in _raw_runs(run_dir).items()}


#: the file beside iterations.csv with one sha256 per run of its rows (what a reuse checks before it reads a run)
DIGESTS = "digests.json"


def _digest(rows: list[dict]) -> str:
    return hashlib.sha256(json.dumps([sorted(r.items()) for r in rows]).encode()).hexdigest()


def write_digests(run_dir) -> None:
    """Write ``run_dir/digests.json``: the sha256 of each run's rows of ``run_dir/iterations.csv`` as written."""
    runs = [[*job, _digest(rows)] for job, rows in sorted(_raw_runs(run_dir).items(), key=lambda kv: str(kv[0]))]
    text = json.dumps({"format": "mmdil_harness.label_efficiency digests", "runs": runs}, indent=0)
    (Path(run_dir) / DIGESTS).write_text(text + "\n")


def check_digests(run_dir) -> bool:
    """False when ``run_dir`` has no digests file (rows written before digests were); raises ``ValueError`` naming
    the first run whose rows are not the ones written (a cell edited by hand, a row added or removed) or that has
    no digest, and a digests file that cannot be read."""
    path = Path(run_dir) / DIGESTS
    if not path.is_file():
        return False
    try:
        saved = {tuple(e[:4]): e[4] for e in json.loads(path.read_text())["runs"]}
    except (ValueError, KeyError, TypeError, IndexError) as e:
        raise ValueError(f"reuse: {path} cannot be read ({type(e).__name__}: {e})") from e
    for job, rows in _raw_runs(run_dir).items():
        if job not in saved:
            raise ValueError(f"reuse: run {job} of {Path(run_dir) / 'iterations.csv'} has no digest in {path}")
        if _digest(rows) != saved[job]:
            raise ValueError(
                f"reuse: the rows of run {job} in {Path(run_dir) / 'iterations.csv'} are not the ones written (their "
                f"sha256 differs from {path}: edited by hand?); rerun it, or leave {run_dir} out of reuse"
            )
    return True


def differing_rows(got: list[dict], want: list[dict], ignore: Sequence[str] = ("train_wall_s", "fit_s")) -> list[str]:
    """Where two runs' rows differ as ``write_csv`` would write them (the wall time aside)."""

    def text(rows):
        return [{k: str(v) for k, v in r.items() if v is not None and k not in ignore} for r in rows]

    a, b = text(got), text(want)
    if len(a) != len(b):
        return [f"{len(a)} rows, reused {len(b)}"]
    return [
        f"iteration {x.get('iteration')}: {k} {x.get(k)!r} vs {y.get(k)!r}"
        for x, y in zip(a, b)
        for k in sorted(set(x) | set(y))
        if x.get(k) != y.get(k)
    ]


def _mean_std(vals: list[float]) -> tuple[float, float]:
    if not vals:
        return float("nan"), float("nan")
    t = torch.tensor(vals, dtype=torch.float64)
    return t.mean().item(), t.std(correction=0).item()


def _order(method: str) -> tuple:
    name = MethodName.parse(method)
    base = str(name.without_rate)
    first = list(LABELS).index(base) if base in LABELS else 99
    if name.tag is not None:  # a variant beside its method
        first = list(LABELS).index(name.base) + 0.5
    return (first, name.query_rate or 0.0, method)


def normalised(metric: float, start: float, oracle: float) -> float:
    """How far a test metric got from pi_0's (``start``) to the oracle's: 0 at pi_0, 1 at the oracle, clipped
    to [-1, 1] (1 where pi_0 is already the oracle's equal)."""
    gap = oracle - start
    if abs(gap) < 1e-9:
        return 1.0
    return max(-1.0, min(1.0, (metric - start) / gap))


def area_vs_queries(runs: list[dict], start: float, oracle: float, horizon: float) -> float:
    """The mean normalised metric over ``[0, horizon]`` oracle queries: at q queries, the metric of the run's
    last iteration with at most q cumulative queries (pi_0's below D_0's, the final one past the run's end),
    integrated over q and divided by ``horizon``."""
    if horizon <= 0:
        return float("nan")
    area, q, y = 0.0, 0.0, normalised(runs[0]["metric"], start, oracle)
    for r in runs:
        x = min(r["cumulative_queries"], horizon)
        if x > q:
            area += y * (x - q)
            q = x
        y = normalised(r["metric"], start, oracle)
    return (area + y * (horizon - q)) / horizon


def summarise(results: dict, tests: dict[str, str]) -> list[dict]:
    """One row per (task, learner, method): labels and queries to come within 5 % / 10 % of the oracle
    (per seed, the first iteration that does; mean over the seeds that got there, and how many did), the
    metric at label budgets (per seed, the policy of the last iteration whose cumulative labels fit the
    budget), the final metric and costs, training safety events and wall time."""
    rows, oracle = results["rows"], results["oracle"]
    out = []
    keys = sorted({(r["task"], r["learner"], r["method"]) for r in rows}, key=lambda k: (k[0], k[1], *_order(k[2])))
    start, horizon = {}, {}  # per (task, learner): pi_0's mean metric; per (task, learner, rate): the AUC's horizon
    for task, learner in {(k[0], k[1]) for k in keys}:
        start[task, learner] = _mean_std(
            [r["metric"] for r in rows if (r["task"], r["learner"], r["iteration"]) == (task, learner, 0)]
        )[0]
    finals: dict = {}  # (task, learner, method, seed) -> the run's final cumulative queries
    for r in rows:
        k = (r["task"], r["learner"], r["method"], r["seed"])
        finals[k] = max(finals.get(k, 0), r["cumulative_queries"])
    # the horizon: the most queries of a robot-gated run at that rate
    for (task, learner, method, _), q in finals.items():
        name = MethodName.parse(method)
        if str(name.without_rate) in ROBOT_GATED and name.rate:
            horizon[task, learner, name.rate] = max(horizon.get((task, learner, name.rate), 0.0), q)
    for task, learner, method in keys:
        sel = [r for r in rows if (r["task"], r["learner"], r["method"]) == (task, learner, method)]
        seeds = sorted({r["seed"] for r in sel})
        per_seed = {s: sorted([r for r in sel if r["seed"] == s], key=lambda r: r["iteration"]) for s in seeds}
        om = oracle[task][0]
        row = {"task": task, "learner": learner, "method": method, "seeds": len(seeds), "oracle": om}
        for tol in TOLERANCES:
            got = [
                next((r for r in runs if within(r["metric"], om, tol, tests[task])), None) for runs in per_seed.values()
            ]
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
            row[f"metric_at_{b}"], row[f"metric_at_{b}_std"] = (
                _mean_std(vals) if len(vals) == len(seeds) else (float("nan"), float("nan"))
            )
        last = [runs[-1] for runs in per_seed.values()]
        row["final_metric"], row["final_metric_std"] = _mean_std([r["metric"] for r in last])
        row["final_labels"] = _mean_std([r["cumulative_labels"] for r in last])[0]
        row["final_queries"] = _mean_std([r["cumulative_queries"] for r in last])[0]
        row["final_experts"] = _mean_std([r["num_experts"] for r in last])[0]
        for k in ("train_collision", "train_out_of_track", "train_cut"):
            row[k] = sum(r.get(k, 0) for r in sel)
        rates = [
            sum(r.get("queries", 0) for r in runs if r["iteration"] >= 2)
            / max(1, sum(r.get("steps", 0) for r in runs if r["iteration"] >= 2))
            for runs in per_seed.values()
        ]
        row["query_rate_after_1"] = _mean_std(rates)[0]
        row["query_rate_after_1_min"], row["query_rate_after_1_max"] = (
            (min(rates), max(rates)) if rates else (float("nan"),) * 2
        )
        training = [[r for r in runs if r["iteration"] >= 1] for runs in per_seed.values()]  # D_0 aside
        steps = [sum(r.get("steps", 0) for r in runs) for runs in training]
        row["training_steps"] = _mean_std(steps)[0]
        row["robot_driven"] = _mean_std(
            [1 - sum(r.get("interventions", 0) for r in runs) / n for runs, n in zip(training, steps) if n]
        )[0]  # the share of training steps the learner's action was executed
        row["switches_per_1000"] = _mean_std(
            [1000 * sum(r.get("context_switches", 0) for r in runs) / n for runs, n in zip(training, steps) if n]
        )[0]  # robot -> oracle hand-overs per 1,000 training steps
        row["final_context_switches"] = _mean_std([r.get("cumulative_context_switches", float("nan")) for r in last])[0]
        row["final_interventions"] = _mean_std([r.get("cumulative_interventions", float("nan")) for r in last])[0]
        h = horizon.get((task, learner, MethodName.parse(method).rate or ""))
        row["auc_queries"] = (
            _mean_std([area_vs_queries(runs, start[task, learner], om, h) for runs in per_seed.values()])[0]
            if h
            else float("nan")
        )
        for k in SAFETY_KEYS:
            for who in ("learner", "oracle"):
                row[f"train_{k}_{who}"] = sum(r.get(f"{k}_{who}", 0) for r in sel)
        row["train_wall_s"] = _mean_std([runs[0]["train_wall_s"] for runs in per_seed.values()])[0]
        fits = [sum(r["fit_s"] for r in runs) for runs in per_seed.values() if all("fit_s" in r for r in runs)]
        row["fit_s"] = _mean_std(fits)[0]  # seconds fitting per run (NaN for runs made before it was recorded)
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
        lines += [
            f"### learner: {learner}",
            "",
            "| task | method | labels to 5 % (seeds) | labels to 10 % (seeds) | queries to 5 % | "
            + " | ".join(f"metric @ {b} labels" for b in BUDGETS)
            + " | final metric | final labels | final queries | experts | train collisions / departures / cuts | train s/run | of it fitting |",
            "|" + "---|" * (12 + len(BUDGETS)),
        ]
        for r in (x for x in summary if x["learner"] == learner):
            d = 3 if tests[r["task"]] == "assisted" else 2 if tests[r["task"]] == "success" else 1
            n = r["seeds"]
            lines.append(
                f"| {r['task']} (oracle {_fmt(r['oracle'], d)}) | {method_label(r['method'])} | "
                f"{_fmt(r['labels_to_5%'])} ({r['reached_5%']}/{n}) | {_fmt(r['labels_to_10%'])} ({r['reached_10%']}/{n}) | "
                f"{_fmt(r['queries_to_5%'])} | "
                + " | ".join(f"{_fmt(r[f'metric_at_{b}'], d)}" for b in BUDGETS)
                + f" | {_fmt(r['final_metric'], d)} ± {_fmt(r['final_metric_std'], d)} | {_fmt(r['final_labels'])} | "
                f"{_fmt(r['final_queries'])} | {_fmt(r['final_experts'], 1)} | "
                f"{r['train_collision']} / {r['train_out_of_track']} / {r['train_cut']} | {_fmt(r['train_wall_s'], 1)} | "
                f"{_fmt(r['fit_s'], 1)} |"
            )
        lines.append("")
    return "\n".join(lines)


def attention_markdown(summary: list[dict], tests: dict[str, str]) -> str:
    """The oracle's burden per method, one table per learner: realised query rate after the first iteration
    (mean over seeds, [min, max] over them), area under the normalised-metric-vs-queries curve (robot-gated
    methods at a query rate), final metric, queries, labels, take-overs, context switches, training
    collisions by who drove."""
    lines = []
    for learner in sorted({r["learner"] for r in summary}):
        lines += [
            f"### learner: {learner}",
            "",
            "| task | method | query rate after it. 1 [seeds] | AUC vs queries | final metric | queries | labels | "
            "take-overs | context switches | training steps | robot drives | switches / 1,000 steps | "
            "train collisions (learner / oracle driving) |",
            "|" + "---|" * 13,
        ]
        for r in (x for x in summary if x["learner"] == learner):
            d = 3 if tests[r["task"]] == "assisted" else 2 if tests[r["task"]] == "success" else 1
            lines.append(
                f"| {r['task']} | {method_label(r['method'])} | {_fmt(r['query_rate_after_1'], 3)} "
                f"[{_fmt(r['query_rate_after_1_min'], 3)}, {_fmt(r['query_rate_after_1_max'], 3)}] | {_fmt(r['auc_queries'], 3)} | "
                f"{_fmt(r['final_metric'], d)} ± {_fmt(r['final_metric_std'], d)} | {_fmt(r['final_queries'])} | "
                f"{_fmt(r['final_labels'])} | {_fmt(r['final_interventions'])} | {_fmt(r['final_context_switches'])} | "
                f"{_fmt(r['training_steps'])} | {_fmt(r['robot_driven'], 2)} | {_fmt(r['switches_per_1000'], 1)} | "
                f"{r['train_collision_learner']} / {r['train_collision_oracle']} |"
            )
        lines.append("")
    return "\n".join(lines)


def curves(rows: Sequence[dict], task: str, learner: str, x_key: str = "cumulative_labels") -> dict:
    """Per method: mean cumulative labels (or ``x_key``), mean and std metric over seeds, per iteration."""
    out = {}
    sel = [r for r in rows if r["task"] == task and r["learner"] == learner]
    for m in sorted({r["method"] for r in sel}, key=_order):
        x = {a["iteration"]: a["mean"] for a in aggregate([r for r in sel if r["method"] == m], ["iteration"], x_key)}
        y = {
            a["iteration"]: (a["mean"], a["std"])
            for a in aggregate([r for r in sel if r["method"] == m], ["iteration"], "metric")
        }
        its = sorted(x)
        out[m] = ([x[i] for i in its], [y[i][0] for i in its], [y[i][1] for i in its])
    return out
