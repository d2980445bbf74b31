"""The paper's car protocol (Figs. 1-3) and the check of its claims, from result rows of ``experiment.py``."""

from __future__ import annotations

from typing import Callable, Sequence

from torchrl_mmdil.algorithms import evaluate

from .experiment import (
    MethodSpec,
    TestProtocol,
    adopt_context,
    aggregate,
    clear_process_envs,
    map_jobs,
    process_env,
    run_method,
)
from .methods import MethodName

__all__ = ["paper_comparison", "claims_table", "claims_markdown"]


_CONTEXT: dict = {}  # what every job needs; inherited by forked workers, so nothing has to be pickled


def _envs() -> tuple:
    """(train, test) envs of this process (built where they are stepped)."""
    return process_env("car/train", _CONTEXT["make_env"]), process_env("car/test", _CONTEXT["make_test_env"])


def _run_job(job: tuple, ctx: dict | None = None) -> list[dict]:
    adopt_context(_CONTEXT, ctx)
    c = _CONTEXT
    seed, method, alpha, depth, n_iter, curve = job
    env, test_env = _envs()
    spec = MethodSpec(
        method, alpha=alpha or 0.0, gamma=c["gamma"], beta_schedule=c["beta_schedule"], index_kwargs=c["index_kwargs"]
    )
    test = TestProtocol(
        test_env,
        episodes=c["test_episodes"],
        max_steps=c["frames_per_iteration"],
        seed=c["test_seed"],
        every=1 if curve else n_iter,
    )
    rows = run_method(
        spec, env, c["oracle"], c["make_learner"](depth), n_iter, c["frames_per_iteration"], test=test, seed=seed
    )
    for r in rows:
        r["max_depth"] = depth
    return rows


def paper_comparison(
    make_env: Callable,
    make_test_env: Callable,
    oracle: Callable,
    make_learner: Callable[[int | None], object],
    *,
    seeds: Sequence[int],
    alphas: Sequence[float],
    iterations: int,
    frames_per_iteration: int,
    gamma: float,
    test_episodes: int,
    max_depth: int | None = None,
    default_alphas: Sequence[float] = (),
    depth_sweep: Sequence[int] = (),
    depth_iterations: int = 5,
    depth_alpha: float = 0.3,
    beta_schedule="zero",
    index_kwargs: dict | None = None,
    test_seed: int = 10_000,
    workers: int = 1,
    backend: str = "fork",
    progress: bool = True,
) -> dict:
    """The paper's car protocol (Figs. 1-3) on any env: MMD-IL (paper variant) for each of ``alphas``, the
    library's default MMD-IL for each of ``default_alphas``, and DAgger, per seed.

    ``make_env`` / ``make_test_env`` build the training and test envs (called once per process). Every
    run seeds its envs, learner and index, so results do not depend on ``workers`` (runs are spread over
    that many processes: ``backend`` as ``experiment.map_jobs``'s — fork, joblib or ray). Returns ``{"iterations": rows, "depth": rows,
    "oracle": (mean, std)}``; rows as :func:`run_method`.
    """
    if int(workers) < 1:  # before the oracle's test episodes
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    _CONTEXT.update(make_env=make_env, make_test_env=make_test_env)
    clear_process_envs()
    oracle_ret = evaluate(
        oracle, _envs()[1], test_episodes, frames_per_iteration, seed=test_seed, seeding="set_seed"
    )  # the committed results' protocol
    runs = [("mmdil_paper", a) for a in alphas] + [("mmdil", a) for a in default_alphas] + [("dagger", None)]
    jobs = [(s, m, a, max_depth, iterations, True) for s in seeds for m, a in runs]
    jobs += [
        (s, m, depth_alpha if MethodName.parse(m).is_mmdil else None, d, depth_iterations, False)
        for s in seeds
        for d in depth_sweep
        for m in ("mmdil_paper", "dagger")
    ]
    _CONTEXT.update(
        oracle=oracle,
        make_learner=make_learner,
        frames_per_iteration=frames_per_iteration,
        test_episodes=test_episodes,
        test_seed=test_seed,
        gamma=gamma,
        beta_schedule=beta_schedule,
        index_kwargs=index_kwargs,
    )
    results = map_jobs(
        _run_job, jobs, workers, progress, backend=backend, context=_CONTEXT
    )  # workers build their own envs
    it_rows = [r for job, rows in zip(jobs, results) if job[5] for r in rows]
    depth_rows = [r for job, rows in zip(jobs, results) if not job[5] for r in rows]
    return {
        "iterations": it_rows,
        "depth": depth_rows,
        "oracle": (oracle_ret.mean().item(), oracle_ret.std(correction=0).item()),
    }


def _at(rows, method, alpha, iteration, value="test_reward_mean", depth="any"):
    sel = [
        r
        for r in rows
        if r["method"] == method
        and (r.get("alpha") == alpha or not MethodName.parse(method).is_mmdil)
        and r["iteration"] == iteration
        and (depth == "any" or r["max_depth"] == depth)
    ]
    agg = aggregate(sel, ["method"], value)
    return (agg[0]["mean"], agg[0]["std"]) if agg else (float("nan"), float("nan"))


def _first_near(rows, method, alpha, oracle_mean, tol):
    """First iteration whose mean test reward (over seeds) is within ``tol`` (relative) of the oracle's."""
    iters = sorted({r["iteration"] for r in rows if r["method"] == method})
    for i in iters:
        m, _ = _at(rows, method, alpha, i)
        if m >= oracle_mean * (1 + tol):  # rewards are negative: within tol of the oracle
            return i, _at(rows, method, alpha, i, "cumulative_labels")[0]
    return None, None


def claims_table(
    results: dict, alphas: Sequence[float], near: float = 0.15, depths: tuple[int, int] = (3, 7)
) -> list[dict]:
    """The paper's four car claims next to our numbers. ``near``: "close to the oracle" means a mean test
    reward within this fraction of the oracle's."""
    rows, depth_rows = results["iterations"], results["depth"]
    om, os_ = results["oracle"]
    last = max(r["iteration"] for r in rows)
    out = []
    ours = "; ".join(
        f"a={a:g}: {_at(rows, 'mmdil_paper', a, 1)[0]:.0f} ± {_at(rows, 'mmdil_paper', a, 1)[1]:.0f} with "
        f"{_at(rows, 'mmdil_paper', a, 1, 'cumulative_labels')[0]:.0f} labels"
        for a in alphas
    )
    ok = all(_at(rows, "mmdil_paper", a, 1)[0] >= om * (1 + near) for a in alphas)
    out.append(
        {
            "claim": "(1) MMD-IL is close to the oracle after iteration 1, with ~200 labels",
            "paper": "reward ≈ oracle's after iteration 1, ~200 labels",
            "ours": f"oracle {om:.0f} ± {os_:.0f}; iteration 1: {ours}",
            "holds": ok,
        }
    )
    i_d, l_d = _first_near(rows, "dagger", None, om, near)
    mm = [(a, *_first_near(rows, "mmdil_paper", a, om, near)) for a in alphas]
    ours = (
        f"DAgger first within {near:.0%} of the oracle at iteration {i_d} ({l_d:.0f} labels)"
        if i_d is not None
        else f"DAgger never within {near:.0%} of the oracle in {last} iterations"
    )
    ours += "; " + "; ".join(
        f"MMD-IL a={a:g}: " + (f"iteration {i} ({l:.0f} labels)" if i is not None else "never") for a, i, l in mm
    )
    out.append(
        {
            "claim": "(2) DAgger needs ~800 labels (8 iterations) to come near",
            "paper": "DAgger near-competitive only after ~8 iterations / 800 labels",
            "ours": ours,
            "holds": i_d is not None and i_d >= 5 and all(i is not None and i <= 2 for _, i, _ in mm),
        }
    )
    dl = _at(rows, "dagger", None, last, "cumulative_labels")[0]
    ml = [_at(rows, "mmdil_paper", a, last, "cumulative_labels")[0] for a in alphas]
    mono = all(x >= y for x, y in zip(ml, ml[1:]))
    out.append(
        {
            "claim": "(3) labels grow linearly for DAgger, much slower for MMD-IL, fewer as alpha grows",
            "paper": "DAgger +100 per iteration; MMD-IL far fewer, decreasing in alpha",
            "ours": f"after {last} iterations: DAgger {dl:.0f}; "
            + "; ".join(f"MMD-IL a={a:g}: {x:.0f}" for a, x in zip(alphas, ml))
            + f" (decreasing in alpha: {mono})",
            "holds": all(x < dl / 2 for x in ml) and mono,
        }
    )
    if depth_rows:
        it = max(r["iteration"] for r in depth_rows)
        da = [a for a in {r.get("alpha") for r in depth_rows if r["method"] == "mmdil_paper"}][0]
        m3 = _at(depth_rows, "mmdil_paper", da, it, depth=depths[0])
        d7 = _at(depth_rows, "dagger", None, it, depth=depths[1])
        out.append(
            {
                "claim": f"(4) MMD-IL with depth-{depths[0]} trees beats DAgger with depth-{depths[1]}",
                "paper": f"after 5 iterations, a=0.3: MMD-IL depth {depths[0]} > DAgger depth {depths[1]}",
                "ours": f"after {it} iterations: MMD-IL depth {depths[0]}: {m3[0]:.0f} ± {m3[1]:.0f}; "
                f"DAgger depth {depths[1]}: {d7[0]:.0f} ± {d7[1]:.0f}",
                "holds": m3[0] > d7[0],
            }
        )
    return out


def claims_markdown(table: list[dict]) -> str:
    lines = ["| claim | paper | ours | holds here? |", "|---|---|---|---|"]
    lines += [f"| {r['claim']} | {r['paper']} | {r['ours']} | {'yes' if r['holds'] else 'no'} |" for r in table]
    return "\n".join(lines) + "\n"
