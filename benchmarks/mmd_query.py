"""Queries/s of the MMD index: naive per-step scikit-learn vs exact vs Nystrom, plus the bandwidth roofline.

    python benchmarks/mmd_query.py            # full grid: m up to 1e6 (several minutes on 2 cores)
    python benchmarks/mmd_query.py --quick    # m up to 1e4

For every total size m, width d and batch B it prints queries/s of
  (a) naive: what a user writes first: per state, per dataset, sklearn ``rbf_kernel`` against the data and
      the O(n^2) self term recomputed (skipped where one query would take more than a few seconds);
  (b) exact: ``MMDIndex(method="exact")`` (self terms cached, one pass over all data per batch);
  (c) nystrom: ``MMDIndex(method="nystrom")`` (1024 landmarks, exact self terms).
For (b) at B = 1 it prints the achieved bytes/s against a float32 matrix-vector product of the same
[m, d] matrix timed in the same run (the memory-bandwidth roofline of an O(m d) query), and at the
largest m the Nystrom error on clustered data: argmin agreement and p99 |MMD_nystrom - MMD_exact|.
Data: clustered, one partition per cluster of at most 5,000 points (MMD-IL's datasets are corrections
gathered in distinct regions).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
import torch
from sklearn.metrics.pairwise import rbf_kernel

from torchrl_mmdil import MMDIndex


def clustered(m: int, d: int, part: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    k = max(1, math.ceil(m / part))
    centres = torch.randn(k, d, generator=g) * 2.0
    sizes = [part] * (m // part) + ([m % part] if m % part else [])
    parts = [centres[i] + 0.6 * torch.randn(n, d, generator=g) for i, n in enumerate(sizes)]
    return parts, centres


def queries(centres: torch.Tensor, n: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(0, centres.shape[0], (n,), generator=g)
    return centres[idx] + 0.8 * torch.randn(n, centres.shape[1], generator=g)


def timeit(fn, min_time: float = 0.3, max_reps: int = 200) -> float:
    """Median seconds per call (after one warm-up call)."""
    fn()
    times, start = [], time.perf_counter()
    while (time.perf_counter() - start < min_time or len(times) < 3) and len(times) < max_reps:
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def naive_query(s: np.ndarray, parts: list[np.ndarray], gamma: float) -> np.ndarray:
    out = np.empty(len(parts))
    for k, x in enumerate(parts):
        cross = rbf_kernel(s[None], x, gamma=gamma).mean()
        self_term = rbf_kernel(x, x, gamma=gamma).mean()
        out[k] = math.sqrt(max(1.0 - 2.0 * cross + self_term, 0.0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="m in {1e3, 1e4} only")
    ap.add_argument("--sizes", type=float, nargs="*", default=None)
    ap.add_argument("--dims", type=int, nargs="*", default=[4, 21, 63])
    ap.add_argument("--batches", type=int, nargs="*", default=[1, 64, 1024])
    ap.add_argument("--part", type=int, default=5000, help="points per partition (cluster)")
    ap.add_argument("--landmarks", type=int, default=1024)
    ap.add_argument("--no-build", action="store_true", help="skip the partition-build rows")
    args = ap.parse_args()
    sizes = [int(m) for m in (args.sizes or ([1e3, 1e4] if args.quick else [1e3, 1e4, 1e5, 1e6]))]
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    print(
        f"{'m':>8} {'d':>3} {'B':>5} {'naive q/s':>11} {'exact q/s':>11} {'nystrom q/s':>12} {'nys/exact':>9} "
        f"{'exact GB/s':>10} {'GEMV GB/s':>9} {'roofline':>8}"
    )
    summary = []
    for d in args.dims:
        for m in sizes:
            parts, centres = clustered(m, d, min(args.part, m))
            t0 = time.perf_counter()
            exact = MMDIndex()
            for p in parts:
                exact.add_partition(p)
            build_exact = time.perf_counter() - t0
            nys = exact.with_method("nystrom", num_landmarks=args.landmarks)
            t0 = time.perf_counter()
            nys.index(queries(centres, 1))  # builds the landmarks
            build_nys = time.perf_counter() - t0
            data = torch.cat([exact.partition(k) for k in range(exact.num_partitions)])  # the same [m, d] matrix
            vec = torch.randn(d)
            t_gemv = timeit(lambda: torch.mv(data, vec))
            gemv_bw = m * d * 4 / t_gemv
            np_parts = [((p - exact.mean) / exact.std).numpy().astype(np.float64) for p in parts]
            gamma = 1.0 / (2.0 * exact.bandwidth**2)
            for B in args.batches:
                q = queries(centres, B)
                t_exact = timeit(lambda: exact.index(q))
                t_nys = timeit(lambda: nys.index(q))
                # naive: a Python loop over states; time a few states and scale to B
                cost_one = sum(n * n for n in exact.sizes) * d
                if cost_one <= 1e10:
                    qs = ((q[: min(B, 3)] - exact.mean) / exact.std).numpy().astype(np.float64)
                    t_n = timeit(lambda: [naive_query(s, np_parts, gamma) for s in qs], min_time=0.2, max_reps=5) / len(
                        qs
                    )
                    naive = f"{1.0 / t_n:11.1f}"
                else:
                    naive = f"{'skipped':>11}"
                bw = f"{m * d * 4 / t_exact / 1e9:10.2f}" if B == 1 else f"{'':>10}"
                gb = f"{gemv_bw / 1e9:9.2f}" if B == 1 else f"{'':>9}"
                roof = f"{(m * d * 4 / t_exact) / gemv_bw:8.0%}" if B == 1 else f"{'':>8}"
                print(
                    f"{m:>8} {d:>3} {B:>5} {naive} {B / t_exact:11.1f} {B / t_nys:12.1f} {t_exact / t_nys:9.1f} "
                    f"{bw} {gb} {roof}",
                    flush=True,
                )
                if B == 1:
                    summary.append((m, d, t_exact, t_nys, (m * d * 4 / t_exact) / gemv_bw))
            if m == sizes[-1]:
                q = queries(centres, 2000, seed=7)
                e, a = exact.index(q), nys.index(q)
                agree = (e.argmin(-1) == a.argmin(-1)).float().mean().item()
                p99 = (e - a).abs().quantile(0.99).item()
                print(
                    f"   nystrom accuracy at m={m}, d={d} (2000 clustered queries, {exact.num_partitions} partitions): "
                    f"argmin agreement {agree:.2%}, p99 |dMMD| {p99:.2e}; build exact {build_exact:.1f}s, "
                    f"nystrom {build_nys:.1f}s",
                    flush=True,
                )
    big = [s for s in summary if s[0] == sizes[-1]]
    for m, d, te, tn, roof in big:
        print(
            f"m={m} d={d} B=1: exact {te * 1e3:.2f} ms/query ({roof:.0%} of GEMV roofline), "
            f"nystrom {tn * 1e6:.0f} us/query, {te / tn:.0f}x faster"
        )
    if not args.no_build:  # building a partition: its O(n^2) self term (benchmarks/partition_build.py)
        from partition_build import main as build_rows  # this script's folder is on sys.path

        print("partition build:")
        print(build_rows(), end="", flush=True)


if __name__ == "__main__":
    main()
