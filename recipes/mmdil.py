"""One interactive-imitation run, read top to bottom (TorchRL sota-recipe style).

    python recipes/mmdil.py env=car_pedal                       # MMD-IL (default variant)
    python recipes/mmdil.py method=dagger env=wheelchair_static # DAgger; also mmdil_paper, hgdagger, bc
    python recipes/mmdil.py oracle=human demonstrations=outputs/demo    # a person as the oracle (recipes/teleop.py)
    python recipes/mmdil.py query_rate=0.1                      # ask the oracle at 1 step in 10, not at alpha
    python recipes/mmdil.py method=gated_knn query_rate=0.1     # a robot-gated peer: one learner, k-NN novelty

Hydra overrides on the command line; config groups in recipes/config (env, learner).
"""

import functools
import math
from pathlib import Path

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parent / "config", "mmdil")

# isort: split
import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from mmdil_recipes.experiment import (
    MethodSpec,
    TestProtocol,
    make_algorithm,
    ray_runtime_env,
    score_records,
    write_csv,
    write_versions,
)
from mmdil_recipes.navigation import assisted_metrics, danger_rule
from mmdil_recipes.runs import env_key, find_resume, holds_labels, resume_command, run_env, training_kept_on_interrupt
from mmdil_recipes.wiring import (
    make_env,
    make_human,
    make_learner,
    make_logger,
    make_oracle,
    make_test_env,
    print_table,
    setup,
)
from torchrl_mmdil import RayWorkers, evaluate


def run(cfg: DictConfig) -> None:
    """The recipe for a composed config (``main`` is it under Hydra; ``dagger.py`` runs it with its own config)."""
    # the method, checked before anything is built or written (with a target query rate, not alpha)
    spec = MethodSpec(
        cfg.method,
        query_rate=cfg.query_rate,
        alpha=cfg.alpha,
        gamma=cfg.gamma,
        norm=cfg.norm,
        beta_schedule=cfg.beta_schedule,
        index_kwargs=OmegaConf.to_container(cfg.index, resolve=True),
    )

    # resume=last: the newest run of this method and env under outputs/ with a checkpoint; a path: that one
    resume = find_resume(cfg.resume, cfg.name, env=env_key(OmegaConf.to_container(cfg.env, resolve=True)))
    if resume is not None:
        print(f"resuming {resume} (env {run_env(resume) or cfg.env.id})")

    # logger and seeds
    setup(cfg)
    logger = make_logger(cfg, cfg.method)

    # envs: training (noise off, as in the paper) and test (noise on, episodes side by side); with
    # collector=multisync|ray each worker builds its own training env from the same config
    env = make_env(cfg.env, cfg.method, render=cfg.oracle == "human")
    if cfg.collector.kind not in ("single", "multisync", "ray"):
        raise ValueError(f"collector.kind must be single | multisync | ray, got {cfg.collector.kind!r}")
    workers = int(cfg.collector.workers) if cfg.collector.kind != "single" else 1
    if cfg.collector.kind == "ray":  # Ray workers: a local instance, $RAY_ADDRESS, or collector.address
        workers = RayWorkers(
            workers,
            ray_init={"address": cfg.collector.address, "runtime_env": ray_runtime_env()},
            actor_options={"num_cpus": cfg.collector.cpus_per_worker},
        )
    test_env = make_test_env(cfg.env, cfg.test_episodes)

    # the oracle: the env's script, or a person at the keyboard / gamepad
    if cfg.oracle not in ("scripted", "human"):
        raise ValueError(f"oracle must be 'scripted' or 'human', got {cfg.oracle!r}")
    oracle = make_oracle(cfg.env) if cfg.oracle == "scripted" else make_human(cfg, env)

    # the test protocol's own arguments, checked before the oracle is asked anything (the wheelchair's test-time
    # mistake rule; a bad danger.* found after training would waste every label)
    kind = cfg.env.get("test", "return")  # return | assisted (the wheelchair) | success (Meta-World)
    if kind not in ("return", "assisted", "success"):
        raise ValueError(f"env.test must be return | assisted | success, got {kind!r}")
    mistake = danger_rule(cfg.danger, cfg.env.oracle_key) if kind == "assisted" else None

    # the learner and the loop (the gate and the mixture are built by the loop)
    learner = make_learner(cfg.learner)
    train_env = env if cfg.collector.kind == "single" else functools.partial(make_env, cfg.env, cfg.method)
    # the env's flags counted per iteration, by who drove (success is the test's, not a safety event)
    safety_keys = [k for k in cfg.env.get("info_keys", []) if k not in ("success", "is_success")]
    algo = make_algorithm(
        spec,
        train_env,
        oracle,
        learner,
        cfg.frames_per_iteration,
        seed=cfg.seed,
        progress=True,
        workers=workers,
        safety_keys=safety_keys,
        monitor=oracle.monitor() if cfg.oracle == "human" else None,  # the person's window, after the gate
    )

    # train: D* from recipes/teleop.py, or driven by the oracle; committed after every iteration
    checkpoint = resume or cfg.checkpoint_dir
    sweep = HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN  # one command per job: not printed
    demonstrations = TensorDict.load_memmap(cfg.demonstrations) if cfg.demonstrations else None
    try:
        records = algo.train(
            cfg.iterations,
            demonstrations=demonstrations,
            demonstration_frames=cfg.env.get("demo_frames") or cfg.frames_per_iteration,
            checkpoint_dir=checkpoint,
            keep_partial=cfg.keep_partial,  # true | false, nothing else
            record_steps=cfg.record_steps,  # every step in <checkpoint>/steps: python -m torchrl_mmdil.export
        )
    except BaseException as e:  # Ctrl-C, a crash: the command that continues this run, with its labels
        if checkpoint is not None and holds_labels(checkpoint) and not isinstance(e, ValueError) and not sweep:
            e.add_note(f"to resume: {resume_command(checkpoint)}  (resume=last finds it too)")
        raise

    def training_counts() -> Path:  # what a Ctrl-C in the tests leaves: every iteration's counts, no test
        write_versions(cfg.out_dir)
        counts = [{"iteration": rec.iteration, **rec.burden(), "env": cfg.env.id} for rec in records]
        return write_csv(counts, Path(cfg.out_dir) / f"{cfg.name}.csv")

    with training_kept_on_interrupt(checkpoint, training_counts, say_resume=not sweep):
        # test every iteration's policy on the same seeded episodes; one row per iteration: the test return, or
        # (the wheelchair: test=assisted) the oracle intervention ratio of assisted runs, as the paper reports it
        max_steps = cfg.env.get("max_steps") or cfg.frames_per_iteration
        assisted = kind == "assisted"
        test = None if kind != "return" else TestProtocol(test_env, episodes=cfg.test_episodes, max_steps=max_steps)
        rows = score_records(
            records,
            spec,
            test,
            max_depth=getattr(learner, "max_depth", None),
            seed=cfg.seed,
            logger=logger if kind == "return" else None,
            progress=True,
        )
        if kind == "success":  # episode j from reset(seed=10000 + j): the success rate, and the return beside it
            for row, rec in zip(rows, records):
                out = evaluate(rec.policy, test_env, cfg.test_episodes, max_steps, seed=10_000, details=True)
                row.update(
                    test_reward_mean=out["return"].mean().item(),
                    test_reward_std=out["return"].std(correction=0).item(),
                    test_success_rate=out["success"].mean().item(),
                )
        if assisted:
            for row, rec in zip(rows, records):
                metrics, _ = assisted_metrics(
                    rec.policy,
                    test_env,
                    make_oracle(cfg.env),
                    cfg.gamma,
                    cfg.test_episodes,
                    max_steps,
                    seed=10_000,
                    mistake=mistake,
                )
                row.pop("test_reward_mean"), row.pop("test_reward_std")
                row.update(metrics)
        if kind != "return" and logger is not None:  # (score_records logged the return tests' rows)
            for row, rec in zip(rows, records):
                for k, v in row.items():
                    if (
                        isinstance(v, (int, float))
                        and not isinstance(v, bool)
                        and k != "iteration"
                        and math.isfinite(v)
                    ):
                        logger.log_scalar(k, float(v), step=int(rec.iteration))
    # the oracle's burden (queries, take-overs, context switches, the alpha in effect, safety events) beside them
    rows = [{**r, **rec.burden(), "env": cfg.env.id} for r, rec in zip(rows, records)]  # env: a sweep's runs told apart
    if logger is not None:
        for rec in records[1:]:
            for k, v in rec.burden().items():
                if isinstance(v, (int, float)) and math.isfinite(v) and k not in ("queries", "labels", "interventions"):
                    logger.log_scalar(f"burden/{k}", float(v), step=int(rec.iteration))
    print_table(rows)
    print("wrote", write_csv(rows, Path(cfg.out_dir) / f"{cfg.name}.csv"))
    write_versions(cfg.out_dir)


@hydra.main(version_base="1.3", config_path="config", config_name="mmdil")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
