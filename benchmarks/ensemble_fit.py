"""Fit time of the bootstrap ensemble: K members in one batched pass vs one member, vs a loop of K fits.

    python benchmarks/ensemble_fit.py                    # n = 1,650 pairs of 39-D states -> 4-D actions, K = 5
    python benchmarks/ensemble_fit.py --n 600 --members 10

Prints the median fit time (of ``--repeats``) of, all in this process, on one thread (as the benchmarks run):
  (a) one member: ``MLPLearner()`` (the default MLP, 2,000 gradient steps);
  (b) ``EnsembleLearner(MLPLearner(), members=K)``: all members in one batched pass (the fast path);
  (c) the same with ``batched=False``: a Python loop of K fits (the reference path);
  (d) what the ensemble gate cost per iteration before: the learner and then K bootstrap copies fitted one by one
      (``EnsembleNovelty(batched=False)``), K + 1 fits;
  (e) the ensemble gate now: the learner and the K copies in one batched pass (``EnsembleNovelty``);
and the ratios b / a (target <= 2 at K = 5), c / b, d / b and d / e. With ``EnsembleLearner`` as the learner
(``gated_ensemble_policy``) one iteration costs (b) alone. The sizes are a Meta-World run's last iteration
(1,650 labels, 39-D observations, 4-D actions); the data are synthetic (only the time is measured).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from torchrl_mmdil import EnsembleLearner, EnsembleNovelty, MLPLearner


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1650)
    p.add_argument("--obs-dim", type=int, default=39)
    p.add_argument("--action-dim", type=int, default=4)
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(args.n, args.obs_dim, generator=g)
    y = torch.tanh(x[:, : args.action_dim] + 0.5 * x[:, args.action_dim : 2 * args.action_dim])
    base = MLPLearner()
    k = args.members

    def gate(batched: bool):
        base.fit(x, y)
        EnsembleNovelty(base, members=k, batched=batched).fit(x, y)

    rows = {
        "one member": _median_time(lambda: base.fit(x, y), args.repeats),
        f"EnsembleLearner, {k} members, batched": _median_time(
            lambda: EnsembleLearner(base, k).fit(x, y), args.repeats
        ),
        f"EnsembleLearner, {k} members, batched=False": _median_time(
            lambda: EnsembleLearner(base, k, batched=False).fit(x, y), args.repeats
        ),
        f"learner + {k} copies one by one (before)": _median_time(lambda: gate(False), args.repeats),
        f"learner + {k} copies batched (EnsembleNovelty)": _median_time(lambda: gate(True), args.repeats),
    }
    print(
        f"n={args.n}, {args.obs_dim}-D -> {args.action_dim}-D, {base.steps} steps, 1 thread; median of {args.repeats}"
    )
    for name, t in rows.items():
        print(f"  {name:45s} {t:7.2f} s")
    one, batched, loop, before, now = rows.values()
    print(f"batched / one member: {batched / one:.2f} (target <= 2 at K = 5)")
    print(f"loop of {k} fits / batched: {loop / batched:.2f}")
    print(f"the ensemble gate before / an EnsembleLearner's one pass: {before / batched:.2f}")
    print(f"the ensemble gate before / now (EnsembleNovelty batched): {before / now:.2f}")


if __name__ == "__main__":
    main()
