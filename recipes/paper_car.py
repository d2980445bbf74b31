"""The paper's car-brake comparison (Figs. 1, 2, 3) with one command: python recipes/paper_car.py

Writes to ``out_dir`` (default outputs/paper_car; the committed results: ``out_dir=benchmarks/results/car``):
iterations.csv, depth.csv, fig1_reward.png,
fig2_labels.png, fig3_depth.png and claims.md (the paper's claims next to ours). Overrides as usual:
``seeds=2 iterations=3 depth_sweep=[3,7]``.
"""

import time
from pathlib import Path

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parent / "config", "paper_car")

# isort: split
import hydra
from omegaconf import DictConfig, OmegaConf

from mmdil_recipes.experiment import write_csv, write_versions
from mmdil_recipes.paper import claims_markdown, claims_table, paper_comparison
from mmdil_recipes.plots import plot_depth_sweep, plot_labels_per_iteration, plot_reward_per_iteration
from mmdil_recipes.wiring import make_env, make_learner, make_oracle, make_test_env, setup


@hydra.main(version_base="1.3", config_path="config", config_name="paper_car")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    start = time.perf_counter()
    setup(cfg)
    out = Path(cfg.out_dir)
    results = paper_comparison(
        lambda: make_env(cfg.env),
        lambda: make_test_env(cfg.env, cfg.test_episodes),
        make_oracle(cfg.env),
        lambda depth: make_learner(cfg.learner, max_depth=depth),
        seeds=range(int(cfg.seed), int(cfg.seed) + int(cfg.seeds)),
        alphas=list(cfg.alphas),
        iterations=cfg.iterations,
        frames_per_iteration=cfg.env.frames_per_iteration,
        gamma=cfg.env.gamma,
        test_episodes=cfg.test_episodes,
        max_depth=cfg.max_depth,
        default_alphas=list(cfg.default_alphas),
        depth_sweep=list(cfg.depth_sweep),
        depth_iterations=cfg.depth_iterations,
        depth_alpha=cfg.depth_alpha,
        beta_schedule=cfg.beta_schedule,
        index_kwargs=OmegaConf.to_container(cfg.index, resolve=True),
        workers=cfg.workers,
        backend=cfg.parallel,
    )
    write_csv(results["iterations"], out / "iterations.csv")
    write_versions(out)
    write_csv(
        [{"policy": "oracle", "test_reward_mean": results["oracle"][0], "test_reward_std": results["oracle"][1]}],
        out / "oracle.csv",
    )
    plot_reward_per_iteration(results["iterations"], out / "fig1_reward.png", oracle=results["oracle"])
    plot_labels_per_iteration(results["iterations"], out / "fig2_labels.png")
    if results["depth"]:
        write_csv(results["depth"], out / "depth.csv")
        plot_depth_sweep(results["depth"], out / "fig3_depth.png", oracle=results["oracle"])
    table = claims_markdown(claims_table(results, list(cfg.alphas)))
    wall = time.perf_counter() - start
    (out / "claims.md").write_text(
        f"{cfg.seeds} seeds, {cfg.test_episodes} test episodes, wall time {wall:.0f} s\n\n" + table
    )
    print(table)
    print(
        f"wrote {out}/ (iterations.csv, depth.csv, oracle.csv, fig1_reward.png, fig2_labels.png, "
        f"fig3_depth.png, claims.md) in {wall:.0f} s"
    )


if __name__ == "__main__":
    main()
