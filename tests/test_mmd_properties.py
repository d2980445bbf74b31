"""Property tests of MMDIndex (hypothesis): exact == float64 brute force on any data, incremental == rebuilt,
Nystrom routes like exact."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_mmdil import MMDIndex


def brute(q, parts, sigma):
    """MMD from its definition, dense float64 kernel matrices."""
    k = lambda a, b: torch.exp(-torch.cdist(a, b).pow(2) / (2 * sigma**2))  # noqa: E731
    return torch.stack([(1 - 2 * k(q, D).mean(1) + k(D, D).mean()).clamp(min=0).sqrt() for D in parts], -1)


@st.composite
def datasets(draw):
    d = draw(st.integers(1, 8))
    k = draw(st.integers(1, 3))
    scale = 10.0 ** draw(st.integers(-6, 6))
    offset = draw(st.sampled_from([0.0, 1.0, -1e3, 3e3])) * max(scale, 1.0)
    seed = draw(st.integers(0, 2**31 - 1))
    g = torch.Generator().manual_seed(seed)
    parts = []
    for _ in range(k):
        n = draw(st.integers(1, 50))
        x = offset + scale * torch.randn(n, d, generator=g, dtype=torch.float64)
        if draw(st.booleans()):  # duplicates
            x = torch.cat([x, x[: max(1, n // 2)]])
        if d > 1 and draw(st.booleans()):  # a constant column
            x[:, 0] = offset
        parts.append(x.float().double())  # what a float32 env would hand over
    q = (offset + scale * torch.randn(7, d, generator=g, dtype=torch.float64)).float().double()
    sigma = scale * draw(st.floats(0.3, 3.0))
    return parts, q, sigma


@settings(max_examples=60, deadline=None, derandomize=True)  # the same examples on every run (CI)
@given(datasets())
def test_exact_equals_float64_brute_force(data):
    parts, q, sigma = data
    index = MMDIndex(bandwidth=sigma, standardize=False)
    for p in parts:
        index.add_partition(p.float())
    got = index.index(q.float()).double()
    assert (got - brute(q, parts, sigma)).abs().max().item() < 1e-5


@settings(max_examples=40, deadline=None, derandomize=True)  # the same examples on every run (CI)
@given(datasets(), st.integers(1, 20))
def test_incremental_append_equals_rebuild(data, m):
    parts, q, sigma = data
    extra = parts[0][:m] + 0.5 * sigma
    grown = MMDIndex(bandwidth=sigma, standardize=False)
    for p in parts:
        grown.add_partition(p.float())
    grown.extend_partition(0, extra.float())
    rebuilt = MMDIndex(bandwidth=sigma, standardize=False)
    rebuilt.add_partition(torch.cat([parts[0], extra]).float())
    for p in parts[1:]:
        rebuilt.add_partition(p.float())
    assert grown.sizes == rebuilt.sizes
    assert torch.allclose(grown.self_terms, rebuilt.self_terms, rtol=1e-5, atol=1e-7)
    assert (grown.index(q.float()) - rebuilt.index(q.float())).abs().max().item() < 1e-5


@settings(max_examples=25, deadline=None, derandomize=True)  # the same examples on every run (CI)
@given(st.integers(0, 2**31 - 1), st.integers(2, 6))
def test_nystrom_routes_like_exact(seed, k):
    g = torch.Generator().manual_seed(seed)
    parts = [torch.randn(int(torch.randint(20, 120, (1,), generator=g)), 4, generator=g) + 3.0 * j for j in range(k)]
    exact = MMDIndex()
    for p in parts:
        exact.add_partition(p)
    nys = exact.with_method("nystrom", num_landmarks=512)
    pool = torch.cat(parts)
    q = pool[torch.randperm(len(pool), generator=g)[:200]]
    q = q + 0.1 * torch.randn(q.shape, generator=g)
    agree = (exact.index(q).argmin(-1) == nys.index(q).argmin(-1)).float().mean().item()
    assert agree >= 0.995
