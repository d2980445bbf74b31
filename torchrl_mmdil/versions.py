"""Which versions this package runs on: torch's floor checked at import, and the versions a run is written with."""

from __future__ import annotations

import re

__all__ = ["TORCH_FLOOR", "check_torch", "written_with"]

#: the oldest torch this package is tested on (torchrl 0.15's own floor; pyproject.toml says the same)
TORCH_FLOOR = (2, 11)


def check_torch(version: str | None = None) -> None:
    """Raise ``ImportError`` when ``version`` (the installed torch's by default) is below :data:`TORCH_FLOOR`, naming
    both and what to do; a torch installed with ``--no-deps`` or by hand would otherwise fail later, deep inside
    torchrl."""
    if version is None:
        import torch

        version = torch.__version__
    match = re.match(r"(\d+)\.(\d+)", str(version))
    if match is None or tuple(int(x) for x in match.groups()) < TORCH_FLOOR:
        floor = ".".join(str(x) for x in TORCH_FLOOR)
        raise ImportError(
            f"torchrl-mmdil needs torch>={floor} (torchrl 0.15's floor); this environment has torch {version}. "
            "Install a torch in the range for your platform, e.g. the reference one: pip install torch==2.13.0 "
            "(CPU only: add --index-url https://download.pytorch.org/whl/cpu), or use another environment"
        )


def written_with() -> dict:
    """The versions a run is written with: Python, torchrl-mmdil (None when run from a checkout that is not
    installed), torch, torchrl and tensordict. A checkpoint's ``state.json`` records them (not compared on resume: an
    upgrade between a run and its resume is allowed; named when a resume is refused), and so do the benchmarks'
    result files."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    import tensordict
    import torch
    import torchrl

    try:
        ours = version("torchrl-mmdil")
    except PackageNotFoundError:
        ours = None
    return {
        "python": platform.python_version(),
        "torchrl-mmdil": ours,
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
    }
