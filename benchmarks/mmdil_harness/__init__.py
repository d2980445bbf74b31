"""The label-efficiency benchmark's harness (``mmdil_harness``, not installed: the scripts in ``benchmarks/`` find it beside them): its jobs, the per-task horizons and
budgets, the summaries and the reuse of committed runs (``label_efficiency``), used by
``benchmarks/label_efficiency.py`` and the scoreboard scripts beside it.

It builds on the recipes' wiring (``mmdil_recipes``, in ``recipes/mmdil_recipes/``): benchmarks import recipes,
never the other way round.
"""
