"""Label efficiency across tasks: python benchmarks/label_efficiency.py

MMD-IL (default and paper variants), HG-DAgger, DAgger and BC, and the robot-gated methods at target query
rates (``mmdil@0.2``: MMD-IL default asking at 20 % of the steps; ``gated_mmd``/``gated_ensemble``/``gated_knn``:
one learner on all labels behind the MMD, bootstrap-ensemble or k-NN novelty gate), with decision trees and MLPs, over seeds,
on the car (the paper's, and with training noise), three gymnasium tasks with scripted oracles (Pendulum-v1,
MountainCarContinuous-v0, LunarLanderContinuous-v3) and the two wheelchair tasks. Every iteration's policy is tested on the same test
seeds. Writes to ``out_dir`` (default outputs/label_efficiency; the committed results:
``out_dir=benchmarks/results/label_efficiency``): iterations.csv (every run and
iteration), summary.csv and summary.md (labels and queries to come within 5 % / 10 % of the oracle, metric
at label budgets, final metric, training safety, wall time), attention.md (realised query rate, area under the
metric-vs-queries curve, take-overs, context switches, collisions by who drove), oracles.md and two PNGs per task
(metric vs labels, and vs queries).
Overrides as usual, e.g. ``task_names=[car,pendulum] learner_names=[tree] seeds=2``; the ablations of the
mixture options: ``--config-name label_efficiency_ablation`` (and ``label_efficiency_ablation_wheelchair``).
"""

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parents[1] / "recipes" / "config", "label_efficiency")

# isort: split
import hydra
from omegaconf import DictConfig, OmegaConf

from mmdil_harness.label_efficiency import (
    DIGESTS,
    Task,
    attention_markdown,
    check_digests,
    curves,
    differing_rows,
    read_runs,
    run_benchmark,
    summarise,
    summary_markdown,
    write_digests,
)
from mmdil_recipes.experiment import write_csv, write_versions
from mmdil_recipes.methods import MethodName
from mmdil_recipes.navigation import danger_rule
from mmdil_recipes.plots import plot_label_curves
from mmdil_recipes.wiring import make_env, make_learner, make_oracle, make_test_env, setup
from torchrl_mmdil._checks import check_int


def build_task(name: str, c: DictConfig, cfg: DictConfig) -> Task:
    mistake = danger_rule(cfg.danger, c.oracle_key) if c.test == "assisted" else None
    return Task(
        name=name,
        make_env=lambda method: make_env(c, method),
        make_test_env=lambda: make_test_env(c, c.test_episodes),
        oracle=make_oracle(c),
        alpha=float(c.alpha),
        gamma=float(c.gamma),
        frames_per_iteration=int(c.frames_per_iteration),
        iterations=int(cfg.iterations or c.iterations),
        test=c.test,
        test_episodes=int(c.test_episodes),
        test_max_steps=int(c.max_steps),
        demo_frames=c.get("demo_frames"),
        mistake=mistake,
    )


#: the settings that choose which runs to make (and where, how fast): not part of what a reused run must match
SELECTION = (
    "task_names",
    "learner_names",
    "methods",
    "seeds",
    "seed",
    "workers",
    "parallel",
    "out_dir",
    "reuse",
    "reuse_check",
    "reuse_learners",
    "threads",
    "retest_unchanged",
    "hydra",
)


#: settings added since results were committed, and the value a config.yaml without them was run with
ADDED = {"gate_options": {}, "protocol": "equal_steps", "attention_cap": 10}
#: the settings only the robot-gated methods at a rate depend on (their steps per iteration)
PROTOCOL = ("protocol", "attention_cap")
#: per method name: a run depends only on its own method's entry
PER_METHOD = ("mmdil_options", "gate_options")


def settings(cfg: DictConfig) -> dict:
    """What a run's rows depend on: the resolved config without :data:`SELECTION` (written to config.yaml)."""
    return {k: v for k, v in OmegaConf.to_container(cfg, resolve=True).items() if k not in SELECTION}


def _same_but_learners(theirs: dict, mine: dict) -> tuple[list[str], set[str]]:
    """The settings two runs differ in apart from ``learners``, the protocol and the per-method options, and the
    learners whose configs differ (a run with a learner whose config is the same is reusable; one whose learner
    changed is not). The protocol (:data:`PROTOCOL`) and the per-method options (:func:`_same_method_options`)
    are compared per run in :func:`reused_runs`."""
    theirs = {**ADDED, **theirs}
    differ = {k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k)}
    keys = sorted(differ - {"learners", *PROTOCOL, *PER_METHOD})
    a, b = theirs.get("learners", {}), mine.get("learners", {})
    return keys, {n for n in set(a) | set(b) if a.get(n) != b.get(n)}


def _same_method_options(theirs: dict, mine: dict, method: str) -> bool:
    theirs = {**ADDED, **theirs}
    return all((theirs.get(k) or {}).get(method) == (mine.get(k) or {}).get(method) for k in PER_METHOD)


def reused_runs(cfg: DictConfig, jobs: list) -> tuple[dict, dict]:
    """The runs of ``cfg.reuse`` directories that stand in for jobs of this run, and those of them rerun as a
    check (``reuse_check`` of each directory's, spread evenly over the job order). A directory's ``config.yaml`` (written by every
    run) must equal this run's settings outside :data:`SELECTION`; without one, only the check vouches."""
    done: dict = {}
    n = check_int("reuse_check", cfg.reuse_check, 0)
    check: dict = {}
    mine = settings(cfg)
    only = cfg.get("reuse_learners")
    if only is not None:
        if isinstance(only, str) or not all(isinstance(n, str) and n in cfg.learner_names for n in only):
            raise SystemExit(
                f"reuse_learners must be a list of names in learner_names {list(cfg.learner_names)} "
                f"(e.g. reuse_learners=[tree]), got {only!r}"
            )
        only = set(only)
    for d in cfg.reuse:
        saved = Path(d) / "config.yaml"
        changed: set = set()
        # a directory without a config.yaml predates the protocol and the per-method options: it ran their defaults
        theirs = OmegaConf.to_container(OmegaConf.load(saved), resolve=True) if saved.is_file() else dict(ADDED)
        protocol_changed = theirs.get("protocol", ADDED["protocol"]) != mine.get("protocol") or (
            mine.get("protocol") == "equal_attention"
            and theirs.get("attention_cap", ADDED["attention_cap"]) != mine.get("attention_cap")
        )  # the steps a method at a rate collects differ (the cap matters only at equal attention)
        if protocol_changed:
            print(f"reuse: {d} ran another protocol: its runs of methods at a query rate are made again")
        if saved.is_file():
            keys, changed = _same_but_learners(theirs, mine)
            if keys:
                raise SystemExit(f"reuse: {d} was run with other settings ({', '.join(keys)})")
            if changed:
                print(f"reuse: {d} ran learners {sorted(changed)} with other settings: their runs are made again")
        elif n < 1:
            raise SystemExit(f"reuse: {d} has no config.yaml: it needs reuse_check >= 1")
        else:
            print(f"reuse: {d} has no config.yaml; its runs are vouched for by the {n} rerun as a check")
        try:
            digested = check_digests(d)  # a run's rows edited since they were written are refused, checked or not
        except ValueError as e:
            raise SystemExit(str(e)) from None
        if not digested:  # a rerun as a check vouches only for the runs it reruns, not for the rows read beside it
            raise SystemExit(
                f"reuse: {d} has no {DIGESTS}: its rows cannot be checked against what was written; rerun them "
                f"(leave {d} out of reuse=)"
            )
        runs = {
            j: r
            for j, r in read_runs(d).items()
            if j[2] not in changed
            and (only is None or j[2] in only)
            and not (protocol_changed and MethodName.parse(j[1]).query_rate is not None)
        }
        other = sorted({j[1] for j in runs if not _same_method_options(theirs, mine, j[1])})
        if other:
            print(f"reuse: {d} ran {other} with other mmdil_options / gate_options: their runs are made again")
        runs = {j: r for j, r in runs.items() if j[1] not in other}
        if twice := sorted(set(runs) & set(done)):
            raise SystemExit(f"reuse: {d} holds runs another reuse directory holds too, e.g. {twice[0]}")
        mine_there = [j for j in jobs if j in runs]
        step = max(1, len(mine_there) // n) if n else 1  # n of each directory's runs, spread over the job order
        check.update({j: runs[j] for j in mine_there[::step][:n]})
        done.update(runs)
    reuse = {j: done[j] for j in jobs if j in done and j not in check}
    print(f"reuse: {len(reuse)} of {len(jobs)} runs read from {list(cfg.reuse)}; {len(check)} rerun as a check")
    return reuse, check


@hydra.main(version_base="1.3", config_path="../recipes/config", config_name="label_efficiency")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    start = time.perf_counter()
    setup(cfg)
    out = Path(cfg.out_dir)
    for name in cfg.task_names:
        if name not in cfg.tasks:
            raise ValueError(f"task_names: unknown task {name!r}; known: {sorted(cfg.tasks)}")
    for name in cfg.learner_names:
        if name not in cfg.learners:
            raise ValueError(f"learner_names: unknown learner {name!r}; known: {sorted(cfg.learners)}")
        try:  # every learner built once now: a bad option is named before the first run, not after nine
            make_learner(cfg.learners[name])
        except Exception as e:  # noqa: BLE001 - hydra wraps the learner's own error
            raise ValueError(f"learners.{name}: {e}") from e
    tasks = [build_task(n, cfg.tasks[n], cfg) for n in cfg.task_names]
    tests = {t.name: t.test for t in tasks}
    seeds = range(int(cfg.seed), int(cfg.seed) + int(cfg.seeds))
    jobs = [(t.name, m, ln, s) for t in tasks for ln in cfg.learner_names for m in cfg.methods for s in seeds]
    reuse, check = reused_runs(cfg, jobs)

    def run(skip: dict) -> dict:  # every job not in skip (whose rows stand in for it)
        return run_benchmark(
            tasks,
            list(cfg.methods),
            {n: (lambda n=n: make_learner(cfg.learners[n])) for n in cfg.learner_names},
            seeds=seeds,
            test_seed=int(cfg.test_seed),
            index_kwargs=OmegaConf.to_container(cfg.index, resolve=True),
            mmdil_options=OmegaConf.to_container(cfg.mmdil_options, resolve=True),
            gate_options=OmegaConf.to_container(cfg.gate_options, resolve=True),
            protocol=cfg.protocol,
            attention_cap=cfg.attention_cap,
            workers=int(cfg.workers),
            backend=cfg.parallel,
            reuse=skip,
            retest_unchanged=cfg.retest_unchanged,
        )

    if check:  # the reused runs rerun as a check come first: a mismatch stops before the long part
        placeholder = {j: [] for j in jobs if j not in check}
        rows = run(placeholder)["rows"]
        for job, want in check.items():
            got = [r for r in rows if (r["task"], r["method"], r["learner"], r["seed"]) == job]
            if diff := differing_rows(got, want):
                raise SystemExit(
                    f"reuse: run {job} gives other rows than the reused ones (other settings or code?): "
                    + "; ".join(diff[:5])
                )
            reuse[job] = got
    results = run(reuse)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(OmegaConf.to_yaml(settings(cfg)))
    write_csv(results["rows"], out / "iterations.csv")
    write_versions(out)
    write_digests(out)
    summary = summarise(results, tests)
    write_csv(summary, out / "summary.csv")
    for t in tasks:
        assisted = t.test == "assisted"
        ylabel = {
            "assisted": "oracle intervention ratio (assisted test runs)",
            "return": "test return",
            "success": "test success rate",
        }[t.test]
        plot_label_curves(
            {ln: curves(results["rows"], t.name, ln) for ln in cfg.learner_names},
            out / f"{t.name}.png",
            title=t.name,
            oracle=results["oracle"][t.name][0],
            ylabel=ylabel,
            higher_is_better=not assisted,
        )
        plot_label_curves(
            {ln: curves(results["rows"], t.name, ln, "cumulative_queries") for ln in cfg.learner_names},
            out / f"{t.name}_queries.png",
            title=t.name,
            oracle=results["oracle"][t.name][0],
            ylabel=ylabel,
            higher_is_better=not assisted,
            xlabel="cumulative oracle queries (answers asked for)",
        )
    wall = time.perf_counter() - start
    reused = (
        f" for the runs made here ({len(check)} of them reruns of reused runs, as a check); {len(reuse) - len(check)} "
        f"runs were read from {list(cfg.reuse)} (their own times: train_wall_s)"
        if reuse
        else ""
    )
    head = (
        f"{cfg.seeds} seeds, methods {list(cfg.methods)}, learners {list(cfg.learner_names)}; "
        f"wall time {wall:.0f} s with {cfg.workers} workers{reused}. 'labels to 5 %': mean cumulative labels (answers "
        "trained on, D_0 included) at the first iteration whose test metric is within 5 % of the oracle's "
        "(return tasks) or whose intervention ratio is <= 0.05 (wheelchair)"
        + (
            ", or whose success rate is at most 0.05 below the oracle's (success tasks)"
            if "success" in tests.values()
            else ""
        )
        + ", over the seeds that got there; "
        "'metric @ B labels': the policy of the last iteration with at most B labels.\n\n"
    )
    (out / "summary.md").write_text(head + summary_markdown(summary, tests))
    (out / "attention.md").write_text(
        f"The oracle's burden ({cfg.seeds} seeds). 'query rate after it. 1': queries / steps over iterations 2 on, mean "
        "over seeds [min, max]; 'AUC vs queries': the normalised test metric (0 = pi_0, 1 = the oracle) averaged over "
        "0 .. Q oracle queries, Q the most queries any robot-gated run at that rate made on that task and learner; "
        "counts are the final cumulative ones, means over seeds; collisions summed over seeds.\n\n"
        + attention_markdown(summary, tests)
    )
    orc = ["| task | oracle test metric (mean ± std over test episodes) | test episodes |", "|---|---|---|"]
    orc += [
        f"| {t.name} | {results['oracle'][t.name][0]:.2f} ± {results['oracle'][t.name][1]:.2f}"
        f"{' (success rate)' if t.test == 'success' else ''} | {t.test_episodes} |"
        for t in tasks
        if t.test in ("return", "success")
    ]
    (out / "oracles.md").write_text("\n".join(orc) + "\n")
    print(summary_markdown(summary, tests))
    print(f"wrote {out}/ in {wall:.0f} s")


if __name__ == "__main__":
    main()
