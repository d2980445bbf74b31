"""MMD-IL on one env: python recipes/mmdil.py env=car_pedal alpha=0.3 (Hydra overrides on the command line)."""

from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from mmdil_harness.wiring import make_env, make_learner, make_logger, make_oracle, make_test_env, print_table, setup
from mmdil_harness.experiment import run_method, write_csv


@hydra.main(version_base="1.3", config_path="config", config_name="mmdil")
def main(cfg: DictConfig) -> None:
    setup(cfg)
    rows = run_method(
        "mmdil", make_env(cfg.env), make_oracle(cfg.env), make_learner(cfg.learner), cfg.iterations,
        cfg.env.frames_per_iteration, test_env=make_test_env(cfg.env, cfg.test_episodes),
        test_episodes=cfg.test_episodes, alpha=cfg.alpha, gamma=cfg.gamma, norm=cfg.norm,
        index_kwargs=OmegaConf.to_container(cfg.index, resolve=True), seed=cfg.seed,
        logger=make_logger(cfg, "mmdil"), progress=True, test_max_steps=cfg.env.get("max_steps"),
        checkpoint_dir=cfg.resume or cfg.checkpoint_dir, mmdil_variant=cfg.variant)
    print_table(rows)
    print("wrote", write_csv(rows, Path(cfg.out_dir) / "mmdil.csv"))


if __name__ == "__main__":
    main()
