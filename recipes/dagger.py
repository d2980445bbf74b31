"""DAgger baseline on one env: python recipes/dagger.py env=car_pedal (Hydra overrides on the command line)."""

from pathlib import Path

import hydra
from omegaconf import DictConfig

from mmdil_harness.wiring import make_env, make_learner, make_logger, make_oracle, make_test_env, print_table, setup
from mmdil_harness.experiment import run_method, write_csv


@hydra.main(version_base="1.3", config_path="config", config_name="dagger")
def main(cfg: DictConfig) -> None:
    setup(cfg)
    rows = run_method(
        "dagger", make_env(cfg.env, "dagger"), make_oracle(cfg.env), make_learner(cfg.learner), cfg.iterations,
        cfg.env.frames_per_iteration, test_env=make_test_env(cfg.env, cfg.test_episodes),
        test_episodes=cfg.test_episodes, beta_schedule=cfg.beta_schedule, seed=cfg.seed,
        logger=make_logger(cfg, "dagger"), progress=True, test_max_steps=cfg.env.get("max_steps"),
        checkpoint_dir=cfg.resume or cfg.checkpoint_dir)
    print_table(rows)
    print("wrote", write_csv(rows, Path(cfg.out_dir) / "dagger.csv"))


if __name__ == "__main__":
    main()
