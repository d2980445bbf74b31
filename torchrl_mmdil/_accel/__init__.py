"""Every fast path, behind one switch.

The algorithm is written in the classes that define it (``MMDIndex``, ``MMDMixturePolicy``,
``SklearnRegressorModule``, ``MLPLearner``); the fast paths live in this package, each module one of them, and
make a policy step on a CPU cheap enough to sit in a collector at every step (``python
benchmarks/collector_overhead.py``) and a batched MLP ensemble a few matmuls per layer (``python
benchmarks/ensemble_fit.py``). Each has a readable reference path beside it, taken when the switch is off:

=====================================  =========================================  ==============================
fast path (on, the default)            reference (off)                            agreement (tests/test_accel.py)
=====================================  =========================================  ==============================
``small_mmd.SmallQuery``: a few CPU    the batched float32 GEMM of every query    MMD to float32 precision
states' MMD in float64 numpy, state    (``MMDIndex._batched_index``)              (the fast path is the closer
by state                                                                          to a float64 brute force)
``trees.TreeBank`` /                   each routed expert's own module on its     bit for bit
``trees.bank_actions``: all-tree       rows (``MMDMixturePolicy._loop``)
experts in one walk
``trees.tree_predict``: a fitted       ``estimator.predict``                      bit for bit
tree's ``tree_.predict``
``learners.ensemble``: a stacked MLP   the base's loss under ``torch.vmap``       float32 rounding
ensemble's forward as one ``baddbmm``  (``StackedExperts``, ``train_stacked``)
per layer (autograd, torch's Adam)
=====================================  =========================================  ==============================

>>> import torchrl_mmdil
>>> torchrl_mmdil.fast_paths_enabled()
True
>>> with torchrl_mmdil.fast_paths(False):
...     torchrl_mmdil.fast_paths_enabled()
False
"""

from __future__ import annotations

import contextlib
import os
from typing import Iterator

__all__ = ["fast_paths", "fast_paths_enabled", "set_fast_paths"]

#: read at import, so spawned collector workers follow the driver's setting; Ray actors see the variable only if
#: their Ray runtime started after it was set, on this machine — on a cluster pass it to them:
#: ``RayWorkers(n, actor_options={"runtime_env": {"env_vars": {ENV_VAR: "0"}}})``
ENV_VAR = "TORCHRL_MMDIL_FAST_PATHS"
_ENABLED = os.environ.get(ENV_VAR, "1") != "0"


def set_fast_paths(enabled: bool) -> None:
    """Turn every fast path on (the default) or off (the reference paths) for this process and the worker
    processes it starts from now on (through the ``TORCHRL_MMDIL_FAST_PATHS`` environment variable)."""
    global _ENABLED
    if not isinstance(enabled, bool):
        raise ValueError(f"enabled must be True or False, got {enabled!r}")
    _ENABLED = enabled
    os.environ[ENV_VAR] = "1" if enabled else "0"


def fast_paths_enabled() -> bool:
    return _ENABLED


@contextlib.contextmanager
def fast_paths(enabled: bool) -> Iterator[None]:
    """``with fast_paths(False): ...`` runs the block on the reference paths, then restores the setting."""
    before = _ENABLED
    set_fast_paths(enabled)
    try:
        yield
    finally:
        set_fast_paths(before)
