"""The paper's navigation protocol (Figs. 5-8): assisted test runs and the MMD-IL vs DAgger comparison.

In a test run the learned policy drives and the oracle corrects it where it is about to make a mistake,
so the cost of a policy is the oracle intervention ratio |S*| / T. The paper's test-time mistake is "going
to hit an obstacle or leave the track" (pass ``test_mistake``, e.g. ``StateRule(imminent_danger)``);
without one the training rule ||a* - a||_1 > gamma is used. Nothing here imports pybullet: envs come from
factories, poses from a key of the batch.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictSequential

from torchrl_mmdil.intervention import OracleIntervention
from torchrl_mmdil.keys import EXPERT, INTERVENED
from torchrl_mmdil.modules import as_module
from torchrl_mmdil.oracle import oracle_demonstrations

from .experiment import (
    MethodSpec,
    adopt_context,
    aggregate,
    clear_process_envs,
    iteration_done,
    make_algorithm,
    map_jobs,
    process_env,
)
from .methods import LABELS

__all__ = ["assisted_runs", "assisted_metrics", "navigation_comparison", "StateRule"]


class StateRule:
    """Turn a predicate ``(state [N, s], action [N, a]) -> bool [N]`` on a key of the batch (the privileged
    ``oracle_state`` by default) into ``OracleIntervention``'s ``mistake`` callable. Picklable.

    ``hold_steps > 0``: once the predicate fires, the oracle keeps control for that many more steps (a
    teleoperator who takes over drives past the obstacle before handing back; without it a policy that
    keeps steering into an obstacle is nudged away one step at a time and never gets past). The hold is
    kept per row of the batch; call ``reset()`` at the start of an episode.
    """

    def __init__(self, predicate: Callable, state_key: NestedKey = "oracle_state", hold_steps: int = 0) -> None:
        if not callable(predicate):
            raise ValueError(f"predicate must be callable, got {predicate!r}")
        if isinstance(hold_steps, bool) or not isinstance(hold_steps, int) or hold_steps < 0:
            raise ValueError(f"hold_steps must be an int >= 0, got {hold_steps!r}")
        self.predicate, self.state_key, self.hold_steps = predicate, state_key, hold_steps
        self.__name__ = getattr(predicate, "__name__", type(predicate).__name__)
        self._left = None

    def reset(self) -> None:
        self._left = None

    def __call__(self, tensordict, oracle_action, learner_action):
        state = tensordict.get(self.state_key)
        fire = torch.as_tensor(self.predicate(state, learner_action), device=learner_action.device).bool()
        if self.hold_steps == 0:
            return fire
        if self._left is None or self._left.shape != fire.shape:
            self._left = torch.zeros(fire.shape, dtype=torch.long, device=fire.device)
        active = fire | (self._left > 0)
        self._left = torch.where(fire, torch.full_like(self._left, self.hold_steps), (self._left - 1).clamp_min(0))
        return active


@torch.no_grad()
def assisted_runs(
    policy,
    env,
    oracle,
    gamma: float,
    episodes: int,
    max_steps: int,
    seed: int,
    pose_key: NestedKey = "oracle_state",
    info_keys: Sequence[str] = ("success",),
    mistake: Callable | None = None,
) -> list[dict]:
    """Run ``policy`` with the oracle correcting mistakes for ``episodes`` episodes (seeds ``seed + e``):
    ``mistake`` as in ``OracleIntervention`` (e.g. a ``StateRule``), or ||a* - a||_1 > gamma when None.

    Returns per episode: steps, interventions, ratio, the xy path (first two entries of ``pose_key``), the
    intervention mask, the ``pose_key`` rows themselves (``states``: what a figure needs to redraw the
    layout), the routed expert per step, and the last value of each of ``info_keys`` (when the env writes them).
    """
    chain = TensorDictSequential(as_module(policy), OracleIntervention(oracle, alpha=0.0, gamma=gamma, mistake=mistake))
    out = []
    for e in range(int(episodes)):
        if hasattr(mistake, "reset"):
            mistake.reset()
        env.set_seed(int(seed) + e)
        td = env.rollout(int(max_steps), chain, break_when_any_done=True)
        iv = td.get(INTERVENED).reshape(-1)
        row = {
            "steps": iv.numel(),
            "interventions": int(iv.sum()),
            "ratio": iv.float().mean().item(),
            "path": td.get(pose_key)[..., :2].reshape(-1, 2).numpy(),
            "intervened": iv.numpy(),
            "seed": int(seed) + e,
            "states": td.get(pose_key).reshape(iv.numel(), -1).numpy(),
            "expert": td.get(EXPERT).reshape(-1).numpy(),
        }
        for k in info_keys:
            if ("next", k) in td.keys(include_nested=True):
                row[k] = bool(td.get(("next", k)).reshape(-1)[-1])
        out.append(row)
    return out


def danger_rule(danger, oracle_key) -> "StateRule":
    """The navigation tasks' test-time mistake: a collision imminent within ``danger.horizon_s`` at ``danger.margin``,
    the oracle then holding control for ``danger.hold_s`` (``recipes/config``'s ``danger`` group)."""
    from mmdil_envs import ImminentDanger
    from mmdil_envs.wheelchair import DT

    return StateRule(
        ImminentDanger(danger.horizon_s, danger.margin), oracle_key, hold_steps=int(round(danger.hold_s / DT))
    )


def assisted_metrics(
    policy, env, oracle, gamma: float, episodes: int, max_steps: int, seed: int, mistake: Callable | None = None
) -> tuple[dict, list[dict]]:
    """Summary of :func:`assisted_runs` (intervention ratio mean/std, successes, collisions, take-overs
    and those under expert 0) and the runs themselves."""
    runs = assisted_runs(
        policy,
        env,
        oracle,
        gamma,
        episodes,
        max_steps,
        seed,
        info_keys=("success", "collision", "out_of_track"),
        mistake=mistake,
    )
    ratios = torch.tensor([x["ratio"] for x in runs], dtype=torch.float64)
    return {
        "intervention_ratio_mean": ratios.mean().item(),
        "intervention_ratio_std": ratios.std(correction=0).item(),
        "test_success": sum(x.get("success", False) for x in runs),
        "test_runs": len(runs),
        "test_collision": sum(x.get("collision", False) for x in runs),
        # which expert was routed where the oracle had to take over (0: the demonstration's)
        "test_takeovers": sum(x["interventions"] for x in runs),
        "test_takeovers_expert0": sum(int((x["expert"][x["intervened"]] == 0).sum()) for x in runs),
        "test_out_of_track": sum(x.get("out_of_track", False) for x in runs),
    }, runs


def training_safety(rollout) -> dict:
    """Collisions, track departures and operator cuts in a training batch (0 where the env has no such flag)."""
    return {
        f"train_{k}": int(rollout.get(("next", k)).sum())
        if rollout is not None and ("next", k) in rollout.keys(True)
        else 0
        for k in ("collision", "out_of_track", "cut")
    }


_CTX: dict = {}  # what every job needs; inherited by forked workers, so nothing has to be pickled


def _run(job: tuple, ctx: dict | None = None) -> dict:
    adopt_context(_CTX, ctx)
    variant, method, seed = job
    c = _CTX
    env = process_env(f"{variant}/train/{method}", lambda: c["make_env"][variant](method))
    test_env = process_env(f"{variant}/test", c["make_test_env"][variant])
    oracle, learner = c["oracle"][variant], c["make_learner"]()
    demo = oracle_demonstrations(env, oracle, c["demo_frames"], seed)
    spec = MethodSpec(method, alpha=c["alpha"], gamma=c["gamma"], index_kwargs=c["index_kwargs"])
    algo = make_algorithm(spec, env, oracle, learner, c["frames"], seed=seed)
    records = algo.train(c["iterations"], demonstrations=demo, on_iteration=iteration_done)
    rows, paths = [], []
    for r in records:
        metrics, runs = assisted_metrics(
            r.policy,
            test_env,
            oracle,
            c["gamma"],
            c["test_runs"],
            c["max_steps"],
            c["test_seed"],
            mistake=c["test_mistake"].get(variant),
        )
        rows.append(
            {"variant": variant, "method": method, "seed": seed, **r.as_dict(), **metrics, **training_safety(r.rollout)}
        )
        paths.append(
            {
                "variant": variant,
                "method": method,
                "iteration": r.iteration,
                "seed": runs[0]["seed"],
                "train_seed": seed,
                "path": runs[0]["path"],
                "intervened": runs[0]["intervened"],
                "states": runs[0]["states"],
            }
        )
    return {"rows": rows, "paths": paths}


def navigation_comparison(
    make_env: dict,
    make_test_env: dict,
    oracle: dict,
    make_learner: Callable,
    *,
    variants: Sequence[str],
    iterations: int,
    frames_per_iteration: int,
    demo_frames: int,
    gamma: float,
    alpha: float = 0.0,
    test_runs: int = 4,
    max_steps: int = 300,
    seeds: Sequence[int] = (0,),
    test_seed: int = 10_000,
    index_kwargs: dict | None = None,
    test_mistake: dict | None = None,
    methods: Sequence[str] = ("mmdil_paper", "mmdil", "dagger"),
    workers: int = 1,
    backend: str = "fork",
    progress: bool = True,
) -> dict:
    """Each of ``methods`` (``methods.METHODS``) per variant and seed; per iteration the assisted test runs.

    ``make_env``: per variant name, ``factory(method) -> env`` (DAgger's training env may cut runs heading
    into a collision); ``make_test_env``: per variant, ``factory() -> env``; ``oracle``: per variant, the
    oracle (a TensorDictModule reading the privileged state); ``test_mistake``: per variant, the test-time
    mistake rule of ``assisted_runs`` (missing: the gamma rule). Returns ``{"rows": [...], "paths": [...]}``.
    """
    _CTX.update(
        make_env=make_env,
        make_test_env=make_test_env,
        oracle=oracle,
        make_learner=make_learner,
        iterations=iterations,
        frames=frames_per_iteration,
        demo_frames=demo_frames,
        gamma=gamma,
        alpha=alpha,
        test_runs=test_runs,
        max_steps=max_steps,
        test_seed=test_seed,
        index_kwargs=index_kwargs,
        test_mistake=dict(test_mistake or {}),
    )
    clear_process_envs()
    jobs = [(v, m, s) for v in variants for s in seeds for m in methods]
    results = map_jobs(_run, jobs, workers, progress, backend=backend, context=_CTX)
    return {"rows": [r for res in results for r in res["rows"]], "paths": [p for res in results for p in res["paths"]]}


def _curve(rows, variant, method) -> dict[int, float]:
    """Iteration -> the intervention ratio's mean over the seeds."""
    sel = [r for r in rows if (r["variant"], r["method"]) == (variant, method)]
    return {
        a["iteration"]: a["mean"]
        for a in sorted(aggregate(sel, ["iteration"], "intervention_ratio_mean"), key=lambda a: a["iteration"])
    }


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("" if count == 1 else "s")


def claims_markdown(rows) -> str:
    """The paper's navigation claims next to this run's numbers, with the rule that decides each verdict
    (from ``iterations.csv`` alone; ``python benchmarks/wheelchair_claims.py <dir>`` rewrites it from a finished run)."""

    def train(v, m, key):
        return sum(r[key] for r in rows if (r["variant"], r["method"]) == (v, m) and r["iteration"] > 0)

    def labels(v, m):
        sel = [r for r in rows if (r["variant"], r["method"]) == (v, m)]
        last = max(r["iteration"] for r in sel)
        return aggregate([r for r in sel if r["iteration"] == last], [], "cumulative_labels")[0]["mean"]

    variants = [v for v in ("static", "pedestrian") if any(r["variant"] == v for r in rows)]
    mmdil = [m for m in ("mmdil_paper", "mmdil") if any(r["method"] == m for r in rows)]
    has_dagger = any(r["method"] == "dagger" for r in rows)
    out = ["| claim (paper) | ours | holds here? (rule) |", "|---|---|---|"]
    # 1. safe training
    parts, safe = [], {}
    for m in mmdil:
        c, d, k = (
            sum(train(v, m, key) for v in variants) for key in ("train_collision", "train_out_of_track", "train_cut")
        )
        safe[m] = c + d == 0
        parts.append(f"{LABELS[m]}: {_n(c, 'collision')}, {_n(d, 'departure')}, {_n(k, 'run')} cut")
    if has_dagger:
        parts.append(
            "DAgger: "
            + ", ".join(
                f"{_n(train(v, 'dagger', 'train_collision'), 'collision')} and "
                f"{_n(train(v, 'dagger', 'train_cut'), 'run')} cut ({v})"
                for v in variants
            )
        )
    verdict = ", ".join(f"{LABELS[m]}: {'yes' if safe[m] else 'no'}" for m in mmdil)
    out.append(
        f"| MMD-IL's training is safe: the oracle takes over before a mistake; DAgger's runs must be stopped | "
        f"{'; '.join(parts)} | {verdict} (rule: yes = no collision and no departure in training) |"
    )
    if has_dagger:
        # 2. fewer labels
        few = {m: all(labels(v, m) < labels(v, "dagger") for v in variants) for m in mmdil}
        nums = "; ".join(f"{LABELS[m]} " + " / ".join(f"{labels(v, m):.0f}" for v in variants) for m in mmdil)
        dnums = " / ".join(f"{labels(v, 'dagger'):.0f}" for v in variants)
        out.append(
            f"| MMD-IL needs far fewer oracle labels | labels per run ({' / '.join(variants)}): {nums}; DAgger "
            f"{dnums} | "
            f"{', '.join(f'{LABELS[m]}: ' + ('yes' if few[m] else 'no') for m in mmdil)} (rule: yes = fewer than DAgger's in every variant) |"
        )
    for v, it_paper, claim in (
        ("static", 3, "static: MMD-IL drives without help after iteration 3, DAgger only after iteration 7 (Fig. 5)"),
        (
            "pedestrian",
            None,
            "pedestrian: MMD-IL learns with fewer labels than DAgger and passes the pedestrian smoothly (Figs. 7, 8)",
        ),
    ):
        if v not in variants or not has_dagger:
            continue
        dag = _curve(rows, v, "dagger")
        parts, verdicts = [], []
        for m in mmdil:
            cur = _curve(rows, v, m)
            zero = next((i for i, x in cur.items() if i > 0 and x == 0.0), None)
            fin, dfin = cur[max(cur)], dag[max(dag)]
            parts.append(
                f"{LABELS[m]}: {cur[0]:.2f} -> {cur.get(3, float('nan')):.3f} at iteration 3 -> {fin:.3f} at "
                f"{max(cur)}" + (f", 0 from iteration {zero}" if zero is not None else ", never 0")
            )
            if v == "static":
                ok = zero is not None and zero <= it_paper
                verdicts.append(f"{LABELS[m]}: " + ("yes" if ok else "partly" if fin < dfin else "no"))
            else:
                ok = labels(v, m) < labels(v, "dagger") and fin <= dfin
                verdicts.append(
                    f"{LABELS[m]}: " + ("yes" if ok else "partly" if labels(v, m) < labels(v, "dagger") else "no")
                )
        dzero = next((i for i, x in dag.items() if i > 0 and x == 0.0), None)
        parts.append(
            f"DAgger: {dag.get(3, float('nan')):.3f} at iteration 3 -> {dag[max(dag)]:.3f} at {max(dag)}"
            + (f", 0 from iteration {dzero}" if dzero is not None else ", never 0")
        )
        rule = (
            "rule: yes = ratio 0 (no help) by iteration 3; partly = never 0 by iteration 3, but ends below DAgger"
            if v == "static"
            else "rule: yes = fewer labels and a final ratio no higher than DAgger's; partly = fewer labels only; "
            "the smoothness is in fig7_pedestrian_paths.png, by eye"
        )
        out.append(f"| {claim} | {'; '.join(parts)} | {', '.join(verdicts)} ({rule}) |")
    out.append(
        '| DAgger\'s final static policy "wiggles" | not a number: compare the paths in fig6_static_paths.png | '
        "by eye (the README says what we see) |"
    )
    return "\n".join(out) + "\n"
