"""The label-efficiency benchmark: its summary arithmetic on hand-made rows, and the script end to end."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
from forkserver import ForkServer

from mmdil_harness.label_efficiency import area_vs_queries, normalised, summarise, within, write_digests

ROOT = Path(__file__).resolve().parents[1]
#: the benchmark script run as fresh processes forked from one that imported torch & co. once (tests/forkserver.py)
SCRIPTS = ForkServer()


@pytest.fixture(scope="module", autouse=True)
def _close_the_fork_server():
    yield
    SCRIPTS.close()


def test_within_both_ways():
    assert within(-104.0, -100.0, 0.05, "return") and not within(-106.0, -100.0, 0.05, "return")
    assert within(95.5, 100.0, 0.05, "return") and not within(94.0, 100.0, 0.05, "return")
    assert within(0.05, 0.0, 0.05, "assisted") and not within(0.06, 0.0, 0.05, "assisted")
    assert not within(float("nan"), -100.0, 0.5, "return")


def rows(method, seed, metrics, labels, queries, steps=100):
    return [
        {
            "task": "t",
            "learner": "tree",
            "method": method,
            "seed": seed,
            "iteration": i,
            "metric": m,
            "cumulative_labels": l,
            "cumulative_queries": q,
            "queries": q - (queries[i - 1] if i else 0),
            "steps": steps,
            "num_experts": 1,
            "train_collision": 0,
            "train_out_of_track": 0,
            "train_cut": 0,
            "train_wall_s": 1.0,
        }
        for i, (m, l, q) in enumerate(zip(metrics, labels, queries))
    ]


def test_attention_summary_hand_worked():
    # normalised metric: 0 at pi_0 (-200), 1 at the oracle (-100), clipped to [-1, 1]
    assert (
        normalised(-150, -200, -100) == 0.5 and normalised(-400, -200, -100) == -1 and normalised(-90, -200, -100) == 1
    )
    # queries 100 (D_0, metric 0), 150 (0.5), 250 (1); over [0, 300]: 0 * 150 + 0.5 * 100 + 1 * 50 = 100 -> 1/3
    run = rows("mmdil@0.2", 0, [-200, -150, -100], [100, 120, 140], [100, 150, 250])
    assert math.isclose(area_vs_queries(run, -200, -100, 300), 1 / 3)
    assert area_vs_queries(run, -200, -100, 120) == 0.0  # what comes after the horizon does not count
    data = run + rows("mmdil@0.2", 1, [-200, -100, -100], [100, 110, 120], [100, 120, 140], steps=50)
    data += rows("gated_knn@0.2", 0, [-200, -200, -120], [100, 130, 160], [100, 130, 300])
    out = {r["method"]: r for r in summarise({"rows": data, "oracle": {"t": (-100.0, 1.0)}}, {"t": "return"})}
    m, k = out["mmdil@0.2"], out["gated_knn@0.2"]
    # the realised rate after iteration 1 (iteration 2 only here), per seed: 100 / 100 and 20 / 50; mean, min, max
    assert math.isclose(m["query_rate_after_1"], (1.0 + 0.4) / 2) and (
        m["query_rate_after_1_min"],
        m["query_rate_after_1_max"],
    ) == (0.4, 1.0)
    # the horizon at r = 0.2: the most queries of any robot-gated run (300, the k-NN run's)
    seed1 = (0 * 120 + 1 * 180) / 300  # pi_0 until 120 queries, then the oracle's metric
    assert math.isclose(m["auc_queries"], ((0 * 150 + 0.5 * 100 + 1 * 50) / 300 + seed1) / 2)
    assert k["auc_queries"] == 0.0  # it reaches 0.8 only at the horizon


def test_robot_share_and_hand_overs_hand_worked():
    # two seeds, D_0 (iteration 0) left out: seed 0 drives 200 steps with 30 + 10 take-overs in 4 + 2 hand-overs,
    # seed 1 100 steps with 50 take-overs in 1 hand-over
    data = rows("mmdil@0.2", 0, [-200, -150, -100], [100, 120, 140], [100, 150, 250])
    data += rows("mmdil@0.2", 1, [-200, -100], [100, 110], [100, 120])
    for r, (iv, sw) in zip(data, [(100, 1), (30, 4), (10, 2), (100, 1), (50, 1)]):
        r["interventions"], r["context_switches"] = iv, sw
    (m,) = summarise({"rows": data, "oracle": {"t": (-100.0, 1.0)}}, {"t": "return"})
    assert m["training_steps"] == (200 + 100) / 2
    assert math.isclose(m["robot_driven"], ((1 - 40 / 200) + (1 - 50 / 100)) / 2)
    assert math.isclose(m["switches_per_1000"], (1000 * 6 / 200 + 1000 * 1 / 100) / 2)


def test_summary_hand_worked():
    # oracle -100: within 5 % means >= -105, within 10 % >= -110
    data = (
        rows("dagger", 0, [-200, -108, -104], [100, 300, 500], [100, 300, 500])
        + rows("dagger", 1, [-200, -150, -109], [100, 300, 500], [100, 300, 500])
        + rows("mmdil", 0, [-200, -103, -101], [100, 150, 160], [100, 400, 450])
        + rows("mmdil", 1, [-200, -104, -102], [100, 170, 190], [100, 420, 470])
    )
    out = {r["method"]: r for r in summarise({"rows": data, "oracle": {"t": (-100.0, 1.0)}}, {"t": "return"})}
    d, m = out["dagger"], out["mmdil"]
    assert d["reached_5%"] == 1 and d["labels_to_5%"] == 500  # seed 0 only, at iteration 2
    assert d["reached_10%"] == 2 and d["labels_to_10%"] == (300 + 500) / 2
    assert m["reached_5%"] == 2 and m["labels_to_5%"] == 160 and m["queries_to_5%"] == 410
    # metric at a budget: the last iteration with at most that many labels, per seed
    assert d["metric_at_200"] == -200 and d["metric_at_400"] == (-108 - 150) / 2
    assert m["metric_at_200"] == (-101 - 102) / 2
    assert math.isclose(m["final_metric"], -101.5) and m["final_labels"] == 175 and m["final_queries"] == 460
    assert math.isclose(d["final_metric_std"], 2.5)


def _command(out, *overrides) -> list[str]:
    """The benchmark script writing to ``out``: trees, one seed, one worker, and ``overrides``."""
    script = str(ROOT / "benchmarks" / "label_efficiency.py")
    fixed = [f"out_dir={out}", f"hydra.run.dir={out}/hydra", "learner_names=[tree]", "seeds=1", "workers=1"]
    return [sys.executable, script, *fixed, *overrides]


def test_benchmark_script_end_to_end(tmp_path):
    out = tmp_path / "le"
    cmd = _command(
        out,
        "task_names=[car,pendulum]",
        "iterations=1",
        "methods=[mmdil,mmdil_paper,hgdagger,dagger,bc]",
        "tasks.car.test_episodes=2",
        "tasks.pendulum.test_episodes=2",
    )
    proc = SCRIPTS.run(cmd, tmp_path, 600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for f in ("car.png", "pendulum.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "iterations.csv") as f:
        its = list(csv.DictReader(f))
    assert len(its) == 2 * 5 * 2  # tasks x methods x iterations 0..1
    assert {r["method"] for r in its} == {"mmdil", "mmdil_paper", "hgdagger", "dagger", "bc"}
    # the same test seeds for every method: iteration 0 is the same policy (D_0 alone) for all of them
    for task in ("car", "pendulum"):
        it0 = {r["metric"] for r in its if r["task"] == task and r["iteration"] == "0"}
        assert len(it0) == 1
    dagger = [r for r in its if r["method"] == "dagger" and r["task"] == "car"]
    assert [int(r["cumulative_labels"]) for r in dagger] == [100, 200]
    with open(out / "summary.csv") as f:
        summary = list(csv.DictReader(f))
    assert len(summary) == 2 * 5
    md = (out / "summary.md").read_text()
    assert "labels to 5 %" in md and "MMD-IL (default)" in md and "HG-DAgger" in md
    assert "| pendulum |" in (out / "oracles.md").read_text()
    targets = SCRIPTS.run(
        [sys.executable, str(ROOT / "benchmarks" / "label_efficiency_targets.py"), str(out)], ROOT, 120
    )
    assert targets.returncode == 0, targets.stderr[-2000:]
    text = (out / "targets.md").read_text()
    assert "meets the main target in" in text and "| car | tree |" in text and "| pendulum | tree |" in text
    bad = SCRIPTS.run(cmd[:2] + [f"out_dir={out}2", f"hydra.run.dir={out}2/hydra", "task_names=[moon]"], tmp_path, 120)
    assert bad.returncode != 0 and "task_names" in bad.stderr
    # a learner option the learner refuses is named before the first run (not after the runs of the others)
    bad = SCRIPTS.run(
        cmd[:2] + [f"out_dir={out}3", f"hydra.run.dir={out}3/hydra", "learners.mlp.steps=0"], tmp_path, 120
    )
    assert bad.returncode != 0 and "learners.mlp" in bad.stderr and "steps" in bad.stderr
    assert not (out.parent / "le3" / "iterations.csv").exists()


def test_an_iteration_without_labels_takes_the_previous_test_which_a_retest_gives(tmp_path):
    rows = {}
    for retest in ("false", "true"):
        out = tmp_path / retest
        cmd = _command(
            out,
            "task_names=[car]",
            "iterations=4",
            "methods=[mmdil,mmdil@0.05]",
            "tasks.car.test_episodes=3",
            f"retest_unchanged={retest}",
        )
        proc = SCRIPTS.run(cmd, tmp_path, 600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        with open(out / "iterations.csv") as f:
            rows[retest] = [
                {k: v for k, v in r.items() if k not in ("fit_s", "train_wall_s")} for r in csv.DictReader(f)
            ]
    assert rows["false"] == rows["true"]
    assert any(r["labels"] == "0" and r["iteration"] != "0" for r in rows["true"])  # the case was there to skip


def test_the_plugin_imports_no_harness_dependencies():
    code = (
        "import sys, torchrl_mmdil; bad = [m for m in ('matplotlib', 'hydra', 'pybullet', 'mmdil_recipes', "
        "'mmdil_harness') "
        "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_reused_runs_stand_in_for_runs_of_the_same_settings(tmp_path):
    # a second run with one more method reads the first run's rows instead of rerunning them (one rerun as a
    # check); other settings, or rows the check cannot reproduce, are refused
    def bench(out, *overrides):
        cmd = [
            sys.executable,
            str(ROOT / "benchmarks" / "label_efficiency.py"),
            f"out_dir={out}",
            f"hydra.run.dir={out}/hydra",
            "task_names=[car]",
            "learner_names=[tree]",
            "iterations=1",
            "workers=1",
            "tasks.car.test_episodes=2",
            *overrides,
        ]
        return SCRIPTS.run(cmd, tmp_path, 600)

    def rows(out):
        with open(out / "iterations.csv") as f:
            return [{k: v for k, v in r.items() if k not in ("train_wall_s", "fit_s")} for r in csv.DictReader(f)]

    a, b = tmp_path / "a", tmp_path / "b"
    assert bench(a, "methods=[bc,hgdagger]", "seeds=2").returncode == 0
    proc = bench(b, "methods=[bc,hgdagger,dagger]", "seeds=2", f"reuse=[{a}]")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "reuse: 3 of 6 runs read" in proc.stdout and "1 rerun as a check" in proc.stdout  # bc, seed 0
    assert [r for r in rows(b) if r["method"] != "dagger"] == rows(a)
    other = bench(tmp_path / "c", "methods=[bc]", "seeds=1", f"reuse=[{a}]", "tasks.car.gamma=0.5")
    assert other.returncode != 0 and "other settings (tasks)" in other.stderr
    # a learner whose config changed: its runs are made again, not read (the other learners' still are)
    changed = bench(tmp_path / "f", "methods=[bc]", "seeds=1", f"reuse=[{a}]", "learners.tree.max_depth=3")
    assert changed.returncode == 0, changed.stderr[-2000:]
    assert "ran learners ['tree'] with other settings" in changed.stdout and "reuse: 0 of 1 runs" in changed.stdout

    def edit(run_dir, method, seed):  # one result of a run changed by hand
        with open(run_dir / "iterations.csv", newline="") as f:
            table = list(csv.DictReader(f))
        row = next(r for r in table if r["method"] == method and r["seed"] == str(seed))
        row["metric"] = str(float(row["metric"]) + 1.0)
        with open(run_dir / "iterations.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(table[0]))
            w.writeheader()
            w.writerows(table)

    # a run that is read, not rerun (hgdagger seed 1: the check reruns seed 0), was copied as edited; its digest
    # (digests.json, written beside iterations.csv) now refuses it before anything runs
    edit(b, "hgdagger", 1)
    unchecked = bench(tmp_path / "g", "methods=[hgdagger]", "seeds=2", f"reuse=[{b}]")
    assert unchecked.returncode != 0 and "('car', 'hgdagger', 'tree', 1)" in unchecked.stderr
    assert "not the ones written" in unchecked.stderr and not (tmp_path / "g" / "iterations.csv").exists()
    (a / "digests.json").unlink()  # rows that cannot be checked are refused, a rerun as a check beside them or not
    for check in ("reuse_check=0", "reuse_check=1"):
        no_digests = bench(tmp_path / f"h{check[-1]}", "methods=[bc]", "seeds=1", f"reuse=[{a}]", check)
        assert no_digests.returncode != 0 and "has no digests.json: its rows cannot be checked" in no_digests.stderr
        assert not (tmp_path / f"h{check[-1]}" / "iterations.csv").exists()
    (a / "config.yaml").unlink()  # no settings to compare: the check alone vouches, and finds a tampered row
    edit(a, "bc", 0)
    write_digests(a)  # a careful hand-edit: the digests rewritten to agree
    tampered = bench(tmp_path / "d", "methods=[bc]", "seeds=1", f"reuse=[{a}]")
    assert tampered.returncode != 0 and "gives other rows" in tampered.stderr
    twice = bench(tmp_path / "e", "methods=[bc]", "seeds=1", f"reuse=[{a},{a}]")
    assert twice.returncode != 0 and "another reuse directory holds too" in twice.stderr


def test_equal_attention_reuses_only_the_runs_it_leaves_alone(tmp_path):
    # a run at equal attention reads an equal-steps run's HG-DAgger rows (the same runs under either protocol)
    # and makes its gated method's runs again (5x the steps); a gate variant without options is refused first
    def bench(out, *overrides):
        cmd = [sys.executable, str(ROOT / "benchmarks" / "label_efficiency.py"), f"out_dir={out}",
               f"hydra.run.dir={out}/hydra", "task_names=[car]", "learner_names=[tree]", "iterations=1",
               "workers=1", "tasks.car.test_episodes=2", "seeds=1", *overrides]  # fmt: skip
        return SCRIPTS.run(cmd, tmp_path, 600)

    a, b = tmp_path / "a", tmp_path / "b"
    assert bench(a, 'methods=[hgdagger,"gated_knn@0.2"]').returncode == 0
    proc = bench(b, 'methods=[hgdagger,"gated_knn@0.2"]', f"reuse=[{a}]", "protocol=equal_attention", "reuse_check=0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "ran another protocol" in proc.stdout and "reuse: 1 of 2 runs read" in proc.stdout
    with open(b / "iterations.csv") as f:
        steps = {(r["method"], r["iteration"]): int(r["steps"]) for r in csv.DictReader(f)}
    assert steps[("hgdagger", "1")] == 100 and steps[("gated_knn@0.2", "1")] == 500  # car: F = 100 steps
    assert steps[("gated_knn@0.2", "0")] == 100  # the same D_0
    bad = bench(tmp_path / "c", 'methods=["gated_knn:hold@0.2"]')
    assert bad.returncode != 0 and "has a tag but no" in bad.stderr and not (tmp_path / "c" / "iterations.csv").exists()
    from mmdil_harness.label_efficiency import run_benchmark

    for options, match in (({"holdd": 3}, "unknown"), ({"hold": 0}, "hold")):  # refused before any run
        with pytest.raises(ValueError, match=match):
            run_benchmark([], ["gated_knn:x@0.2"], {}, [0], gate_options={"gated_knn:x@0.2": options})
    with pytest.raises(ValueError, match="retest_unchanged"):
        run_benchmark([], ["bc"], {}, [0], retest_unchanged="false")  # a string is not False
