"""The experiment harness (installed as ``mmdil_harness``): run methods and test them per iteration,
the paper's protocols and claims tables, the label-efficiency benchmark, figures.

It sits outside the plugin on purpose: ``torchrl_mmdil`` holds components and loops only and imports
neither matplotlib, hydra nor pybullet; recipes and benchmarks import this package.
"""

try:  # what every recipe and benchmark needs: say which extra brings it
    import hydra  # noqa: F401
    import matplotlib  # noqa: F401
except ImportError as e:
    raise ImportError(f"the recipes and benchmarks need hydra-core and matplotlib: pip install 'torchrl-mmdil[recipes]' ({e})") from e
