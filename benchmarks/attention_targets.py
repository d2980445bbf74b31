"""The equal-attention targets, checked on a finished run: python benchmarks/attention_targets.py [DIR]

Reads ``DIR/summary.csv`` (default benchmarks/results/label_efficiency_attention, written by
``benchmarks/label_efficiency.py --config-name label_efficiency_attention``) and writes
``DIR/attention_targets.md``:

1. at equal attention, per robot-gated method (one setting for every task): the task x learner cells where its
   final metric is at least HG-DAgger's minus 5 % of the oracle's (the navigation tasks' intervention ratio: at
   most HG-DAgger's + 0.05; a success rate: at least HG-DAgger's - 0.05) with the robot driving >= 70 % of the
   training steps; the best method's count is the target's number;
2. every rate cell (a method at a target query rate r): the realised rate after iteration 1 within +-20 % of r;
3. the switch-back rule (``<gate>:hold<k>``) against its plain gate: hand-overs per 1,000 training steps at most
   half the plain gate's, at equal quality (final metric not worse by more than the 5 % above);
4. the strict budget (``<gate>:strict``) against the plain gate: rate cells held, final metric and training
   collisions by who drove (what always asking a state more novel than the window buys in safety);
5. the risk gate (``<gate>:risk``) against the plain gate: fewer training collisions with the learner driving, at
   equal quality.

Every miss is listed as a miss.
"""

import csv
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_recipes.methods import MethodName, method_label


def _read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def _test(task: str) -> str:
    return "assisted" if "wheelchair" in task else "success" if task.startswith("mw_") else "return"


def not_worse(metric: float, than: float, oracle: float, test: str, tol: float = 0.05) -> bool:
    """``metric`` at most ``tol`` of the oracle's scale worse than ``than`` (lower is better for ``assisted``)."""
    if test == "assisted":
        return metric <= than + tol + 1e-9
    if test == "success":
        return metric >= than - tol - 1e-9
    return metric >= than - tol * abs(oracle)


def _f(r, k):
    v = r.get(k, "")
    return float(v) if v not in ("", None) else float("nan")


def _fmt(v, test):
    d = 3 if test == "assisted" else 2
    return "–" if v != v else f"{v:.{d}f}" if test != "return" else f"{v:.1f}"


def main(out: Path) -> str:
    summary = _read(out / "summary.csv")
    s = {(r["task"], r["learner"], r["method"]): r for r in summary}
    cells = sorted({(t, ln) for t, ln, _ in s})
    gated = sorted({m for _, _, m in s if MethodName.parse(m).rate is not None})
    text = [f"Equal-attention targets from `{out}/summary.csv` ({len(cells)} task × learner cells).", ""]

    # 1. at equal attention vs HG-DAgger
    met = defaultdict(list)
    lines = [
        "| task | learner | HG-DAgger final (queries) | " + " | ".join(method_label(m) for m in gated) + " |",
        "|---|---|---|" + "---|" * len(gated),
    ]
    for t, ln in cells:
        h = s.get((t, ln, "hgdagger"))
        if h is None:
            continue
        test, om, hm = _test(t), _f(h, "oracle"), _f(h, "final_metric")
        row = f"| {t} | {ln} | {_fmt(hm, test)} ({_f(h, 'final_queries'):.0f}) |"
        for m in gated:
            r = s.get((t, ln, m))
            if r is None:
                row += " – |"
                continue
            fm, drive = _f(r, "final_metric"), _f(r, "robot_driven")
            ok = not_worse(fm, hm, om, test) and drive >= 0.7
            if ok:
                met[m].append((t, ln))
            row += (
                f" {'**' if ok else ''}{_fmt(fm, test)}{'**' if ok else ''} "
                f"({_f(r, 'final_queries'):.0f} q, robot {drive:.2f}) |"
            )
        lines.append(row)
    n_cells = len(lines) - 2
    best = max(gated, key=lambda m: len(met[m])) if gated else None
    text += [
        "### 1. At equal attention: the robot-gated methods against HG-DAgger",
        "",
        "Bold: final metric ≥ HG-DAgger's − 5 % of the oracle's (wheelchair: intervention ratio ≤ HG-DAgger's + 0.05) "
        "with the robot driving ≥ 70 % of the training steps. Per method, the cells met:",
        "",
        *[f"- {method_label(m)}: {len(met[m])} of {n_cells}" for m in gated],
        "",
        f"Best method: **{method_label(best)}**, {len(met[best])} of {n_cells} cells." if best else "No gated method.",
        "",
        *lines,
        "",
    ]

    # 2. rate cells
    lines = ["| method | cells within ±20 % of r | outside (task / learner: realised rate) |", "|---|---|---|"]
    for m in gated:
        r_target = MethodName.parse(m).query_rate
        inside, outside = 0, []
        for t, ln in cells:
            r = s.get((t, ln, m))
            if r is None:
                continue
            q = _f(r, "query_rate_after_1")
            if abs(q - r_target) <= 0.2 * r_target:
                inside += 1
            else:
                outside.append(f"{t} / {ln}: {q:.3f}")
        lines.append(f"| {method_label(m)} | {inside} of {inside + len(outside)} | {'; '.join(outside) or '–'} |")
    text += ["### 2. Every budget: the realised query rate after iteration 1", "", *lines, ""]

    # 3. hold vs plain; 4. strict vs plain
    sections = (
        ("hold", "3. The switch-back rule (hold)"),
        ("strict", "4. The strict budget"),
        ("risk", "5. The risk gate"),
    )
    for tag, title in sections:
        pairs = [
            (m, str(MethodName(n.base, None, n.rate)))
            for m in gated
            if ((n := MethodName.parse(m)).tag or "").startswith(tag) and str(MethodName(n.base, None, n.rate)) in gated
        ]
        if not pairs:
            continue
        lines = [
            "| gate | task | learner | final metric (plain → variant) | switches / 1,000 steps (plain → variant) | "
            "realised rate (plain → variant) | train collisions, learner / oracle driving (plain → variant) | "
            + {
                "hold": "halved at equal quality |",
                "strict": "variant's rate within ±20 % |",
                "risk": "fewer learner-driven collisions at equal quality |",
            }[tag],
            "|---|---|---|---|---|---|---|---|",
        ]
        count = defaultdict(int)
        total = defaultdict(int)
        for m, plain in pairs:
            for t, ln in cells:
                a, b = s.get((t, ln, plain)), s.get((t, ln, m))
                if a is None or b is None:
                    continue
                test, om = _test(t), _f(a, "oracle")
                fa, fb = _f(a, "final_metric"), _f(b, "final_metric")
                sa, sb = _f(a, "switches_per_1000"), _f(b, "switches_per_1000")
                qa, qb = _f(a, "query_rate_after_1"), _f(b, "query_rate_after_1")
                rate = MethodName.parse(m).query_rate
                if tag == "hold":
                    ok = sb <= 0.5 * sa and not_worse(fb, fa, om, test)
                elif tag == "strict":
                    ok = abs(qb - rate) <= 0.2 * rate
                else:
                    ok = int(b.get("train_collision_learner") or 0) < int(a.get("train_collision_learner") or 0)
                    ok = ok and not_worse(fb, fa, om, test)
                count[plain] += ok
                total[plain] += 1
                lines.append(
                    f"| {method_label(plain)} | {t} | {ln} | {_fmt(fa, test)} → {_fmt(fb, test)} | {sa:.1f} → {sb:.1f} | "
                    f"{qa:.3f} → {qb:.3f} | {a.get('train_collision_learner', '0')} / {a.get('train_collision_oracle', '0')} → "
                    f"{b.get('train_collision_learner', '0')} / {b.get('train_collision_oracle', '0')} | "
                    f"{'**yes**' if ok else 'no'} |"
                )
        text += [
            f"### {title}",
            "",
            *[f"- {method_label(p)}: {count[p]} of {total[p]} cells" for p in total],
            "",
            *lines,
            "",
        ]
    out_text = "\n".join(text)
    (out / "attention_targets.md").write_text(out_text)
    return out_text


if __name__ == "__main__":
    print(main(Path(sys.argv[1] if len(sys.argv) > 1 else "benchmarks/results/label_efficiency_attention")))
