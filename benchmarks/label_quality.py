"""Why on-policy labels teach less than the expert's own: the labels BC and DAgger collect, compared.

    python benchmarks/label_quality.py                        # the five Meta-World tasks, seed 0
    python benchmarks/label_quality.py --tasks mw_push --seeds 0 1
    python benchmarks/label_quality.py --seeds 0 1 2 --train-horizon 75   # training episodes cut at 75 steps
    python benchmarks/label_quality.py --seeds 0 1 2 --intervention-weight balanced   # D_0 half of each batch

For every task it runs BC (the scripted expert drives; its own states) and DAgger (beta = 0: the learner
drives, the expert labels every state it visits) for the task's 10 iterations with the default MLP, and then
asks of each data set (1,650 pairs each on Meta-World):
  - goals: how many distinct goal positions the pairs come from (Meta-World's observation ends with the goal's
    x, y, z): a learner that fails runs the whole 150-step horizon, the expert ends an episode at success in
    40-100 steps, so the same number of labels holds fewer tasks;
  - saturated: the share of action components the expert answers at the bound (|a| >= 0.999): far from its
    own states a scripted expert's gains push every answer to the clip (bang-bang targets);
  - R2 held out (64 x 64 / 256 x 256): 5-fold cross-validated R^2 of the default MLP and of a 4x wider one
    on the pairs: how much of the answers is a function of the state the learner can learn (low: answers
    inconsistent between near states or more than the net can hold; the wider net separates capacity);
  - neighbour gap: the mean L1 distance between a pair's answer and that of its nearest other state
    (standardised states), over the mean L1 distance between two random answers: 0 for answers that vary
    smoothly with the state, 1 for answers unrelated to it;
  - success of the policy the run ends with (10 test episodes, the benchmark's seeds);
  - where the labels are, on the expert's own path: the expert drives ``--path-episodes`` fresh episodes (seeds
    20000, 20001, ...: neither set's training nor test seeds) and each of its states is put in the first or the
    second half of its episode (by step / episode length). Per half: "NN distance", the mean distance from an
    expert state to the nearest state of the data set (the components the path moves in, standardised by the
    path's states), and "policy error", the mean |pi(s) - a*(s)| (L1 over the action's components) of the policy
    the run ends with on the expert's states: how far the labels are from the states that finish the task, and
    how wrong the learner is there.
``--train-horizon H`` cuts the training episodes (BC's and DAgger's alike) at H steps instead of the env's 150: a
learner that fails then spends its labels on more episodes, so more goals; the test episodes keep the 150-step
horizon. ``--intervention-weight`` trains both runs' MLPs with that ``intervention_weight`` (``"balanced"``: half of
each minibatch from D_0, the expert's first 150 steps, on average; a number w: a later label w times as likely as a
D_0 pair). Prints one markdown table; ``--out`` writes it to a file too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from torchrl_mmdil import BC, DAgger, MLPLearner, evaluate
from torchrl_mmdil.modules import as_module

HERE = Path(__file__).resolve().parent
TASKS = ("mw_reach", "mw_push", "mw_drawer_close", "mw_button_press", "mw_window_open")


def _r2_cv(x: torch.Tensor, y: torch.Tensor, learner: MLPLearner, folds: int = 5, seed: int = 0) -> float:
    perm = torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(seed))
    sse = sst = 0.0
    for f in range(folds):
        test = perm[f::folds]
        train = perm[torch.isin(perm, test, invert=True)]
        pred = learner.fit(x[train], y[train]).module(x[test])
        sse += (pred - y[test]).pow(2).sum().item()
        sst += (y[test] - y[train].mean(0)).pow(2).sum().item()
    return 1 - sse / sst


def _neighbour_gap(x: torch.Tensor, y: torch.Tensor) -> float:
    z = (x - x.mean(0)) / x.std(0).clamp_min(1e-8)
    d = torch.cdist(z, z)
    d.fill_diagonal_(float("inf"))
    nn_gap = (y - y[d.argmin(1)]).abs().sum(-1).mean()
    g = torch.Generator().manual_seed(0)
    random_gap = (y - y[torch.randint(y.shape[0], (y.shape[0],), generator=g)]).abs().sum(-1).mean()
    return (nn_gap / random_gap).item()


def expert_path(oracle, env, episodes: int, max_steps: int, seed: int = 20_000) -> dict[str, torch.Tensor]:
    """The expert's own states on ``episodes`` fresh episodes, with the half of its episode each one is in."""
    policy = as_module(oracle)
    obs, act, late = [], [], []
    for j in range(episodes):
        td = env.rollout(
            max_steps, policy, break_when_any_done=True, auto_reset=False, tensordict=env.reset(seed=seed + j)
        )
        x = td["observation"].double()
        obs.append(x)
        act.append(td["action"].float())  # the expert's answers on its own states
        n = x.shape[0]
        late.append(torch.arange(n) >= n / 2)
    return {"observation": torch.cat(obs), "action": torch.cat(act), "late": torch.cat(late)}


def on_path(path: dict[str, torch.Tensor], data, policy) -> dict[str, float]:
    """NN distance from the expert's path to the data and the policy's error there, per half of an episode."""
    xp, xd = path["observation"], data["observation"].double()
    mu, sd = xp.mean(0), xp.std(0)
    keep = sd > 1e-6  # the components the expert's path moves in (a constant one tells no state of it apart)
    d = torch.cdist((xp - mu)[:, keep] / sd[keep], (xd - mu)[:, keep] / sd[keep]).min(1).values
    pred = policy(TensorDict({"observation": xp}, batch_size=[xp.shape[0]]))["action"].float()
    err = (pred - path["action"]).abs().sum(-1)
    out = {}
    for half, m in (("early", ~path["late"]), ("late", path["late"])):
        out[f"nn_{half}"] = d[m].mean().item()
        out[f"err_{half}"] = err[m].mean().item()
    return out


def describe(data, obs_key: str = "observation", act_key: str = "action") -> dict:
    x, y = data[obs_key].double().float(), data[act_key].float()
    goals = torch.unique(torch.round(x[:, -3:] * 1e4), dim=0).shape[0]
    return {
        "pairs": x.shape[0],
        "goals": goals,
        "saturated": (y.abs() >= 0.999).float().mean().item(),
        "r2_64": _r2_cv(x, y, MLPLearner()),
        "r2_256": _r2_cv(x, y, MLPLearner(num_cells=(256, 256))),
        "neighbour_gap": _neighbour_gap(x, y),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tasks", nargs="+", default=list(TASKS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--out", default=None)
    p.add_argument("--train-horizon", type=int, default=None, help="training episodes cut at this many steps")
    p.add_argument(
        "--intervention-weight",
        default=None,
        help="the MLP's intervention_weight: balanced (D_0, the demonstration, as likely as all later labels) or w "
        "(a later label w times as likely as a D_0 pair)",
    )
    p.add_argument(
        "--path-episodes", type=int, default=10, help="the expert's fresh episodes the labels are set against"
    )
    args = p.parse_args()
    weight = args.intervention_weight
    if weight is not None and weight != "balanced":
        try:
            weight = float(weight)
        except ValueError:
            p.error(f'--intervention-weight must be "balanced" or a number, got {weight!r}')
    try:
        MLPLearner(intervention_weight=weight)  # a bad weight is refused here, before any run
    except ValueError as e:
        p.error(f"--intervention-weight: {e}")
    if args.path_episodes < 1:
        p.error(f"--path-episodes must be an int >= 1, got {args.path_episodes}")
    if args.train_horizon is not None and args.train_horizon < 1:
        p.error(f"--train-horizon must be an int >= 1, got {args.train_horizon}")
    torch.set_num_threads(1)
    import sys

    sys.path.insert(0, str(HERE.parent / "recipes"))
    from mmdil_recipes.wiring import make_env, make_oracle, make_test_env

    with hydra.initialize_config_dir(str(HERE.parent / "recipes" / "config"), version_base=None):
        cfg = hydra.compose("label_efficiency_metaworld")
    rows = []
    for name in args.tasks:
        c = cfg.tasks[name].copy()
        if args.train_horizon is not None:
            c.train_kwargs = {**OmegaConf.to_container(c.train_kwargs, resolve=True), "horizon": args.train_horizon}
        oracle = make_oracle(c)
        test_env = make_test_env(c, int(c.test_episodes))
        path = expert_path(oracle, make_test_env(c, 1), args.path_episodes, int(c.max_steps))
        for seed in args.seeds:
            for method, loop in (("BC (expert's states)", BC), ("DAgger (learner's states)", DAgger)):
                algo = loop(
                    make_env(c, "dagger" if loop is DAgger else "bc"),
                    oracle,
                    MLPLearner(intervention_weight=weight),
                    int(c.frames_per_iteration),
                    seed=seed,
                    progress=False,
                )
                records = algo.train(int(c.iterations))
                out = evaluate(
                    records[-1].policy, test_env, int(c.test_episodes), int(c.max_steps), seed=10_000, details=True
                )
                data = algo.buffer.all()
                row = {"task": name, "seed": seed, "labels": method, **describe(data)}
                row["success"] = out["success"].float().mean().item()
                row.update(on_path(path, data, records[-1].policy))
                rows.append(row)
                print(row, flush=True)
    horizon = args.train_horizon or "the env's 150"
    lines = [
        f"Config: {OmegaConf.to_container(cfg.learners.mlp)} (the default MLP), intervention_weight={weight!r}, "
        f"seeds {args.seeds}; training "
        f"episodes cut at {horizon} steps, test episodes at 150; the expert's path: {args.path_episodes} episodes "
        "from seed 20000.",
        "",
        "| task | seed | labels | pairs | goals | saturated | R2 held out (64x64) | R2 held out (256x256) | "
        "neighbour gap | success | NN distance early / late | policy error early / late |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['task']} | {r['seed']} | {r['labels']} | {r['pairs']} | {r['goals']} | {r['saturated']:.2f} | "
            f"{r['r2_64']:.2f} | {r['r2_256']:.2f} | {r['neighbour_gap']:.2f} | {r['success']:.2f} | "
            f"{r['nn_early']:.2f} / {r['nn_late']:.2f} | {r['err_early']:.2f} / {r['err_late']:.2f} |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)


if __name__ == "__main__":
    main()
