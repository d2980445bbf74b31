"""A recipe run's folder: resuming it (``resume=last``, the command printed on an interrupt) and removing the folder
Hydra made for a run refused before it wrote anything."""

from __future__ import annotations

import functools
import os
import shlex
import shutil
import sys
from pathlib import Path
from typing import Callable

__all__ = ["find_resume", "holds_labels", "no_empty_run_dir", "resume_command"]


def _in_flight(checkpoint: str | Path) -> bool:
    """Labels of an interrupted iteration on disk (``pending/iteration_*/``, the checkpoint's layout)."""
    return any((Path(checkpoint) / "pending").glob("iteration_*/*.pt"))


def holds_labels(checkpoint: str | Path) -> bool:
    """A checkpoint directory with a commit (``LATEST``) or labels in flight (``pending/``)."""
    return (Path(checkpoint) / "LATEST").exists() or _in_flight(checkpoint)


def find_resume(resume: str | None, name: str, outputs: str | Path = "outputs") -> str | None:
    """The checkpoint directory ``resume=`` means: ``last`` -> the newest ``<outputs>/<name>/*/checkpoint`` that
    holds a commit or labels in flight; a path -> itself, if it holds either. Anything else is a ``ValueError``
    (a typo would otherwise start a fresh run silently)."""
    if resume is None:
        return None
    if str(resume) == "last":
        found = sorted(
            (d for d in Path(outputs, name).glob("*/checkpoint") if holds_labels(d)),
            key=lambda d: max(p.stat().st_mtime for p in [d, *d.rglob("*")]),
        )
        if not found:
            raise ValueError(
                f"resume=last: no run of {name!r} under {Path(outputs, name)}/ has a checkpoint to resume "
                "(give resume=<an earlier run's out_dir>/checkpoint)"
            )
        return str(found[-1])
    if not holds_labels(Path(resume)):
        raise ValueError(
            f"resume={resume!r} holds no checkpoint (no LATEST, no pending labels there): give an earlier run's "
            "checkpoint_dir (<its out_dir>/checkpoint), or resume=last"
        )
    return str(resume)


def resume_command(checkpoint: str | Path, argv: list[str] | None = None) -> str:
    """The command that continues this run from ``checkpoint``: this script and its overrides, ``resume=`` set, and
    ``keep_partial=true`` where an interrupted iteration's labels are on disk (so that running it as printed keeps
    them)."""
    argv = sys.argv if argv is None else argv
    script = os.path.relpath(argv[0]) if not os.path.relpath(argv[0]).startswith("..") else argv[0]
    kept = [a for a in argv[1:] if not a.startswith(("resume=", "out_dir=", "hydra.run.dir=", "keep_partial="))]
    keep = ["keep_partial=true"] if _in_flight(checkpoint) else []
    return shlex.join(["python", script, *kept, f"resume={checkpoint}", *keep])


def no_empty_run_dir(task: Callable) -> Callable:
    """A Hydra task decorator: if the task raises before this run wrote any file — in Hydra's run folder or in the
    config's ``out_dir`` — the run folder Hydra made is removed (and its parents below the launch folder, if that
    leaves them empty), so a refused run leaves no empty ``outputs/<name>/<time>/`` behind. A run that wrote
    anything (labels in a checkpoint, a CSV) keeps every folder. (A plain function, so the task pickles for the
    joblib and Ray launchers.)"""

    @functools.wraps(task)
    def wrapper(cfg, *args, **kwargs):
        try:
            return task(cfg, *args, **kwargs)
        except BaseException:
            _remove_if_unwritten(cfg)
            raise

    return wrapper


def _remove_if_unwritten(cfg) -> None:
    try:
        from hydra.core.hydra_config import HydraConfig

        runtime = HydraConfig.get().runtime
        run_dir, launched = Path(runtime.output_dir).resolve(), Path(runtime.cwd).resolve()
        out_dir = Path(cfg.get("out_dir")).resolve() if cfg.get("out_dir") else run_dir
    except Exception:  # not under Hydra, or no out_dir to read: nothing is removed
        return

    def hydras(f: Path) -> bool:  # Hydra's own record of this run: run_dir/.hydra/*, run_dir/<job>.log
        return f.is_relative_to(run_dir) and (
            ".hydra" in f.relative_to(run_dir).parts or f.parent == run_dir and f.suffix == ".log"
        )

    for folder in {run_dir, out_dir}:
        if folder.is_dir() and any(not f.is_dir() and not hydras(f) for f in folder.rglob("*")):
            return  # the run wrote something: keep it all
    if not run_dir.is_dir() or not run_dir.is_relative_to(launched) or run_dir == launched:
        return
    if Path.cwd().resolve().is_relative_to(run_dir):  # hydra.job.chdir=true: step out before removing it
        os.chdir(launched)
    shutil.rmtree(run_dir, ignore_errors=True)
    for parent in run_dir.parents:  # outputs/<name>/, outputs/: only below the launch folder and only if empty
        if parent == launched or not parent.is_relative_to(launched) or not parent.is_dir() or any(parent.iterdir()):
            break
        parent.rmdir()
