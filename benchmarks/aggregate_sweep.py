"""Read a sweep's runs (``recipes/mmdil.py --multirun ...``) into one table and one figure.

    python recipes/mmdil.py --multirun hydra/launcher=joblib hydra.launcher.n_jobs=2 \\
        method=mmdil,hgdagger,dagger seed=0,1,2 env=car_pedal,pendulum
    python benchmarks/aggregate_sweep.py outputs/sweeps/<time>

Writes to the sweep folder: iterations.csv (every job's rows, with its env), summary.md (per env and method:
final test return and labels, mean ± std over the seeds, and how many runs) and one PNG per env (test
return against cumulative oracle labels).
"""

import argparse
import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_recipes.experiment import aggregate, read_cell, write_csv


def read_runs(sweep: Path) -> list[dict]:
    rows = []
    for path in sorted(sweep.glob("*/*.csv")):
        if path.parent.name.isdigit():  # one folder per job (hydra.sweep.subdir)
            with path.open() as f:
                rows += [
                    {**{k: read_cell(v) for k, v in r.items()}, "job": int(path.parent.name)} for r in csv.DictReader(f)
                ]
    if not rows:
        raise SystemExit(f"no job CSVs under {sweep}/<job number>/")
    return rows


def summarise(rows: list[dict]) -> str:
    last = {}
    for r in rows:
        key = r["job"]
        if key not in last or r["iteration"] > last[key]["iteration"]:
            last[key] = r
    final = list(last.values())
    ret = {(a["env"], a["method"]): a for a in aggregate(final, ["env", "method"], "test_reward_mean")}
    lab = {(a["env"], a["method"]): a for a in aggregate(final, ["env", "method"], "cumulative_labels")}
    lines = ["| env | method | final test return | labels | runs |", "|---|---|---|---|---|"]
    for key in sorted(lab):
        r, n = ret.get(key), lab[key]
        rs = f"{r['mean']:.1f} ± {r['std']:.1f}" if r else "–"
        lines.append(f"| {key[0]} | {key[1]} | {rs} | {n['mean']:.0f} ± {n['std']:.0f} | {n['n']} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], sweep: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for env in sorted({r["env"] for r in rows}):
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        sel = [r for r in rows if r["env"] == env]
        for method in sorted({r["method"] for r in sel}):
            x = aggregate([r for r in sel if r["method"] == method], ["iteration"], "cumulative_labels")
            y = {
                a["iteration"]: a
                for a in aggregate([r for r in sel if r["method"] == method], ["iteration"], "test_reward_mean")
            }
            x.sort(key=lambda a: a["iteration"])
            pts = [(a["mean"], y[a["iteration"]]["mean"], y[a["iteration"]]["std"]) for a in x if a["iteration"] in y]
            ax.errorbar(
                [p[0] for p in pts],
                [p[1] for p in pts],
                yerr=[p[2] for p in pts],
                marker="o",
                ms=3,
                capsize=2,
                label=method,
            )
        ax.set_xscale("symlog", linthresh=100)
        ax.set_xlabel("cumulative oracle labels")
        ax.set_ylabel("test return")
        ax.set_title(env)
        ax.legend(fontsize=8)
        path = sweep / f"{env.replace('/', '_')}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
        out.append(path)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweep", type=Path, help="the sweep folder (hydra.sweep.dir)")
    args = ap.parse_args()
    rows = read_runs(args.sweep)
    write_csv(rows, args.sweep / "iterations.csv")
    (args.sweep / "summary.md").write_text(summarise(rows))
    figures = plot(rows, args.sweep)
    print((args.sweep / "summary.md").read_text())
    print("wrote", args.sweep / "iterations.csv", args.sweep / "summary.md", *figures)


if __name__ == "__main__":
    main()
