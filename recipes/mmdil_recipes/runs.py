"""A recipe run's folder: resuming it (``resume=last``, the command printed on an interrupt) and removing the folder
Hydra made for a run refused before it wrote anything."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shlex
import shutil
import sys
from pathlib import Path
from typing import Callable

__all__ = [
    "committed_env",
    "find_resume",
    "holds_labels",
    "no_empty_run_dir",
    "resume_command",
    "training_kept_on_interrupt",
]


def _in_flight(checkpoint: str | Path) -> bool:
    """Labels of an interrupted iteration on disk (``pending/iteration_*/``, the checkpoint's layout)."""
    return any((Path(checkpoint) / "pending").glob("iteration_*/*.pt"))


def holds_labels(checkpoint: str | Path) -> bool:
    """A checkpoint directory with a commit (``LATEST``) or labels in flight (``pending/``)."""
    return (Path(checkpoint) / "LATEST").exists() or _in_flight(checkpoint)


def committed_env(checkpoint: str | Path) -> str | None:
    """The env a checkpoint's last commit was trained on (its fingerprint's ``env``), read as plain JSON (no torch
    import: the command line is checked before it); None where there is no commit or it cannot be read (the resume
    itself verifies every file)."""
    try:
        latest = (Path(checkpoint) / "LATEST").read_text().strip()
        state = json.loads((Path(checkpoint) / latest / "state.json").read_text())
        env = state["fingerprint"]["env"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return env if isinstance(env, str) else None


def find_resume(resume: str | None, name: str, outputs: str | Path = "outputs", env: str | None = None) -> str | None:
    """The checkpoint directory ``resume=`` means: ``last`` -> the newest ``<outputs>/<name>/*/checkpoint`` that
    holds a commit or labels in flight and, with ``env`` given, whose commit was trained on that env (a checkpoint
    with labels in flight but no commit yet cannot say and is taken); a path -> itself, if it holds either. Anything
    else is a ``ValueError`` (a typo would otherwise start a fresh run silently; a run of another env would be
    refused later, with every difference of its arguments listed)."""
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
        if env is not None:
            envs = {d: committed_env(d) for d in found}
            same = [d for d in found if envs[d] in (env, None)]
            if not same:
                others = sorted({e for e in envs.values() if e is not None})
                raise ValueError(
                    f"resume=last: the runs of {name!r} under {Path(outputs, name)}/ were trained on {others}, not "
                    f"{env!r} (give that env=, or resume=<an earlier run's out_dir>/checkpoint)"
                )
            found = same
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


@contextlib.contextmanager
def training_kept_on_interrupt(checkpoint: str | Path | None, save: Callable[[], Path]):
    """A Ctrl-C in the block (the tests, run after every iteration was committed) ends the run in two lines instead of
    a traceback: ``save()`` writes what training measured (its path is printed), then the command that tests again
    (a resume trains nothing more: every iteration is committed); exit status 130, as for any Ctrl-C."""
    try:
        yield
    except KeyboardInterrupt:
        path = save()
        where = f" in {checkpoint}" if checkpoint is not None else ""
        lines = [
            f"Ctrl-C while testing: every iteration is committed{where}; the training counts (no test) are in {path}"
        ]
        if checkpoint is not None and holds_labels(checkpoint):
            lines.append(f"to test again: {resume_command(checkpoint)}  (it trains nothing more, then tests)")
        print("\n".join(lines), file=sys.stderr, flush=True)
        raise SystemExit(130) from None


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
