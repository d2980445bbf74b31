"""The label-efficiency benchmark: its summary arithmetic on hand-made rows, and the script end to end."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from mmdil_harness.label_efficiency import summarise, within

ROOT = Path(__file__).resolve().parents[1]


def test_within_both_ways():
    assert within(-104.0, -100.0, 0.05, "return") and not within(-106.0, -100.0, 0.05, "return")
    assert within(95.5, 100.0, 0.05, "return") and not within(94.0, 100.0, 0.05, "return")
    assert within(0.05, 0.0, 0.05, "assisted") and not within(0.06, 0.0, 0.05, "assisted")
    assert not within(float("nan"), -100.0, 0.5, "return")


def rows(method, seed, metrics, labels, queries):
    return [{"task": "t", "learner": "tree", "method": method, "seed": seed, "iteration": i, "metric": m,
             "cumulative_labels": l, "cumulative_queries": q, "num_experts": 1, "train_collision": 0,
             "train_out_of_track": 0, "train_cut": 0, "train_wall_s": 1.0}
            for i, (m, l, q) in enumerate(zip(metrics, labels, queries))]


def test_summary_hand_worked():
    # oracle -100: within 5 % means >= -105, within 10 % >= -110
    data = (rows("dagger", 0, [-200, -108, -104], [100, 300, 500], [100, 300, 500])
            + rows("dagger", 1, [-200, -150, -109], [100, 300, 500], [100, 300, 500])
            + rows("mmdil", 0, [-200, -103, -101], [100, 150, 160], [100, 400, 450])
            + rows("mmdil", 1, [-200, -104, -102], [100, 170, 190], [100, 420, 470]))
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


def test_benchmark_script_end_to_end(tmp_path):
    out = tmp_path / "le"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "label_efficiency.py"), f"out_dir={out}", f"hydra.run.dir={out}/hydra",
           "task_names=[car,pendulum]", "learner_names=[tree]", "seeds=1", "iterations=1", "workers=1",
           "methods=[mmdil,mmdil_paper,hgdagger,dagger,bc]", "tasks.car.test_episodes=2", "tasks.pendulum.test_episodes=2"]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=600)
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
    targets = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "label_efficiency_targets.py"), str(out)],
                             capture_output=True, text=True, timeout=120)
    assert targets.returncode == 0, targets.stderr[-2000:]
    text = (out / "targets.md").read_text()
    assert "meets the main target in" in text and "| car | tree |" in text and "| pendulum | tree |" in text
    bad = subprocess.run(cmd[:2] + [f"out_dir={out}2", f"hydra.run.dir={out}2/hydra", "task_names=[moon]"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "task_names" in bad.stderr


def test_the_plugin_imports_no_harness_dependencies():
    code = ("import sys, torchrl_mmdil; bad = [m for m in ('matplotlib', 'hydra', 'pybullet', 'mmdil_harness') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
