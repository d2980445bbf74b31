"""The recipes' wiring (``mmdil_recipes``, the folder ``recipes/mmdil_recipes/``; not installed: a script in
``recipes/`` finds it beside itself, a benchmark script puts ``recipes/`` on ``sys.path``): envs, oracles and
learners from a Hydra config (``wiring``), the method a config names and its per-iteration tests
(``experiment``), the paper's protocols and claims tables (``paper``, ``navigation``), figures (``plots``), the
command line checked before anything heavy is imported and ``docs/recipes.md`` (``cli``).

It sits outside the plugin on purpose: ``torchrl_mmdil`` holds components and loops only and imports neither
matplotlib, hydra nor pybullet. The recipes import this package; the benchmarks import it too (and their own
harness, ``mmdil_harness`` in ``benchmarks/mmdil_harness/``).
"""

try:  # what every recipe and benchmark needs: say which extra brings it
    import hydra  # noqa: F401
    import matplotlib  # noqa: F401
except ImportError as e:
    raise ImportError(
        f"the recipes and benchmarks need hydra-core and matplotlib: pip install 'torchrl-mmdil[recipes]' ({e})"
    ) from e
