"""The recipes' wiring (installed as ``mmdil_recipes``, the folder ``recipes/mmdil_recipes/``): envs, oracles and
learners from a Hydra config (``wiring``), the method a config names and its per-iteration tests
(``experiment``), the paper's protocols and claims tables (``paper``, ``navigation``), figures (``plots``).

It sits outside the plugin on purpose: ``torchrl_mmdil`` holds components and loops only and imports neither
matplotlib, hydra nor pybullet. The recipes import this package; the benchmarks import it too (and their own
harness, ``mmdil_harness`` in ``benchmarks/harness/``).
"""

import sys

try:  # what every recipe and benchmark needs: say which extra brings it
    import hydra  # noqa: F401
    import matplotlib  # noqa: F401
except ImportError as e:
    raise ImportError(
        f"the recipes and benchmarks need hydra-core and matplotlib: pip install 'torchrl-mmdil[recipes]' ({e})"
    ) from e


def check_launcher(argv: list[str] | None = None) -> None:
    """``hydra/launcher=joblib|ray`` on the command line needs a Hydra plugin: name its extra before Hydra
    composes the config (Hydra's own error lists the launchers it found and names no package). The recipes and
    benchmarks call it first thing under ``if __name__ == "__main__":``; ``argv`` defaults to ``sys.argv[1:]``."""
    argv = sys.argv[1:] if argv is None else argv
    import importlib.util

    plugins = {"joblib": "hydra_plugins.hydra_joblib_launcher", "ray": "hydra_plugins.hydra_ray_launcher"}
    for arg in argv:
        key, _, value = arg.lstrip("+").partition("=")
        if key == "hydra/launcher" and value in plugins:
            try:
                found = importlib.util.find_spec(plugins[value]) is not None
            except (ModuleNotFoundError, ValueError):  # a parent package missing, or a blocked module
                found = False
            if not found:
                raise SystemExit(
                    f"hydra/launcher={value} needs Hydra's {value} launcher plugin: "
                    "pip install 'torchrl-mmdil[distributed]'"
                )
