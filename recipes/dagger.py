"""DAgger on one env: ``recipes/mmdil.py`` with ``method=dagger`` (one recipe for every method).

python recipes/dagger.py env=wheelchair_static beta_schedule=0.5
"""

import mmdil_recipes  # noqa: F401  (before hydra: a missing [recipes] extra is named)

# isort: split
import hydra
from mmdil import run
from omegaconf import DictConfig


@hydra.main(version_base="1.3", config_path="config", config_name="dagger")
def main(cfg: DictConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    mmdil_recipes.check_launcher()  # a missing launcher plugin named before Hydra runs
    main()
