"""The cells where a method's final policy is worse than its own pi_0: a floor under every method.

    python benchmarks/below_pi0.py benchmarks/results/label_efficiency_steps_main [more result dirs ...]

For each results directory (``iterations.csv`` and ``config.yaml`` of ``benchmarks/label_efficiency.py``) and
each task x method x learner cell, compares the final iteration's test metric with iteration 0's (pi_0, trained
on D_0 alone), mean over seeds, in the task's direction (return and success: higher is better; the assisted
runs' intervention ratio: lower). Prints every cell whose final mean is worse than pi_0's by more than the
seeds' spread of the difference (one standard deviation) — the policy got worse from the labels it was given —
and the counts per method. The rows are read, nothing is run.
"""

from __future__ import annotations

import argparse
import csv
import statistics
from collections import defaultdict
from pathlib import Path

from omegaconf import OmegaConf


def cells(directory: Path) -> list[dict]:
    cfg = OmegaConf.load(directory / "config.yaml")
    lower = {name: t.get("test") == "assisted" for name, t in cfg.tasks.items()}
    runs = defaultdict(dict)  # (task, method, learner, seed) -> {iteration: metric}
    with open(directory / "iterations.csv") as f:
        for row in csv.DictReader(f):
            if row["metric"] in ("", "nan"):
                continue
            key = (row["task"], row["method"], row["learner"], row["seed"])
            runs[key][int(row["iteration"])] = float(row["metric"])
    diffs = defaultdict(list)  # (task, method, learner) -> [final - pi_0, in the better direction] per seed
    for (task, method, learner, _), by_it in runs.items():
        if 0 not in by_it or len(by_it) < 2:
            continue
        gain = by_it[max(by_it)] - by_it[0]
        diffs[(task, method, learner)].append(-gain if lower.get(task, False) else gain)
    out = []
    for (task, method, learner), d in sorted(diffs.items()):
        mean = statistics.fmean(d)
        spread = statistics.stdev(d) if len(d) > 1 else 0.0
        out.append(dict(task=task, method=method, learner=learner, gain=mean, spread=spread, seeds=len(d),
                        seeds_worse=sum(x < 0 for x in d), below=mean < -spread))  # fmt: skip
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path)
    args = p.parse_args()
    for directory in args.dirs:
        rows = cells(directory)
        below = [r for r in rows if r["below"]]
        print(f"## {directory}: {len(below)} of {len(rows)} cells end below pi_0 (mean gain < -1 std over seeds)")
        if below:
            print("| task | method | learner | final - pi_0 (better direction) ± std | seeds worse |")
            print("|---|---|---|---|---|")
            for r in below:
                print(f"| {r['task']} | {r['method']} | {r['learner']} | {r['gain']:.3g} ± {r['spread']:.2g} | "
                      f"{r['seeds_worse']} of {r['seeds']} |")  # fmt: skip
        per = defaultdict(lambda: [0, 0])
        for r in rows:
            per[(r["method"], r["learner"])][0] += r["below"]
            per[(r["method"], r["learner"])][1] += 1
        print("per method: " + ", ".join(f"{m} ({lr}) {b}/{n}" for (m, lr), (b, n) in sorted(per.items())))
        print()


if __name__ == "__main__":
    main()
