"""The label-efficiency targets, checked on a finished run: python benchmarks/label_efficiency_targets.py [DIR]

Reads ``DIR/iterations.csv`` and ``DIR/summary.csv`` (default benchmarks/results/label_efficiency, written by
``benchmarks/label_efficiency.py``) and writes ``DIR/targets.md``: per task and learner, whether MMD-IL
(default) ends within 5 % of the oracle (wheelchair: intervention ratio <= 0.05) with at most half of DAgger's
labels and no more than HG-DAgger's; the car-with-training-noise target (within 5 % at every iteration 1-5
with <= 250 labels); the wheelchair targets (no training collision at alpha = 0, static ratio <= 0.05 by
iteration 4). Every miss is listed as a miss.
"""

import csv
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_harness.label_efficiency import within
from mmdil_recipes.methods import MethodName


def _read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def main(out: Path) -> str:
    rows, summary = _read(out / "iterations.csv"), _read(out / "summary.csv")
    s = {(r["task"], r["learner"], r["method"]): r for r in summary}
    assisted = {r["task"] for r in rows if "wheelchair" in r["task"]}
    test = lambda t: "assisted" if t in assisted else "success" if t.startswith("mw_") else "return"  # noqa: E731
    lines = [
        "| task | learner | MMD-IL (default) final | within 5 %? | its labels | ≤ 50 % of DAgger's? | ≤ HG-DAgger's? | all three |",
        "|---|---|---|---|---|---|---|---|",
    ]
    hits = 0
    cells = sorted({(t, ln) for t, ln, _ in s})
    for t, ln in cells:
        m, d, h = s.get((t, ln, "mmdil")), s.get((t, ln, "dagger")), s.get((t, ln, "hgdagger"))
        if m is None or d is None or h is None:
            continue
        ok5 = within(float(m["final_metric"]), float(m["oracle"]), 0.05, test(t))
        lab = float(m["final_labels"])
        half, hg = lab <= 0.5 * float(d["final_labels"]), lab <= float(h["final_labels"])
        hits += ok5 and half and hg
        fmt = "{:.3f}" if test(t) == "assisted" else "{:.2f}" if test(t) == "success" else "{:.1f}"
        lines.append(
            f"| {t} | {ln} | {fmt.format(float(m['final_metric']))} (oracle {fmt.format(float(m['oracle']))}) | "
            f"{'yes' if ok5 else 'no'} | {lab:.0f} | {'yes' if half else 'no'} ({float(d['final_labels']):.0f}) | "
            f"{'yes' if hg else 'no'} ({float(h['final_labels']):.0f}) | {'**yes**' if ok5 and half and hg else 'no'} |"
        )
    text = [
        f"MMD-IL (default) meets the main target in {hits} of {len(lines) - 2} task × learner cells.",
        "",
        *lines,
        "",
    ]
    # car with training noise: within 5 % at every iteration 1..5 with <= 250 labels (per seed)
    per = defaultdict(list)
    for r in rows:
        if r["task"] == "car_train_noise" and r["method"] == "mmdil" and 1 <= int(r["iteration"]) <= 5:
            per[(r["learner"], r["seed"])].append(r)
    if per:
        oracle = float(next(x for x in summary if x["task"] == "car_train_noise")["oracle"])
        text.append(
            "Car with training noise, MMD-IL (default), iterations 1–5 (target: within 5 % at every one, ≤ 250 labels):"
        )
        text.append("")
        for (ln, seed), rs in sorted(per.items()):
            ok = all(within(float(r["metric"]), oracle, 0.05, "return") for r in rs)
            lab = max(int(r["cumulative_labels"]) for r in rs)
            worst = min(float(r["metric"]) for r in rs)
            text.append(
                f"- {ln}, seed {seed}: worst {worst:.1f} (oracle {oracle:.1f}), {lab} labels by iteration 5: "
                f"{'**met**' if ok and lab <= 250 else 'missed'}"
            )
        text.append("")
    # wheelchair: no training collision at alpha = 0; static ratio <= 0.05 by iteration 4
    wc = [r for r in rows if r["task"] in assisted and r["method"] == "mmdil"]
    if wc:
        text.append("Wheelchair, MMD-IL (default):")
        text.append("")
        for t in sorted({r["task"] for r in wc}):
            for ln in sorted({r["learner"] for r in wc if r["task"] == t}):
                sel = [r for r in wc if r["task"] == t and r["learner"] == ln]
                coll = sum(int(r["train_collision"]) for r in sel)
                line = f"- {t}, {ln}: {coll} training collisions over {len({r['seed'] for r in sel})} seeds"
                if "static" in t:
                    by4 = defaultdict(list)
                    for r in sel:
                        if int(r["iteration"]) <= 4:
                            by4[int(r["iteration"])].append(
                                float(r["intervention_ratio_mean"] if "intervention_ratio_mean" in r else r["metric"])
                            )
                    mean4 = {i: sum(v) / len(v) for i, v in by4.items()}
                    first = next((i for i in sorted(mean4) if mean4[i] <= 0.05), None)
                    line += (
                        f"; mean static ratio ≤ 0.05 first at iteration {first}"
                        if first is not None
                        else f"; mean static ratio by iteration 4: {mean4.get(4, float('nan')):.3f} (target ≤ 0.05: missed)"
                    )
                text.append(line)
    text += attention_targets(summary, test, rows)
    out_text = "\n".join(text) + "\n"
    (out / "targets.md").write_text(out_text)
    (out / "compact.md").write_text(compact(summary, test))
    if any(MethodName.parse(r["method"]).rate for r in summary):
        (out / "attention_compact.md").write_text(attention_compact(summary, test))
    return out_text


PEERS = ("gated_mmd", "gated_ensemble", "gated_ensemble_policy", "gated_knn")


def attention_targets(summary, test, rows=()) -> list[str]:
    """The query-rate targets: the realised rate within 20 % of r after iteration 1 on every task; at r = 0.2 MMD-IL
    (default) within 5 % of the oracle with <= HG-DAgger's labels and <= 25 % of its queries; MMD-IL's AUC vs
    queries >= every robot-gated peer's at the same r; no training collision on the wheelchair at alpha = 0 and
    r = 0.2. Every miss is listed. Queries are compared past D_0 (the demonstration's are the same for both methods,
    and would alone put r = 0.2 above 25 % of HG-DAgger's on a task with 10 iterations of D_0's length)."""
    d0 = {(r["task"], r["learner"]): float(r["queries"]) for r in rows if int(r["iteration"]) == 0}
    s = {(r["task"], r["learner"], r["method"]): r for r in summary}
    rated = sorted({m for _, _, m in s if MethodName.parse(m).rate})
    if not rated:
        return []
    cells = sorted({(t, ln) for t, ln, _ in s})
    out = ["## The oracle's attention (query-rate targets)", ""]
    misses = []
    for t, ln in cells:
        for m in rated:
            r = s.get((t, ln, m))
            if r is None:
                continue
            rate, target = float(r["query_rate_after_1"]), MethodName.parse(m).query_rate
            if not abs(rate - target) <= 0.2 * target:
                misses.append(f"{t}/{ln}/{m}: {rate:.3f}")
    n = sum(1 for t, ln in cells for m in rated if (t, ln, m) in s)
    out += [
        f"- Realised query rate after iteration 1 within ±20 % of r: {n - len(misses)} of {n} task × learner × method "
        f"cells" + (f"; misses: {', '.join(misses)}" if misses else " (every one)"),
        "",
    ]
    hits, rows = 0, []
    for t, ln in cells:
        m, h = s.get((t, ln, "mmdil@0.2")), s.get((t, ln, "hgdagger"))
        if m is None or h is None:
            continue
        ok = within(float(m["final_metric"]), float(m["oracle"]), 0.05, test(t))
        base = d0.get((t, ln), 0.0)
        mq, hq = float(m["final_queries"]) - base, float(h["final_queries"]) - base
        lab, q = float(m["final_labels"]) <= float(h["final_labels"]), mq <= 0.25 * hq
        hits += ok and lab and q
        rows.append(
            f"| {t} | {ln} | {float(m['final_metric']):.3f} (oracle {float(m['oracle']):.3f}) | {'yes' if ok else 'no'} | "
            f"{float(m['final_labels']):.0f} vs {float(h['final_labels']):.0f}: {'yes' if lab else 'no'} | "
            f"{mq:.0f} vs {hq:.0f} ({mq / hq if hq else float('nan'):.0%}): {'yes' if q else 'no'} | "
            f"{'**yes**' if ok and lab and q else 'no'} |"
        )
    out += [
        f"At r = 0.2, MMD-IL (default) within 5 % of the oracle with ≤ HG-DAgger's labels and ≤ 25 % of its queries "
        f"(past D_0): "
        f"{hits} of {len(rows)} cells (the attention issue's target on the main benchmark: ≥ 11 of 14).",
        "",
        "| task | learner | final metric | within 5 %? | labels ≤ HG-DAgger's? | queries past D_0 ≤ 25 % of HG-DAgger's? | all |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]
    for rate in sorted({MethodName.parse(m).rate for m in rated}):
        wins, compared, lines = defaultdict(int), defaultdict(int), []
        for t, ln in cells:
            auc = {
                p: float(s[(t, ln, f"{p}@{rate}")]["auc_queries"])
                for p in ("mmdil", *PEERS)
                if (t, ln, f"{p}@{rate}") in s
            }
            if "mmdil" not in auc or len(auc) < 2:
                continue
            best = max(auc, key=auc.get)
            win = all(auc["mmdil"] >= v for v in auc.values())
            wins[t] += win
            compared[t] += 1
            lines.append(
                f"{t}/{ln}: " + ", ".join(f"{p} {v:.3f}" for p, v in auc.items()) + ("" if win else f" (best: {best})")
            )
        tasks_won = sum(1 for t in compared if wins[t] == compared[t])
        out += [
            f"AUC vs queries at r = {rate}: MMD-IL (default) ≥ every peer in {sum(wins.values())} of {len(lines)} "
            f"task × learner cells; on {tasks_won} of {len(compared)} tasks in every learner compared (the target on the main benchmark: ≥ 5 of 7).",
            "",
            *[f"- {x}" for x in lines],
            "",
        ]
    wc = [(t, ln, m) for t, ln, m in s if test(t) == "assisted" and m in ("mmdil", "mmdil@0.2")]
    if wc:
        out += [
            "Wheelchair training collisions (target 0 at alpha = 0, i.e. MMD-IL (default) at its fixed alpha, "
            "and at r = 0.2), summed over seeds, by who drove:",
            "",
        ]
        for t, ln, m in sorted(wc):
            r = s[(t, ln, m)]
            out.append(
                f"- {t}, {ln}, {m}: {r['train_collision']} (learner {r.get('train_collision_learner', '?')}, "
                f"oracle {r.get('train_collision_oracle', '?')})"
            )
        out.append("")
    return out


METHODS = [
    ("mmdil", "MMD-IL (default)"),
    ("mmdil_paper", "MMD-IL (paper)"),
    ("hgdagger", "HG-DAgger"),
    ("dagger", "DAgger"),
    ("bc", "BC"),
]


def attention_compact(summary, test) -> str:
    """One row per task, learner and query rate: each robot-gated method's final metric, its area under the
    normalised-metric-vs-queries curve and realised rate; HG-DAgger's final metric and queries beside them."""
    s = {(r["task"], r["learner"], r["method"]): r for r in summary}
    names = [
        ("mmdil", "MMD-IL (default)"),
        ("gated_mmd", "MMD gate, one learner"),
        ("gated_ensemble", "ensemble gate"),
        ("gated_ensemble_policy", "ensemble gate and policy"),
        ("gated_knn", "k-NN gate"),
    ]
    names = [(m, n) for m, n in names if any(k[2].startswith(m + "@") for k in s)]  # the methods this run has
    lines = [
        "| task (oracle) | learner | r | " + " | ".join(n for _, n in names) + " | HG-DAgger (all steps) |",
        "|" + "---|" * (4 + len(names)),
    ]
    rates = sorted({MethodName.parse(m).rate for _, _, m in s if MethodName.parse(m).rate}, key=float)
    for t, ln in sorted({(t, ln) for t, ln, _ in s}):
        d = 3 if test(t) == "assisted" else 2 if test(t) == "success" else 0
        for rate in rates:
            cells, best = (
                [],
                max(
                    (float(s[(t, ln, f"{m}@{rate}")]["auc_queries"]) for m, _ in names if (t, ln, f"{m}@{rate}") in s),
                    default=float("nan"),
                ),
            )
            for m, _ in names:
                r = s.get((t, ln, f"{m}@{rate}"))
                if r is None:
                    cells.append("–")
                    continue
                auc = float(r["auc_queries"])
                mark = "**" if auc == best else ""
                cells.append(
                    f"{float(r['final_metric']):.{d}f}, AUC {mark}{auc:.2f}{mark}, rate {float(r['query_rate_after_1']):.2f}"
                )
            h = s.get((t, ln, "hgdagger"))
            hg = "–" if h is None else f"{float(h['final_metric']):.{d}f} ({float(h['final_queries']):,.0f} queries)"
            oracle = float(next(iter(r for (a, b, _), r in s.items() if (a, b) == (t, ln)))["oracle"])
            lines.append(f"| {t} ({oracle:.{d}f}) | {ln} | {rate} | " + " | ".join(cells) + f" | {hg} |")
    return "\n".join(lines) + "\n"


def compact(summary, test) -> str:
    """One row per task and learner: each method's final metric (mean over seeds) with its labels, and the
    labels each needed to come within 5 % (seeds that got there)."""
    s = {(r["task"], r["learner"], r["method"]): r for r in summary}
    head = (
        "| task (oracle) | learner | "
        + " | ".join(n for _, n in METHODS)
        + " | labels to 5 %: "
        + " / ".join(n.replace("MMD-IL (default)", "default").replace("MMD-IL (paper)", "paper") for _, n in METHODS)
        + " |"
    )
    lines = [head, "|" + "---|" * (3 + len(METHODS))]
    for t, ln in sorted({(t, ln) for t, ln, _ in s}):
        d = {"assisted": 3, "success": 2}.get(test(t), 0)  # a success rate to 2 places, a return to units
        cells, to5 = [], []
        oracle = None
        for m, _ in METHODS:
            r = s.get((t, ln, m))
            if r is None:
                cells.append("–")
                to5.append("–")
                continue
            oracle = float(r["oracle"])
            cells.append(f"{float(r['final_metric']):.{d}f} ({float(r['final_labels']):,.0f})")
            v = float(r["labels_to_5%"])
            to5.append(
                "–"
                if v != v
                else f"{v:,.0f}"
                + ("" if r["reached_5%"] == r["seeds"] else f"<sup>{r['reached_5%']}/{r['seeds']}</sup>")
            )
        lines.append(f"| {t} ({oracle:.{d}f}) | {ln} | " + " | ".join(cells) + " | " + " / ".join(to5) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("benchmarks/results/label_efficiency")))
