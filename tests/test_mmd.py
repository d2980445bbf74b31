import math

import pytest
import torch

import torchrl_mmdil._accel.small_mmd as small_mmd
import torchrl_mmdil.mmd as mmd_mod
from torchrl_mmdil import MMDIndex, median_heuristic
from torchrl_mmdil._accel.small_mmd import small_kernel, small_states


def brute_mmd(s, parts, sigma):
    """Float64 double loop of MMD(s, D) = sqrt(k(s,s) - 2/n sum k(s,x) + 1/n^2 sum k(x,x'))."""
    k = lambda a, b: math.exp(-float(((a - b) ** 2).sum()) / (2 * sigma**2))  # noqa: E731
    out = torch.zeros(len(s), len(parts), dtype=torch.float64)
    for i, x in enumerate(s):
        for j, D in enumerate(parts):
            n = len(D)
            cross = sum(k(x, y) for y in D)
            self_ = sum(k(a, b) for a in D for b in D)
            out[i, j] = math.sqrt(max(1.0 - 2.0 * cross / n + self_ / n**2, 0.0))
    return out


def make_parts(d, sizes=(25, 15, 8), seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(n, d, generator=g, dtype=torch.float64) * (1 + j) + 2.0 * j for j, n in enumerate(sizes)]


@pytest.fixture(params=["few states", "batched"])
def query_path(request, monkeypatch):
    """Runs a test on both exact query paths: a few CPU states in float64 numpy, and the batched torch path
    (every query batched when the few-states limit is 0)."""
    if request.param == "batched":
        monkeypatch.setattr(small_mmd, "SMALL_BATCH", 0)
    return request.param


@pytest.mark.parametrize("d", [1, 4, 9])
@pytest.mark.parametrize("sigma", [0.7, 2.5])
def test_exact_matches_double_loop(d, sigma, query_path):
    parts = make_parts(d)
    index = MMDIndex(bandwidth=sigma, standardize=False)
    for p in parts:
        index.add_partition(p.float())
    q = torch.cat([torch.randn(6, d, dtype=torch.float64) * 2, parts[1][:3]])
    expected = brute_mmd(q, parts, sigma)
    got = index.index(q.float()).double()
    assert got.shape == (9, 3)
    assert (got - expected).abs().max() < 1e-5


def test_standardised_median_bandwidth_matches_brute_force(query_path):
    parts = make_parts(3, sizes=(40, 20))
    index = MMDIndex()  # median heuristic + standardisation frozen at the first partition
    for p in parts:
        index.add_partition(p.float())
    mean, std = parts[0].mean(0), parts[0].std(0, correction=0)
    z = [(p - mean) / std for p in parts]
    dists = torch.pdist(z[0])
    sigma = dists[dists > 1e-3].median().item()
    assert index.bandwidth == pytest.approx(sigma, rel=1e-6)
    q = torch.randn(5, 3, dtype=torch.float64) * 3
    expected = brute_mmd((q - mean) / std, z, sigma)
    assert (index.index(q.float()).double() - expected).abs().max() < 1e-5


def test_median_heuristic_all_pairs_and_scale():
    x = torch.randn(30, 2, dtype=torch.float64)
    assert median_heuristic(x) == pytest.approx(torch.pdist(x).median().item())
    index = MMDIndex(bandwidth_scale=3.0, standardize=False)
    index.add_partition(x.float())
    assert index.bandwidth == pytest.approx(3.0 * torch.pdist(x).median().item(), rel=1e-5)


def test_median_heuristic_ignores_duplicates_and_samples_large_sets():
    x = torch.cat([torch.zeros(90, 1), torch.linspace(1, 2, 10)[:, None]]).double()  # mostly repeats
    d = torch.pdist(x)
    assert median_heuristic(x) == pytest.approx(d[d > 1e-3].median().item())
    big = torch.randn(5000, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    est = median_heuristic(big, generator=torch.Generator().manual_seed(0))
    exact = torch.pdist(big[:1500]).median().item()
    assert est == pytest.approx(exact, rel=0.03)
    assert median_heuristic(torch.zeros(5, 2)) == 1.0  # no informative pair: a finite fallback


def test_constant_feature_does_not_divide_by_zero():
    x = torch.randn(50, 3)
    x[:, 1] = 4.0
    a, b = MMDIndex(), MMDIndex()
    a.add_partition(x)
    b.add_partition(x[:, [0, 2]])
    q = torch.randn(10, 3)
    q[:, 1] = 4.0
    ma = a.index(q)
    assert torch.isfinite(ma).all()
    assert torch.allclose(ma, b.index(q[:, [0, 2]]), atol=1e-6)


def test_properties_range_zero_and_batch_shape():
    index = MMDIndex(bandwidth=1.0, standardize=False)
    index.add_partition(torch.tensor([[1.0, 2.0]]))
    index.add_partition(torch.randn(30, 2))
    m = index.index(torch.tensor([[1.0, 2.0]]))
    assert m[0, 0].item() == pytest.approx(0.0, abs=1e-3)  # one-point dataset, same state
    far = index.index(torch.full((1, 2), 100.0))
    assert far[0, 0].item() == pytest.approx(math.sqrt(2.0), abs=1e-6)  # k(s,x)=0, self term 1
    q = torch.randn(3, 4, 2)
    out = index.index(q)
    assert out.shape == (3, 4, 2)
    assert ((out >= 0) & (out <= math.sqrt(2) + 1e-6)).all()
    assert torch.allclose(out.reshape(12, 2), index.index(q.reshape(12, 2)))


def test_extend_partition_equals_rebuild():
    parts = make_parts(3)
    inc, full = MMDIndex(bandwidth=1.5, standardize=False), MMDIndex(bandwidth=1.5, standardize=False)
    inc.add_partition(parts[0][:10].float())
    inc.add_partition(parts[1].float())
    inc.extend_partition(0, parts[0][10:].float())
    full.add_partition(parts[0].float())
    full.add_partition(parts[1].float())
    assert torch.allclose(inc.self_terms, full.self_terms, atol=1e-10)
    q = torch.randn(7, 3)
    assert torch.allclose(inc.index(q), full.index(q), atol=1e-6)


@pytest.mark.parametrize("block", ["_BLOCK_ELEMS", "SMALL_BLOCK"])
def test_chunked_pass_equals_one_block(monkeypatch, block):
    if block == "_BLOCK_ELEMS":  # the batched path's blocks
        monkeypatch.setattr(small_mmd, "SMALL_BATCH", 0)
    parts = make_parts(4, sizes=(300, 200, 100))
    index = MMDIndex()
    for p in parts:
        index.add_partition(p.float())
    q = torch.randn(20, 4) * 2  # 20 x 600 x 4 entries: within the few-states path's size
    one = index.index(q)
    monkeypatch.setattr(
        mmd_mod if block == "_BLOCK_ELEMS" else small_mmd, block, 97
    )  # many blocks straddling partition borders
    index._cache.clear()
    fresh = MMDIndex()
    for p in parts:
        fresh.add_partition(p.float())
    assert torch.allclose(fresh.index(q), one, atol=1e-6)
    assert torch.allclose(index.index(q), one, atol=1e-6)


def test_nystrom_exact_when_data_fits_in_landmarks():
    parts = make_parts(3)
    index = MMDIndex(bandwidth=1.2, standardize=False, method="nystrom", num_landmarks=1024)
    for p in parts:
        index.add_partition(p.float())
    q = torch.randn(8, 3, dtype=torch.float64)
    assert (index.index(q.float()).double() - brute_mmd(q, parts, 1.2)).abs().max() < 1e-5


def clustered(n_parts=6, n=600, d=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    centres = torch.randn(n_parts, d, generator=g) * 3
    parts = [c + torch.randn(n, d, generator=g) * 0.7 for c in centres]
    queries = torch.cat([c + torch.randn(50, d, generator=g) for c in centres])
    return parts, queries


@pytest.mark.parametrize("method,tol,agree", [("nystrom", 1e-2, 0.98), ("rff", 5e-2, 0.9)])
def test_approximations_track_exact_on_clustered_data(method, tol, agree):
    parts, q = clustered()
    exact, approx = MMDIndex(), MMDIndex(method=method, num_landmarks=256, num_features=4096)
    for p in parts:
        exact.add_partition(p)
        approx.add_partition(p)
    e, a = exact.index(q), approx.index(q)
    assert (e - a).abs().quantile(0.99) < tol
    assert (e.argmin(-1) == a.argmin(-1)).float().mean() >= agree


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"bandwidth": 0.0}, "bandwidth"),
        ({"bandwidth": -1.0}, "bandwidth"),
        ({"bandwidth": float("nan")}, "bandwidth"),
        ({"bandwidth_scale": 0.0}, "bandwidth_scale"),
        ({"method": "kdtree"}, "method"),
        ({"num_landmarks": 0}, "num_landmarks"),
        ({"precision": "float16"}, "precision"),
        ({"precision": torch.float64}, "precision"),
    ],
)
def test_invalid_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MMDIndex(**kwargs)


def test_invalid_partitions_and_queries_raise():
    index = MMDIndex()
    with pytest.raises(ValueError, match="no partition"):
        index.index(torch.zeros(1, 3))
    with pytest.raises(ValueError, match="empty"):
        index.add_partition(torch.zeros(0, 3))
    with pytest.raises(ValueError, match="NaN"):
        index.add_partition(torch.tensor([[0.0, float("nan"), 1.0]]))
    index.add_partition(torch.randn(10, 3))
    with pytest.raises(ValueError, match="width"):
        index.add_partition(torch.randn(10, 4))
    with pytest.raises(ValueError, match="width"):
        index.index(torch.randn(2, 2))
    with pytest.raises(ValueError, match="NaN"):
        index.index(torch.tensor([[float("nan"), 0.0, 0.0]]))
    with pytest.raises(ValueError, match="partition"):
        index.extend_partition(3, torch.randn(2, 3))


def test_state_dict_round_trip_and_prefix():
    parts = make_parts(2)
    index = MMDIndex(method="nystrom", num_landmarks=16)
    for p in parts:
        index.add_partition(p.float())
    clone = MMDIndex.from_state_dict(index.state_dict())
    q = torch.randn(5, 2)
    assert torch.equal(clone.index(q), index.index(q))
    exact = MMDIndex()
    for p in parts:
        exact.add_partition(p.float())
    first = exact.prefix(2)
    assert first.num_partitions == 2 and exact.num_partitions == 3
    assert torch.allclose(first.index(q), exact.index(q)[:, :2])
    with pytest.raises(ValueError, match="k must be"):
        exact.prefix(0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("method", ["exact", "nystrom"])
def test_cuda_matches_cpu(method):
    parts = make_parts(5, sizes=(300, 120, 40))
    cpu = MMDIndex(method=method, bandwidth=1.5)
    gpu = MMDIndex(method=method, bandwidth=1.5, device="cuda")
    for p in parts:
        cpu.add_partition(p.float())
        gpu.add_partition(p.float().cuda())
    q = torch.randn(64, 5) * 2
    a, b = cpu.index(q), gpu.index(q.cuda())
    assert b.device.type == "cuda" and (a - b.cpu()).abs().max() < 1e-5


@pytest.mark.parametrize("method", ["exact", "nystrom", "rff"])
def test_zero_row_queries_return_empty_results(method):
    index = MMDIndex(method=method)
    index.add_partition(torch.randn(20, 3))
    index.add_partition(torch.randn(5, 3))
    assert index.index(torch.zeros(0, 3)).shape == (0, 2)
    assert index.index(torch.zeros(4, 0, 3)).shape == (4, 0, 2)


def test_few_states_agree_with_the_batched_path_and_do_not_depend_on_their_batch():
    parts = make_parts(3, sizes=(200, 40, 3))
    index = MMDIndex()
    for p in parts:
        index.add_partition(p.float())
    q = torch.cat([torch.randn(20, 3, dtype=torch.float64) * 2, parts[2].double()]).float()
    few = index.index(q)  # 23 states: the numpy path
    assert small_states(index, q) is not None
    assert small_states(index, torch.zeros(small_mmd.SMALL_ELEMS // 3 // 243 + 1, 3)) is None
    batched = index.index(torch.cat([q, torch.zeros(small_mmd.SMALL_BATCH, 3)]))[: len(q)]
    assert (few - batched).abs().max() < 1e-5
    for i in range(len(q)):  # each state's answer is computed alone: the same bits in any batch
        assert torch.equal(index.index(q[i : i + 1]), few[i : i + 1])
        assert torch.equal(index.index(q[i]), few[i])
    assert torch.equal(index.mean_kernel(q[:5]), index.mean_kernel(q)[:5])
    with pytest.raises(ValueError, match="NaN"):
        index.index(torch.tensor([[0.0, float("nan"), 1.0]]))
    with pytest.raises(ValueError, match="NaN"):
        index.index(torch.tensor([[0.0, float("inf"), 1.0]]))


@pytest.mark.parametrize("d,sigma", [(4, None), (63, None), (4, 1e-3)])
def test_float64_batched_path_does_not_depend_on_the_batch(d, sigma):
    # the float32 GEMM gave one state 1.2247 alone and 1.1946 in a batch of 80 at sigma = 0.001; precision="float64"
    # answers every batch as the few-states path answers one state, and as close to a float64 brute force
    g = torch.Generator().manual_seed(d)
    d0 = torch.randn(200, d, generator=g)
    parts = [d0, torch.zeros(1, d) + 4.0, torch.randn(30, d, generator=g) + 1.0]
    index = MMDIndex(bandwidth=sigma, precision="float64")
    for p in parts:
        index.add_partition(p)
    q = torch.cat([parts[1] + 0.05 * torch.randn(40, d, generator=g), torch.randn(40, d, generator=g)])
    alone = torch.cat([index.index(q[i : i + 1]) for i in range(len(q))])  # the few-states path, state by state
    assert small_states(index, q[:1]) is not None
    for batch in (q.repeat(2, 1), torch.cat([q, torch.randn(300, d, generator=g)])):  # batched path: > 64 states
        assert small_states(index, batch) is None
        assert (index.index(batch)[: len(q)] - alone).abs().max() < 1e-6
    mean, std, s = index.mean.double(), index.std.double(), float(index.bandwidth)
    z = lambda x: (x.double() - mean) / std / s  # noqa: E731  (the index's own scaling, float64)
    want = brute_mmd(z(q[:10]), [z(p) for p in parts], 1.0).float()
    tol = 1e-3 if sigma else 1e-6  # sigma = 0.001: the float32-stored points' own rounding (the few-states path's too)
    assert (index.index(q.repeat(2, 1))[:10] - want).abs().max() < tol
    default = MMDIndex(bandwidth=sigma)  # the default float32 path is unchanged, and not as close
    for p in parts:
        default.add_partition(p)
    assert "precision" not in default.state_dict()["config"]
    round_trip = MMDIndex.from_state_dict(index.state_dict())
    assert round_trip.precision == "float64" and torch.equal(
        round_trip.index(q.repeat(2, 1)), index.index(q.repeat(2, 1))
    )


@pytest.mark.parametrize("d,b,n", [(4, 1, 100), (63, 3, 300), (9, 64, 1), (40, 1, 1), (1, 7, 50), (12, 2, 2)])
def test_few_states_kernel_sums_the_features_in_order(d, b, n):
    # one numpy reduction over the features, against the feature-by-feature running sum it must equal bit
    # for bit (a one-column store is the case where numpy would otherwise sum pairwise)
    np = pytest.importorskip("numpy")
    rng = np.random.default_rng(d * 1000 + b * 10 + n)
    x, q = np.ascontiguousarray(rng.normal(size=(d, n)) * 3), rng.normal(size=(b, d)) * 3
    running = np.zeros((b, n))
    for j in range(d):
        running += (x[j] - q[:, j : j + 1]) ** 2
    assert np.array_equal(small_kernel(x, q), np.exp(-running))


def test_exact_far_from_the_origin_matches_float64(query_path):
    # unstandardised data at 3000 + N(0, 1): float32 rows of |x|^2 ~ 1e7 would lose every digit
    worst = 0.0
    for t in range(40):
        g = torch.Generator().manual_seed(t)
        off, scale = (
            10 ** (torch.rand(1, generator=g).item() * 8 - 4),
            10 ** (torch.rand(1, generator=g).item() * 8 - 4),
        )
        d, n = int(torch.randint(1, 8, (1,), generator=g)), int(torch.randint(1, 40, (1,), generator=g))
        x = (off + scale * torch.randn(n, d, generator=g, dtype=torch.float64)).float().double()
        q = (off + scale * torch.randn(6, d, generator=g, dtype=torch.float64)).float().double()
        bw = scale * (0.5 + torch.rand(1, generator=g).item())
        index = MMDIndex(bandwidth=bw, standardize=False)
        index.add_partition(x.float())
        worst = max(worst, (index.index(q.float())[:, 0].double() - brute_mmd(q, [x], bw)[:, 0]).abs().max().item())
    assert worst < 1e-5


def test_large_partition_self_term_symmetric_and_estimated(monkeypatch):
    # shrink the thresholds so the symmetric blocked path runs on a small partition
    monkeypatch.setattr(mmd_mod, "_SYMMETRIC_MIN_ROWS", 50)
    monkeypatch.setattr(mmd_mod, "_SYMMETRIC_BLOCK", 16)
    g = torch.Generator().manual_seed(5)
    x = torch.randn(120, 3, generator=g, dtype=torch.float64)
    index = MMDIndex(bandwidth=1.2, standardize=False)
    index.add_partition(x.float())
    k = torch.exp(-torch.cdist(x, x).pow(2) / (2 * 1.2**2))
    assert abs(index.self_terms[0].item() - k.mean().item()) < 1e-6
    assert index.self_term_stderr == [0.0]
    # the estimator: unbiased (the mean of 20 seeds' estimates is close), its stated error is honest
    estimates, errs = [], []
    for seed in range(20):
        est = MMDIndex(bandwidth=1.2, standardize=False, self_term_max_rows=100, self_term_pairs=2000, seed=seed)
        est.add_partition(x.float())
        estimates.append(est.self_terms[0].item())
        errs.append(est.self_term_stderr[0])
    t = torch.tensor(estimates, dtype=torch.float64)
    mean_err = sum(errs) / len(errs)
    assert 0 < mean_err < 0.02
    assert abs(t.mean().item() - k.mean().item()) < 3 * mean_err / 20**0.5 + 1e-4
    assert abs(t.std().item() - mean_err) < 0.5 * mean_err  # the stated standard error matches the spread
    with pytest.raises(ValueError, match="self_term_max_rows"):
        MMDIndex(self_term_max_rows=0)
    with pytest.raises(ValueError, match="self_term_pairs"):
        MMDIndex(self_term_pairs=1)


@pytest.mark.parametrize("copy", ["prefix", "with_method"])
def test_copies_of_an_index_share_no_mutable_state(copy):
    g = torch.Generator().manual_seed(3)
    idx = MMDIndex(bandwidth=1.0, self_term_max_rows=50, self_term_pairs=500, seed=0)
    idx.add_partition(torch.randn(80, 2, generator=g))  # estimated self term: a standard error is recorded
    before = idx.self_term_stderr
    new = idx.prefix(1) if copy == "prefix" else idx.with_method("exact")
    new.add_partition(torch.randn(90, 2, generator=g) + 3.0)  # the copy's own estimate
    assert idx.self_term_stderr == before and len(new.self_term_stderr) == 2 and new.self_term_stderr[1] > 0
    idx.add_partition(torch.randn(10, 2, generator=g))  # small: an exact self term, no standard error
    assert idx.self_term_stderr == [*before, 0.0]  # (a shared dict reported the copy's estimate here)


def test_pickling_to_spawned_workers_leaves_the_few_states_path_intact():
    # torch's multiprocessing pickler moves a pickled tensor's storage into shared memory; a numpy view of a
    # cached tensor then pointed at freed memory (the few-states path read garbage self terms: MultiSync runs
    # differed from run to run)
    import io
    from multiprocessing.reduction import ForkingPickler

    import torch.multiprocessing  # noqa: F401  (registers torch's reductions on ForkingPickler)

    g = torch.Generator().manual_seed(4)
    idx = MMDIndex(bandwidth=0.7)
    idx.add_partition(torch.randn(50, 2, generator=g))
    idx.add_partition(torch.randn(30, 2, generator=g) + 1.0)
    states = torch.randn(3, 2, generator=g)
    assert small_states(idx, states) is not None  # the few-states path answers
    before = idx.index(states).clone()
    ForkingPickler(io.BytesIO()).dump(idx)  # what sending it to a spawned collector worker does
    torch.randn(10_000)  # reuse the freed memory
    assert torch.equal(idx.index(states), before)
