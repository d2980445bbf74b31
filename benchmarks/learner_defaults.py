"""The learner candidates side by side, from finished label-efficiency runs' summary.csv files.

    python benchmarks/learner_defaults.py benchmarks/results/learner_defaults benchmarks/results/learner_options \
        --out benchmarks/results/learner_defaults/choice.md

For every method and task: each learner's final test metric (mean ± std over the seeds, labels in brackets; * where
within 5 % of the oracle: a return at most 5 % of |oracle| below it, a wheelchair intervention ratio <= 0.05, a
success rate at most 0.05 below), then per learner the number of tasks within 5 % and the mean wall time of a run.
Directories are read in order; a (task, method, learner) cell of a later one replaces an earlier one's.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "recipes"))  # mmdil_recipes (not installed)

from learner_comparison import task_test  # noqa: E402  (each task's test, from its name)

from mmdil_harness.label_efficiency import within  # noqa: E402
from mmdil_recipes.methods import method_label  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+")
    p.add_argument("--out", default=None)
    p.add_argument("--note", default="", help="a paragraph written above the tables")
    args = p.parse_args()
    cells: dict = {}
    for d in args.dirs:
        with open(Path(d) / "summary.csv") as f:
            for r in csv.DictReader(f):
                cells[r["task"], r["method"], r["learner"]] = r
    learners = list(dict.fromkeys(k[2] for k in cells))
    lines = [f"From {', '.join(f'`{d}`' for d in args.dirs)}.", "", *([args.note, ""] if args.note else [])]
    for method in dict.fromkeys(k[1] for k in cells):
        lines += [
            f"### {method_label(method)}",
            "",
            "| task (oracle) | " + " | ".join(learners) + " |",
            "|---|" + "---|" * len(learners),
        ]
        hits, wall = {ln: [0, 0] for ln in learners}, {ln: [] for ln in learners}
        for task in sorted({k[0] for k in cells if k[1] == method}):
            row = []
            for ln in learners:
                r = cells.get((task, method, ln))
                if r is None:
                    row.append("–")
                    continue
                ok = within(float(r["final_metric"]), float(r["oracle"]), 0.05, task_test(task))
                hits[ln][0] += ok
                hits[ln][1] += 1
                wall[ln].append(float(r["train_wall_s"]))
                d = 3 if task_test(task) == "assisted" else 2 if task_test(task) == "success" else 0
                row.append(
                    f"{float(r['final_metric']):.{d}f} ± {float(r['final_metric_std']):.{d}f} "
                    f"({float(r['final_labels']):,.0f}){' *' if ok else ''}"
                )
            oracle = next(float(cells[k]["oracle"]) for k in cells if k[0] == task)
            lines.append(f"| {task} ({oracle:.3g}) | " + " | ".join(row) + " |")
        lines.append(
            "| **tasks within 5 %** | " + " | ".join(f"**{h} of {n}**" if n else "–" for h, n in hits.values()) + " |"
        )
        lines.append(
            "| train s / run (mean) | "
            + " | ".join(f"{sum(w) / len(w):.1f}" if w else "–" for w in wall.values())
            + " |"
        )
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
