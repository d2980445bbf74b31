"""Building one partition of the MMD index (its O(n^2) self term): python benchmarks/partition_build.py

Prints, side by side in one process: a 20,000 x 63 partition with one blocked pass over the full kernel
matrix (what the index did before) and with the symmetric pass (diagonal and upper blocks only, what it
does past 8,192 rows), their ratio and agreement; and a 1,000,000 x 63 partition with the unbiased
estimator (``MMDIndex(self_term_max_rows=...)``), its time, estimate and stated standard error (the exact
value would take hours here, so it is checked on the 20,000-row partition instead).
Writes benchmarks/results/partition_build.txt.
"""

import time
from pathlib import Path

import torch

from torchrl_mmdil import MMDIndex


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main() -> str:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(20_000, 63, generator=g)
    index = MMDIndex(bandwidth=5.0)
    index._fit_first(x)
    xs = index._scale(x).contiguous()
    plain, t_plain = timed(lambda: index._pair_sum(xs, xs))
    sym, t_sym = timed(lambda: index._self_sum(xs, 0))
    small = MMDIndex(bandwidth=5.0, self_term_max_rows=1_000)
    _, t_small = timed(lambda: small.add_partition(x))
    big = torch.randn(1_000_000, 63, generator=g)
    huge = MMDIndex(bandwidth=5.0, self_term_max_rows=100_000)
    _, t_big = timed(lambda: huge.add_partition(big))
    n = x.shape[0]
    lines = [
        f"torch threads: {torch.get_num_threads()}",
        f"20,000 x 63, one pass over the full kernel matrix: {t_plain:.2f} s",
        f"20,000 x 63, symmetric pass (default past 8,192 rows): {t_sym:.2f} s  ({t_plain / t_sym:.2f}x faster; "
        f"relative difference {abs(sym - plain) / plain:.1e})",
        f"20,000 x 63, estimated from 1e6 pairs: {t_small:.2f} s, self term {small.self_terms[0].item():.6f} vs exact "
        f"{plain / n**2:.6f} (stated standard error {small.self_term_stderr[0]:.1e})",
        f"1,000,000 x 63, estimated from 1e6 pairs: {t_big:.2f} s, self term {huge.self_terms[0].item():.6f} "
        f"(stated standard error {huge.self_term_stderr[0]:.1e})",
    ]
    text = "\n".join(lines) + "\n"
    out = Path(__file__).resolve().parent / "results" / "partition_build.txt"
    out.write_text(text)
    return text


if __name__ == "__main__":
    print(main())
