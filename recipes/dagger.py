"""DAgger on one env: ``recipes/mmdil.py`` with ``method=dagger`` (one recipe for every method).

python recipes/dagger.py env=wheelchair_static beta_schedule=0.5
"""

from pathlib import Path

import mmdil_recipes.cli  # before anything heavy: a missing [recipes] extra is named
import mmdil_recipes.runs

if __name__ == "__main__":  # a typo, an unknown key, a missing plugin: named in a second, before torch is imported
    mmdil_recipes.cli.check_command_line(Path(__file__).parent / "config", "dagger")

# isort: split
import hydra
from mmdil import run
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path="config", config_name="dagger")
@mmdil_recipes.runs.no_empty_run_dir  # a run refused before it wrote anything leaves no folder
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
