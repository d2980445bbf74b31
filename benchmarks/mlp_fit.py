"""Fit time of the MLP learners: the fast path (the backward pass written out) vs the reference (autograd).

    python benchmarks/mlp_fit.py                     # a Meta-World run's last fit and a classic task's
    python benchmarks/mlp_fit.py --repeats 5

For each size (n pairs, d-D observations -> k-D actions) prints the median fit time (of ``--repeats``), all in
this process on one thread (as the benchmarks run), of ``MLPLearner()`` (the default: 64×64, 2,000 steps) and
``EnsembleLearner(MLPLearner(), members=5)`` (batched), each with the fast paths on and off
(``torchrl_mmdil.fast_paths``), the ratio reference / fast, and whether the two fits' weights are equal bit for
bit (they must be: the fast path calls the kernels autograd calls). The data are synthetic: only the time is
measured.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from torchrl_mmdil import EnsembleLearner, MLPLearner, fast_paths

SIZES = {"Meta-World, last fit": (1650, 39, 4), "lunar lander, last fit": (3300, 8, 2), "car, first fit": (100, 2, 1)}


def _timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--members", type=int, default=5)
    args = p.parse_args()
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    torch.set_num_threads(1)
    print(f"1 thread; median of {args.repeats}; MLPLearner() = 64×64 tanh, 2,000 Adam steps of 256")
    print(f"{'size':40s} {'learner':22s} {'reference s':>11s} {'fast s':>7s} {'ratio':>6s}  bit for bit")
    for name, (n, d, k) in SIZES.items():
        g = torch.Generator().manual_seed(0)
        x = torch.randn(n, d, generator=g)
        y = torch.tanh(x[:, :k] + 0.5 * x[:, k : 2 * k])
        for label, learner in (
            ("MLPLearner()", MLPLearner()),
            (f"EnsembleLearner(K={args.members})", EnsembleLearner(MLPLearner(), args.members)),
        ):
            with fast_paths(False):
                slow_s, slow = _timed(lambda: learner.fit(x, y), args.repeats)
            with fast_paths(True):
                fast_s, fast = _timed(lambda: learner.fit(x, y), args.repeats)
            same = all(torch.equal(a, b) for a, b in zip(slow.module.parameters(), fast.module.parameters()))
            print(
                f"{name + f' ({n} × {d} -> {k})':40s} {label:22s} {slow_s:11.2f} {fast_s:7.2f} {slow_s / fast_s:6.2f}  "
                f"{'yes' if same else 'NO'}"
            )


if __name__ == "__main__":
    main()
