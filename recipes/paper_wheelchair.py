"""The paper's navigation comparison (Figs. 5-8) with one command: python recipes/paper_wheelchair.py

For each variant (static obstacles; one obstacle and a pedestrian): MMD-IL (alpha = 0, gamma = 0.2) and
DAgger (the oracle labels but never drives; a training run is cut when a collision is imminent) from one
oracle demonstration; after every iteration, 4 assisted test runs in which the oracle takes over where the
policy is about to hit something or leave the track (``test_rule=danger``, the paper's test protocol; or
``test_rule=gamma``: the training rule). ``layout_seed`` fixes the obstacles (one room, as in the paper's
lab); ``layout_seed=null`` draws a new layout for every episode.
Writes to ``out_dir`` (default outputs/paper_wheelchair; the committed results:
``out_dir=benchmarks/results/wheelchair``): iterations.csv, fig5_static_ratio.png,
fig8_pedestrian_ratio.png, fig6_static_paths.png, fig7_pedestrian_paths.png, safety.md, claims.md (the
paper's claims next to the run's numbers).
"""

import time
from pathlib import Path

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parent / "config", "paper_wheelchair")

# isort: split
import hydra
from omegaconf import DictConfig, OmegaConf

from mmdil_envs import ImminentDanger, WheelchairEnv
from mmdil_envs.wheelchair import DT, layout_from_oracle_state
from mmdil_recipes.experiment import aggregate, write_csv, write_versions
from mmdil_recipes.methods import LABELS
from mmdil_recipes.navigation import StateRule, claims_markdown, navigation_comparison
from mmdil_recipes.plots import plot_image_grid, plot_intervention_ratio
from mmdil_recipes.wiring import make_env, make_learner, make_oracle, make_test_env, setup

FIG = {
    "static": ("fig5_static_ratio.png", "fig6_static_paths.png", "Static obstacles (Figs. 5, 6)"),
    "pedestrian": ("fig8_pedestrian_ratio.png", "fig7_pedestrian_paths.png", "Pedestrian (Figs. 7, 8)"),
}


def safety_markdown(rows, methods) -> str:
    lines = [
        "| variant | method | training steps | collisions | track departures | runs cut (collision imminent) | "
        "oracle labels per run | final intervention ratio | final test runs reaching the goal | "
        "assisted test runs with a collision |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v in sorted({r["variant"] for r in rows}, reverse=True):
        for m in methods:
            sel = [r for r in rows if r["variant"] == v and r["method"] == m and r["iteration"] > 0]
            if not sel:
                continue
            last = max(r["iteration"] for r in sel)
            fin = [r for r in sel if r["iteration"] == last]
            lines.append(
                f"| {v} | {LABELS[m]} | {sum(r['steps'] for r in sel)} | "
                f"{sum(r['train_collision'] for r in sel)} | {sum(r['train_out_of_track'] for r in sel)} | "
                f"{sum(r['train_cut'] for r in sel)} | {sum(r['cumulative_labels'] for r in fin) / len(fin):.0f} | "
                f"{sum(r['intervention_ratio_mean'] for r in fin) / len(fin):.3f} | "
                f"{sum(r['test_success'] for r in fin)}/{sum(r['test_runs'] for r in fin)} | "
                f"{sum(r['test_collision'] for r in sel)}/{sum(r['test_runs'] for r in sel)} |"
            )
    return "\n".join(lines) + "\n"


@hydra.main(version_base="1.3", config_path="config", config_name="paper_wheelchair")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    start = time.perf_counter()
    setup(cfg)
    out = Path(cfg.out_dir)
    variants = list(cfg.variants)
    if cfg.test_rule not in ("danger", "gamma"):
        raise ValueError(f"test_rule must be 'danger' or 'gamma', got {cfg.test_rule!r}")
    layout = {} if cfg.layout_seed is None else {"layout_seed": int(cfg.layout_seed)}
    envs = {}
    for v in variants:
        envs[v] = OmegaConf.create(OmegaConf.to_container(cfg[v], resolve=True))  # a copy, not in struct mode
        envs[v].train_kwargs.update(layout)
        envs[v].test_kwargs.update(layout)
    danger = StateRule(
        ImminentDanger(cfg.danger.horizon_s, cfg.danger.margin),
        envs[variants[0]].oracle_key,
        hold_steps=int(round(cfg.danger.hold_s / DT)),
    )
    results = navigation_comparison(
        {v: (lambda method, c=envs[v]: make_env(c, method)) for v in variants},
        {v: (lambda c=envs[v]: make_test_env(c, 1)) for v in variants},
        {v: make_oracle(envs[v]) for v in variants},
        lambda: make_learner(cfg.learner),
        variants=variants,
        iterations=cfg.iterations,
        frames_per_iteration=envs[variants[0]].frames_per_iteration,
        demo_frames=cfg.demo_frames,
        gamma=envs[variants[0]].gamma,
        alpha=envs[variants[0]].alpha,
        test_runs=cfg.test_runs,
        max_steps=envs[variants[0]].max_steps,
        seeds=range(int(cfg.seed), int(cfg.seed) + int(cfg.seeds)),
        index_kwargs=OmegaConf.to_container(cfg.index, resolve=True),
        workers=cfg.workers,
        backend=cfg.parallel,
        test_mistake={v: danger for v in variants} if cfg.test_rule == "danger" else None,
        methods=list(cfg.methods),
    )
    rows = results["rows"]
    write_csv(rows, out / "iterations.csv")
    write_versions(out)
    for v in variants:
        ratio_png, paths_png, title = FIG[v]
        plot_intervention_ratio([r for r in rows if r["variant"] == v], out / ratio_png, title=title)
        env = WheelchairEnv(v, render_mode="rgb_array", **layout)
        images, titles = [], []
        keep = set(cfg.trajectory_iterations)
        for m in cfg.methods:
            for p in results["paths"]:
                if (p["variant"], p["method"], p["train_seed"]) == (v, m, int(cfg.seed)) and p["iteration"] in keep:
                    env.reset(seed=p["seed"], options=layout_from_oracle_state(p["states"][0]))
                    ped = p["states"][:, 5:7] if p["states"][0, 9] > 0.5 else None
                    images.append(env.render(path=p["path"], interventions=p["intervened"], pedestrian_path=ped))
                    n = int(p["intervened"].sum())
                    titles.append(
                        f"{LABELS[m]}, policy after iteration {p['iteration']}: "
                        f"{n}/{len(p['intervened'])} steps corrected (red)"
                    )
        env.close()
        plot_image_grid(
            images,
            titles,
            out / paths_png,
            ncols=len(cfg.methods) if len(images) > 1 else 1,
            title=f"{title}: first assisted test run per iteration",
        )
    table = safety_markdown(rows, list(cfg.methods))
    wall = time.perf_counter() - start
    ratios = aggregate(rows, ["variant", "method", "iteration"], "intervention_ratio_mean")
    lines = [f"{a['variant']:>10} {a['method']:>11} it {a['iteration']:>2}: ratio {a['mean']:.3f}" for a in ratios]
    (out / "safety.md").write_text(f"wall time {wall:.0f} s\n\n" + table)
    (out / "claims.md").write_text(claims_markdown(rows))
    print("\n".join(lines))
    print(table)
    print(f"wrote {out}/ in {wall:.0f} s")


if __name__ == "__main__":
    main()
