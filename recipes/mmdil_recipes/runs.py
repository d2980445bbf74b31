"""A recipe run's folder: resuming it (``resume=last``, the command printed on an interrupt) and removing the folder
Hydra made for a run refused before it wrote anything."""

from __future__ import annotations

import contextlib
import functools
import json
import os
import shlex
import shutil
import stat
import sys
from pathlib import Path
from typing import Callable

__all__ = [
    "committed_env",
    "env_key",
    "find_resume",
    "holds_labels",
    "no_empty_run_dir",
    "resume_command",
    "run_env",
    "training_kept_on_interrupt",
]


def _in_flight(checkpoint: str | Path) -> bool:
    """Labels of an interrupted iteration on disk (``pending/iteration_*/``, the checkpoint's layout)."""
    return any((Path(checkpoint) / "pending").glob("iteration_*/*.pt"))


def holds_labels(checkpoint: str | Path) -> bool:
    """A checkpoint directory with a commit (``LATEST``) or labels in flight (``pending/``)."""
    return (Path(checkpoint) / "LATEST").exists() or _in_flight(checkpoint)


def _small_file(path: Path, limit: int = 1 << 22) -> str | None:
    """The text of ``path`` if it is a regular file of at most ``limit`` bytes (a FIFO would block the command-line
    check forever), else None."""
    try:
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
            return None
        return path.read_text()
    except (OSError, UnicodeDecodeError):
        return None


def committed_env(checkpoint: str | Path) -> str | None:
    """The env a checkpoint's last commit was trained on (its fingerprint's ``env``), read as plain JSON (no torch
    import: the command line is checked before it); None where there is no commit or it cannot be read (the resume
    itself verifies every file)."""
    latest = (_small_file(Path(checkpoint) / "LATEST", 64) or "").strip()
    if not latest.startswith("iteration_") or "/" in latest:
        return None
    text = _small_file(Path(checkpoint) / latest / "state.json")
    try:
        env = json.loads(text)["fingerprint"]["env"] if text is not None else None
    except (ValueError, KeyError, TypeError):
        return None
    return env if isinstance(env, str) else None


def env_key(env: dict) -> str:
    """A recipe's env config as the key runs are matched by: its gymnasium id and, for the tasks of one id
    (Meta-World's), its ``task``."""
    task = env.get("task")
    return f"{env.get('id')}" + (f" task={task}" if isinstance(task, str) else "")


def _run_env(checkpoint: str | Path) -> tuple[str | None, bool]:
    """``(key, from_config)``: the run folder's Hydra config's :func:`env_key` (``.hydra/config.yaml`` beside the
    checkpoint), else the commit's env id without a ``package:`` prefix (the task unknown), else None."""
    import yaml

    text = _small_file(Path(checkpoint).parent / ".hydra" / "config.yaml")
    try:
        saved = yaml.safe_load(text) if text is not None else None
    except yaml.YAMLError:
        saved = None
    if isinstance(saved, dict) and isinstance(saved.get("env"), dict) and "id" in saved["env"]:
        return env_key(saved["env"]), True
    env = committed_env(checkpoint)
    return (None if env is None else env.split(":")[-1]), False


def run_env(checkpoint: str | Path) -> str | None:
    """The env of the recipe run a checkpoint belongs to: its Hydra config's :func:`env_key`, else its commit's env
    id; None where neither says."""
    return _run_env(checkpoint)[0]


def _same_env(found: tuple[str | None, bool], env: str) -> bool:
    key, from_config = found
    if key is None:  # labels in flight, no commit and no config: it cannot say (the resume checks it)
        return True
    return key == env if from_config else key == env.split(" task=")[0].split(":")[-1]


def find_resume(resume: str | None, name: str, outputs: str | Path = "outputs", env: str | None = None) -> str | None:
    """The checkpoint directory ``resume=`` means: ``last`` -> the newest ``<outputs>/<name>/*/checkpoint`` that
    holds a commit or labels in flight and, with ``env`` given (an :func:`env_key`), that belongs to a run of that
    env (:func:`run_env`); a path -> itself, if it holds either. Anything else is a ``ValueError`` (a typo would
    otherwise start a fresh run silently; a run of another env would be refused later, with every difference of its
    arguments listed)."""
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
            envs = {d: _run_env(d) for d in found}
            same = [d for d in found if _same_env(envs[d], env)]
            if not same:
                others = sorted({e for e, _ in envs.values() if e is not None})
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
def training_kept_on_interrupt(checkpoint: str | Path | None, save: Callable[[], Path], say_resume: bool = True):
    """A Ctrl-C in the block (the tests, run after every iteration was committed) ends the run in two lines instead of
    a traceback: ``save()`` writes what training measured (its path is printed), then the command that tests again
    (a resume trains nothing more: every iteration is committed); exit status 130, as for any Ctrl-C."""
    try:
        yield
    except KeyboardInterrupt:
        path = save()
        done = f"every iteration is committed in {checkpoint}" if checkpoint is not None else "training is done"
        lines = [f"Ctrl-C while testing: {done}; the training counts (no test) are in {path}"]
        if say_resume and checkpoint is not None and holds_labels(checkpoint):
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
