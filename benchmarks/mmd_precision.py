"""How far each exact MMD path is from a float64 brute force: python benchmarks/mmd_precision.py

The exact index answers a policy step's few states in float64 numpy ("few-states" path) and a batch in one
float32 GEMM with float64 accumulation ("batched" path; also a single state once rows x width > 2^16). This
script measures, for each path, the largest |MMD - MMD_float64| over states placed where float32 loses the
most (next to a one-point partition several bandwidths from D_0's centre, and ordinary states), at the
default bandwidth and at small ones, for d = 4 and d = 63, and whether a state's MMD depends on its batch.
Writes benchmarks/results/mmd_precision.md (``out=...``).
"""

import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_recipes.experiment import write_markdown
from torchrl_mmdil import MMDIndex


def brute(index: MMDIndex, parts: list, q: torch.Tensor) -> torch.Tensor:
    """MMD of every state to every partition in float64, with the index's own scaling (its float32 mean/std/sigma)."""
    mean, std, sigma = index.mean.double(), index.std.double(), float(index.bandwidth)
    z = lambda x: (x.double() - mean) / std  # noqa: E731
    k = lambda a, b: torch.exp(-torch.cdist(z(a), z(b)).pow(2) / (2 * sigma**2))  # noqa: E731
    cols = []
    for p in parts:
        sq = 1 - 2 * k(q, p).mean(-1) + k(p, p).mean()
        cols.append(sq.clamp(min=0).sqrt())
    return torch.stack(cols, -1)


def case(d: int, bandwidth, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    d0 = torch.randn(200, d, generator=g, dtype=torch.float64).float()
    index = MMDIndex(bandwidth=bandwidth)
    index.add_partition(d0)
    index64 = MMDIndex(bandwidth=bandwidth, precision="float64")
    index64.add_partition(d0)
    sigma = float(index.bandwidth) * float(index.std.mean())
    far = torch.zeros(1, d) + 4 * sigma  # a one-point partition 4 bandwidths out
    index.add_partition(far)
    index64.add_partition(far)
    near = far + 0.05 * sigma * torch.randn(40, d, generator=g)  # right next to it: MMD small, cancellation large
    ordinary = torch.randn(40, d, generator=g)
    q = torch.cat([near, ordinary])
    want = brute(index, [d0, far], q)
    few = torch.cat([index.index(q[i : i + 1]) for i in range(q.shape[0])])  # one state per call: few-states path
    batched = index.index(q.repeat(2, 1))[: q.shape[0]]  # 160 states: the batched GEMM path
    batched64 = index64.index(q.repeat(2, 1))[: q.shape[0]]  # the same, precision="float64"
    return {
        "d": d,
        "bandwidth": "median heuristic" if bandwidth is None else f"{bandwidth:g}",
        "sigma": float(index.bandwidth),
        "few": float((few.double() - want).abs().max()),
        "batched": float((batched.double() - want).abs().max()),
        "batch_dependence": float((few - batched).abs().max()),
        "batched64": float((batched64.double() - want).abs().max()),
        "batch_dependence64": float((few - batched64).abs().max()),
    }


def timing(n: int = 20_000, d: int = 39, batch: int = 1_000, repeats: int = 15) -> dict:
    """Seconds per batched query of ``batch`` states against ``n`` stored rows in 10 partitions, each precision
    (the best of ``repeats``, both timed in this process, interleaved)."""
    g = torch.Generator().manual_seed(0)
    indices = {p: MMDIndex(precision=p) for p in ("float32", "float64")}
    for k in range(10):
        part = torch.randn(n // 10, d, generator=g) + 0.3 * k
        for index in indices.values():
            index.add_partition(part)
    q = torch.randn(batch, d, generator=g)
    best = {p: float("inf") for p in indices}
    for _ in range(repeats):
        for p, index in indices.items():
            t = time.perf_counter()
            index.index(q)
            best[p] = min(best[p], time.perf_counter() - t)
    return {"n": n, "d": d, "batch": batch, **best}


def main(out: str = "benchmarks/results/mmd_precision.md") -> str:
    rows = [case(d, bw) for d in (4, 63) for bw in (None, 0.1, 1e-3)]
    lines = [
        "Largest |MMD − float64 brute force| per exact path (80 states: 40 next to a one-point partition 4σ from "
        "D_0's centre, 40 ordinary; D_0 = 200 standard-normal points).",
        "",
        "| d | bandwidth (standardised units) | σ | few-states path (float64, ≤ 64 states) | batched path (float32 GEMM, "
        'the default) | same state, batch of 1 vs 160 | batched path, `precision="float64"` | same state, batch of 1 '
        "vs 160, float64 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['d']} | {r['bandwidth']} | {r['sigma']:.3g} | {r['few']:.1e} | {r['batched']:.1e} | "
            f"{r['batch_dependence']:.1e} | {r['batched64']:.1e} | {r['batch_dependence64']:.1e} |"
        )
    t = timing()
    lines += [
        "",
        f"What float64 costs: one batched query of {t['batch']} states (d = {t['d']}) against {t['n']} stored rows in "
        f"10 partitions, best of 15, both in this process on {machine()}: float32 {t['float32'] * 1e3:.1f} ms, "
        f"float64 {t['float64'] * 1e3:.1f} ms ({t['float64'] / t['float32']:.2f}x).",
    ]
    return write_markdown(lines, out)


def machine() -> str:
    import os
    import platform

    return f"{platform.machine()} CPU, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads"


if __name__ == "__main__":
    kw = dict(a.split("=", 1) for a in sys.argv[1:])
    print(main(kw.get("out", "benchmarks/results/mmd_precision.md")))
