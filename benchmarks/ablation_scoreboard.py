"""Score the mixture ablation: python benchmarks/ablation_scoreboard.py [DIR ...]

Reads the ``summary.csv`` of each ablation run (default: benchmarks/results/label_efficiency_ablation and
..._wheelchair) and ranks every method over all their task x learner cells together, by the rule the
default was chosen with (set once the four return tasks were in, before the wheelchair runs had finished):
most cells whose final metric is within 10 % of the oracle
(wheelchair: intervention ratio <= 0.10), then most within 5 %, then the smallest mean gap to the oracle
(relative for returns, the ratio itself for the wheelchair, capped at 2). Writes ``scoreboard.md`` into the
first directory.
"""

import csv
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_harness.label_efficiency import within
from mmdil_recipes.methods import LABELS

DEFAULT = ["benchmarks/results/label_efficiency_ablation", "benchmarks/results/label_efficiency_ablation_wheelchair"]


def gap(r) -> float:
    m, o = float(r["final_metric"]), float(r["oracle"])
    return min(2.0, m if "wheelchair" in r["task"] else (o - m) / abs(o))


def main(dirs: list[Path]) -> str:
    rows = [r for d in dirs for r in csv.DictReader(open(d / "summary.csv"))]
    score = defaultdict(lambda: {"w10": 0, "w5": 0, "gap": [], "labels": 0.0, "queries": 0.0, "cells": 0})
    for r in rows:
        test = "assisted" if "wheelchair" in r["task"] else "return"
        s = score[r["method"]]
        s["w10"] += within(float(r["final_metric"]), float(r["oracle"]), 0.10, test)
        s["w5"] += within(float(r["final_metric"]), float(r["oracle"]), 0.05, test)
        s["gap"].append(gap(r))
        s["labels"] += float(r["final_labels"])
        s["queries"] += float(r["final_queries"])
        s["cells"] += 1
    ranked = sorted(score.items(), key=lambda kv: (-kv[1]["w10"], -kv[1]["w5"], sum(kv[1]["gap"]) / len(kv[1]["gap"])))
    lines = [
        "| rank | method | cells within 10 % | within 5 % | mean gap to the oracle | labels (sum over cells) | queries (sum) |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, (m, s) in enumerate(ranked, 1):
        lines.append(
            f"| {k} | {LABELS.get(m, m)} | {s['w10']}/{s['cells']} | {s['w5']}/{s['cells']} | "
            f"{sum(s['gap']) / len(s['gap']):.3f} | {s['labels']:,.0f} | {s['queries']:,.0f} |"
        )
    # per cell: each method's final metric and, in brackets, its labels
    cells = sorted({(r["task"], r["learner"]) for r in rows})
    by = {(r["task"], r["learner"], r["method"]): r for r in rows}
    table = ["| method | " + " | ".join(f"{t}, {ln}" for t, ln in cells) + " |", "|" + "---|" * (len(cells) + 1)]
    for m, _ in ranked:
        vals = []
        for t, ln in cells:
            r = by.get((t, ln, m))
            d = 3 if "wheelchair" in t else 0
            vals.append("–" if r is None else f"{float(r['final_metric']):.{d}f} ({float(r['final_labels']):,.0f})")
        table.append(f"| {LABELS.get(m, m)} | " + " | ".join(vals) + " |")
    text = "\n".join(lines) + "\n\nFinal metric per cell (labels):\n\n" + "\n".join(table) + "\n"
    (dirs[0] / "scoreboard.md").write_text(text)
    return text


if __name__ == "__main__":
    print(main([Path(d) for d in (sys.argv[1:] or DEFAULT)]))
