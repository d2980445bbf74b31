"""Two label-efficiency runs side by side, and the every-label-counts targets, from their summary.csv files.

    python benchmarks/learner_comparison.py --before DIR_A[:LEARNER] --after DIR_B[:LEARNER] [--out FILE]

e.g. the committed Meta-World rows before the step-budget MLP (``git show <rev>:.../summary.csv``) against the
rerun. For every task and method: the final test metric (mean ± std over the seeds) and the final labels of
each run, then the targets, each for ``--before`` and ``--after``:
  (a) BC's final success on every Meta-World task (target >= 0.95 on reach and push);
  (b) the best budgeted method at r = 0.2 (MMD-IL and the robot-gated peers at ``@0.2``) within 0.05 of the
      expert, on how many Meta-World tasks (target >= 4 of 5);
  (c) on the classic tasks: MMD-IL @ r=0.2, and the best budgeted method at r = 0.2, within 5 % of the oracle
      (wheelchair: intervention ratio <= 0.05) on how many cells.
``LEARNER`` (default ``mlp``) picks the learner's rows; a directory may hold several. Tree cells that a run
has are counted in (c) too when ``--trees`` is given (the classic target is over task x learner cells).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "recipes"))  # mmdil_recipes (not installed)

from mmdil_harness.label_efficiency import within  # noqa: E402
from mmdil_recipes.methods import MethodName, method_label  # noqa: E402


def task_test(task: str) -> str:
    return "assisted" if task.startswith("wheelchair") else "success" if task.startswith("mw_") else "return"


def read(spec: str) -> tuple[str, dict]:
    path, _, learner = spec.partition(":")
    learner = learner or "mlp"
    with open(Path(path) / "summary.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["learner"] == learner]
    if not rows:
        raise SystemExit(f"{path}/summary.csv has no rows of learner {learner!r}")
    return f"{Path(path).name}:{learner}", {(r["task"], r["method"]): r for r in rows}


def _fmt(task: str, v: float) -> str:
    return f"{v:.3f}" if task_test(task) == "assisted" else f"{v:.2f}" if task_test(task) == "success" else f"{v:.0f}"


def _ok(task: str, r: dict, tol: float) -> bool:
    return within(float(r["final_metric"]), float(r["oracle"]), tol, task_test(task))


def targets(rows: dict) -> list[str]:
    out = []
    tasks = sorted({t for t, _ in rows})
    mw = [t for t in tasks if t.startswith("mw_")]
    if mw:
        bc = {t: float(rows[t, "bc"]["final_metric"]) for t in mw if (t, "bc") in rows}
        out.append("(a) BC, final success: " + ", ".join(f"{t} {v:.2f}" for t, v in bc.items()))
        hits = []
        for t in mw:
            cand = [(float(r["final_metric"]), m) for (tt, m), r in rows.items() if tt == t and m.endswith("@0.2")]
            if cand:
                best = max(cand)
                hits.append((t, best, _ok(t, rows[t, best[1]], 0.05)))
        out.append(
            f"(b) best budgeted method at r = 0.2 within 0.05 of the expert on {sum(h for *_, h in hits)} of "
            f"{len(hits)} Meta-World tasks: " + ", ".join(f"{t} {v:.2f} ({method_label(m)})" for t, (v, m), _ in hits)
        )
    classic = [t for t in tasks if not t.startswith("mw_")]
    if classic and any(m.endswith("@0.2") for _, m in rows):  # (c) is about r = 0.2: none, no line
        mm = [t for t in classic if (t, "mmdil@0.2") in rows]
        n_mm = sum(_ok(t, rows[t, "mmdil@0.2"], 0.05) for t in mm)
        best = []
        for t in classic:
            ok = [m for (tt, m), r in rows.items() if tt == t and m.endswith("@0.2") and _ok(t, r, 0.05)]
            best.append((t, ok))
        out.append(
            f"(c) MMD-IL @ r=0.2 within 5 % of the oracle on {n_mm} of {len(mm)} classic tasks; some budgeted "
            f"method at r = 0.2 on {sum(bool(ok) for _, ok in best)} of {len(best)}: "
            + ", ".join(
                f"{t} ({', '.join(str(MethodName.parse(m).without_rate) for m in ok) or '-'})" for t, ok in best
            )
        )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True)
    p.add_argument("--after", required=True)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    (na, a), (nb, b) = read(args.before), read(args.after)
    keys = sorted(set(a) & set(b))
    lines = [
        f"Before: `{na}`; after: `{nb}`. Final test metric, mean ± std over the seeds (labels it cost).",
        "",
        "| task (oracle) | method | before | after |",
        "|---|---|---|---|",
    ]
    for t, m in keys:
        x, y = a[t, m], b[t, m]
        cell = lambda r: (  # noqa: E731
            f"{_fmt(t, float(r['final_metric']))} ± {_fmt(t, float(r['final_metric_std']))} "
            f"({float(r['final_labels']):,.0f})"
        )
        lines.append(f"| {t} ({_fmt(t, float(y['oracle']))}) | {method_label(m)} | {cell(x)} | {cell(y)} |")
    none = ["(none: this run has no method at r = 0.2 and no Meta-World task)"]
    lines += ["", "Targets, before:", "", *[f"- {s}" for s in targets(a) or none], "", "Targets, after:", ""]
    lines += [f"- {s}" for s in targets(b) or none] + [""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
