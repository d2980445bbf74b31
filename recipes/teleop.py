"""Record a demonstration D* by tele-operation: a person drives the env in a pygame window.

    python recipes/teleop.py env=wheelchair_static out=outputs/demo        # keyboard (the env's keymap)
    python recipes/mmdil.py oracle=human demonstrations=outputs/demo        # then an interactive MMD-IL session

Writes the (observation, action) pairs as a memory-mapped TensorDict to ``out`` (``TensorDict.load_memmap``).
``human.input=scripted`` lets the env's scripted oracle play the person (a dry run of the set-up);
``screenshot=PATH`` saves the window at the end.
"""

from pathlib import Path

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parent / "config", "teleop")

# isort: split
import hydra
from omegaconf import DictConfig

from mmdil_recipes.wiring import make_env, make_human, setup
from torchrl_mmdil import oracle_demonstrations
from torchrl_mmdil.human import OperatorQuit
from torchrl_mmdil.oracle import OperatorStop


@hydra.main(version_base="1.3", config_path="config", config_name="teleop")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    setup(cfg)
    env = make_env(cfg.env, render=True)
    person = make_human(cfg, env)
    frames = int(cfg.frames or cfg.env.get("demo_frames") or cfg.env.frames_per_iteration)
    try:
        demo = oracle_demonstrations(env, person, frames, seed=cfg.seed)
    except (OperatorStop, OperatorQuit) as e:
        raise SystemExit(f"no demonstration written: {e}") from None
    if cfg.screenshot:
        Path(cfg.screenshot).parent.mkdir(parents=True, exist_ok=True)
        person.screenshot(cfg.screenshot)
    person.close()
    demo.memmap(cfg.out)
    print(f"wrote {demo.shape[0]} pairs to {cfg.out} ({person.queries} steps driven)")


if __name__ == "__main__":
    main()
