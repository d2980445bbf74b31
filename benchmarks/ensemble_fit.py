"""Fit time of the bootstrap ensemble: K members in one batched pass vs one member, vs a loop of K fits, vs the
hand-written fast fits this replaced (run from an earlier commit, in this same run).

    python benchmarks/ensemble_fit.py                    # n = 1,650 pairs of 39-D states -> 4-D actions, K = 5
    python benchmarks/ensemble_fit.py --n 600 --members 10 --before none

Prints the median fit time (of ``--repeats``), on one thread (as the benchmarks run), of:
  (a) one member: ``MLPLearner(early_stopping=None)`` (2,000 gradient steps: torchrl's BCLoss, fused Adam);
  (b) ``EnsembleLearner(that, members=K)``: all members in one batched pass (the fast path: the stacked MLP
      forward, one ``baddbmm`` per layer, autograd);
  (c) the same pass under ``torch.vmap`` of the base's loss (``fast_paths(False)``: the generic path any actor
      takes);
  (d) ``batched=False``: a Python loop of K fits (the reference);
  (e) with ``--before REV`` (default 63535a6, the last commit with the hand-written backward): that commit's
      fastest way to fit K members, a loop of its fast single fits, timed in a subprocess on this machine now;
and the ratios b / a (target <= 2 at K = 5) and b / e (target <= 1). The sizes are a Meta-World run's last
iteration (1,650 labels, 39-D observations, 4-D actions); the data are synthetic (only the time is measured).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from torchrl_mmdil import EnsembleLearner, MLPLearner, fast_paths

ROOT = Path(__file__).resolve().parents[1]

_BEFORE = """
import statistics, time, torch
torch.set_num_threads(1)
from torchrl_mmdil import MLPLearner
g = torch.Generator().manual_seed(0)
x = torch.randn({n}, {d}, generator=g)
y = torch.tanh(x[:, :{k}] + 0.5 * x[:, {k}:2 * {k}])
rows = torch.randint({n}, ({m}, {n}), generator=torch.Generator().manual_seed({n}))
times = []
for _ in range({repeats}):
    s = time.perf_counter()
    for j in range({m}):
        MLPLearner(steps=2000, seed=j).fit(x[rows[j]], y[rows[j]])
    times.append(time.perf_counter() - s)
print(statistics.median(times))
"""


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _before(rev: str, args) -> float:
    """The loop of K fast single fits of commit ``rev`` (a worktree of it, its code first on the path)."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev], check=True,
                       capture_output=True)  # fmt: skip
        try:
            code = _BEFORE.format(n=args.n, d=args.obs_dim, k=args.action_dim, m=args.members, repeats=args.repeats)
            env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
            out = subprocess.run(
                [sys.executable, "-c", code], env=env, cwd=tree, check=True, capture_output=True, text=True
            )  # cwd: the earlier commit's package, not this checkout's, comes first on the path
            return float(out.stdout.strip().splitlines()[-1])
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1650)
    p.add_argument("--obs-dim", type=int, default=39)
    p.add_argument("--action-dim", type=int, default=4)
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--before", default="63535a6", help="a commit to time the earlier fast fits of, or 'none'")
    args = p.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(args.n, args.obs_dim, generator=g)
    y = torch.tanh(x[:, : args.action_dim] + 0.5 * x[:, args.action_dim : 2 * args.action_dim])
    base = MLPLearner(early_stopping=None)
    k = args.members

    def vmapped():
        with fast_paths(False):
            EnsembleLearner(base, k).fit(x, y)

    rows = {
        "(a) one member": _median_time(lambda: base.fit(x, y), args.repeats),
        f"(b) EnsembleLearner, {k} members, batched": _median_time(
            lambda: EnsembleLearner(base, k).fit(x, y), args.repeats
        ),
        "(c) the same under torch.vmap": _median_time(vmapped, args.repeats),
        "(d) EnsembleLearner, batched=False": _median_time(
            lambda: EnsembleLearner(base, k, batched=False).fit(x, y), args.repeats
        ),
    }
    if args.before != "none":
        rows[f"(e) {k} fast single fits of {args.before}"] = _before(args.before, args)
    print(
        f"n={args.n}, {args.obs_dim}-D -> {args.action_dim}-D, {base.steps} steps, 1 thread; median of {args.repeats}"
    )
    for name, t in rows.items():
        print(f"  {name:45s} {t:7.2f} s")
    t = list(rows.values())
    print(f"b / a (batched / one member): {t[1] / t[0]:.2f} (target <= 2 at K = 5)")
    print(f"c / b (vmap / the stacked MLP): {t[2] / t[1]:.2f}")
    print(f"d / b (loop of {k} fits / batched): {t[3] / t[1]:.2f}")
    if len(t) > 4:
        print(f"b / e (batched / the earlier loop of fast fits): {t[1] / t[4]:.2f} (target <= 1)")


if __name__ == "__main__":
    main()
