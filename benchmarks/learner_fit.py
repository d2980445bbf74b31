"""Fit time of the MLP preset (torchrl's BCLoss, torch's Adam, autograd) at the benchmarks' data sizes.

    python benchmarks/learner_fit.py                     # a Meta-World run's last fit, the lunar lander's, the car's
    python benchmarks/learner_fit.py --repeats 5 --compile

For each size (n pairs, d-D observations -> k-D actions) prints the median fit time (of ``--repeats``), all in
this process on one thread (as the benchmarks run), of:
  - ``MLPLearner()``: the default (at most 2,000 steps, held-out early stopping; the steps it chose);
  - ``MLPLearner(early_stopping=None)``: exactly 2,000 steps;
  - the same with torch's single-tensor Adam (``optimizer=partial(Adam, foreach=False)``): what fusing saves;
  - with ``--compile``: the actor under ``torch.compile`` (compiled once per fit, as a loop would);
The data are synthetic: only the time is measured.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import torch

from torchrl_mmdil import MLPLearner

SIZES = {"Meta-World, last fit": (1650, 39, 4), "lunar lander, last fit": (3300, 8, 2), "car, first fit": (100, 2, 1)}
_SINGLE = functools.partial(torch.optim.Adam, lr=1e-3, foreach=False)


def _timed(fn, repeats: int):
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


class _Compiled(MLPLearner):
    """The preset with its actor's network under ``torch.compile``."""

    def _net(self, in_features, out_features, seed):
        return torch.compile(super()._net(in_features, out_features, seed))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--compile", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    print(f"one thread, median of {args.repeats}; torch {torch.__version__}")
    for name, (n, d, k) in SIZES.items():
        g = torch.Generator().manual_seed(0)
        x = torch.randn(n, d, generator=g)
        y = torch.tanh(x[:, :k] + 0.5 * x[:, k : 2 * k]) + 0.1 * torch.randn(n, k, generator=g)
        t_es, fit = _timed(lambda: MLPLearner().fit(x, y), args.repeats)
        t_fixed, _ = _timed(lambda: MLPLearner(early_stopping=None).fit(x, y), args.repeats)
        t_single, _ = _timed(lambda: MLPLearner(early_stopping=None, optimizer=_SINGLE).fit(x, y), args.repeats)
        print(f"{name} (n={n}, {d}-D -> {k}-D):")
        print(f"  MLPLearner()                      {t_es:6.2f} s  ({fit.module.trained_steps} steps chosen)")
        print(f"  MLPLearner(early_stopping=None)   {t_fixed:6.2f} s  (2,000 steps)")
        print(f"  the same, single-tensor Adam      {t_single:6.2f} s  (single / fused: {t_single / t_fixed:.2f})")
        if args.compile:
            t_comp, _ = _timed(lambda: _Compiled(early_stopping=None).fit(x, y), args.repeats)
            print(f"  the same, torch.compile'd actor   {t_comp:6.2f} s  (fixed / compiled: {t_fixed / t_comp:.2f})")


if __name__ == "__main__":
    main()
