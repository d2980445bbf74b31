"""The command line of the recipes and benchmarks, checked before anything heavy is imported.

``check_command_line(config_dir, config_name)`` runs first thing in every Hydra script (before torch is imported:
a mistyped override is reported in about a second, not after the imports): a missing launcher plugin is named with
its extra, a config-group choice that does not exist is named with the options there are, and a key the composed
config does not have — ``qurey_rate=0.2``, and also ``+qurey_rate=0.2`` or ``++qurey_rate=0.2``, which Hydra would
add and the recipe would never read — is refused with the nearest key that exists. Keys a recipe reads when they
are there (:data:`ENV_OPTIONAL`, an env file's optional settings) and keys inside free-form mappings (``*_kwargs``,
``*_options``, a ``null`` slot such as ``human.keymap``) may be added. ``options_markdown()`` writes
``docs/recipes.md``: every option of every recipe with its default and its comment.
"""

from __future__ import annotations

import contextlib
import difflib
import functools
import importlib.util
import re
import shutil
import sys
from pathlib import Path
from typing import Callable

__all__ = [
    "ENV_OPTIONAL",
    "RECIPES",
    "check_command_line",
    "check_launcher",
    "find_resume",
    "holds_labels",
    "no_empty_run_dir",
    "options_markdown",
    "removing_an_empty_run_dir",
    "resume_command",
]

#: what an env file (``recipes/config/env/*.yaml``) may set beyond the keys every env file has; read only where set
ENV_OPTIONAL = {
    "flatten": "flatten a dict observation into one vector (panda-gym)",
    "seed_every_reset": "seed every reset from the run's seed (envs whose reset is not reproducible otherwise)",
    "numpy_info": "convert numpy info values to tensors",
    "train_kwargs": "keyword arguments of the training env (and the demonstration's)",
    "dagger_kwargs": "extra keyword arguments of the training env for DAgger",
    "test_kwargs": "keyword arguments of the test env (e.g. the car's noise)",
    "test_batch": "test episodes run side by side in a SerialEnv (default 15)",
    "info_keys": "the env's flags read from its info dict (success, collision, ...): counted per iteration",
    "oracle_kwargs": "the oracle is a class built with these (Meta-World's MetaWorldOracle(task))",
    "oracle_key": "the observation key the oracle reads (the wheelchair's oracle_state)",
    "keymap": "the person's key map (car | wheelchair)",
    "control_hz": "the person's control rate (default 10)",
    "demo_frames": "the demonstration's length (default: frames_per_iteration)",
    "max_steps": "a test episode's length (default: frames_per_iteration)",
    "test": "the test metric: return | assisted (the wheelchair) | success (Meta-World)",
}

#: the Hydra scripts and their configs (``docs/recipes.md`` lists these)
RECIPES = {
    "recipes/mmdil.py": "mmdil",
    "recipes/dagger.py": "dagger",
    "recipes/paper_car.py": "paper_car",
    "recipes/paper_wheelchair.py": "paper_wheelchair",
    "recipes/teleop.py": "teleop",
    "benchmarks/label_efficiency.py": "label_efficiency",
}

_PLUGINS = {"joblib": "hydra_plugins.hydra_joblib_launcher", "ray": "hydra_plugins.hydra_ray_launcher"}


def check_launcher(argv: list[str] | None = None) -> None:
    """``hydra/launcher=joblib|ray`` on the command line needs a Hydra plugin: name its extra before Hydra
    composes the config (Hydra's own error lists the launchers it found and names no package)."""
    argv = sys.argv[1:] if argv is None else argv
    for arg in argv:
        key, _, value = arg.lstrip("+").partition("=")
        if key == "hydra/launcher" and value in _PLUGINS:
            try:
                found = importlib.util.find_spec(_PLUGINS[value]) is not None
            except (ModuleNotFoundError, ValueError):  # a parent package missing, or a blocked module
                found = False
            if not found:
                raise SystemExit(
                    f"hydra/launcher={value} needs Hydra's {value} launcher plugin: "
                    "pip install 'torchrl-mmdil[distributed]'"
                )


def _flatten(node, prefix: str = "") -> dict:
    """Every dotted key of a plain (unresolved) config container -> its value."""
    out = {}
    if isinstance(node, dict):
        for k, v in node.items():
            key = f"{prefix}{k}"
            out[key] = v
            out.update(_flatten(v, key + "."))
    return out


def _compose(config_dir: Path, config_name: str, overrides: list[str]) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(config_dir.resolve()), version_base="1.3"):
        cfg = compose(config_name, overrides=overrides)
    return OmegaConf.to_container(cfg, resolve=False)


def _free_form(key: str, keys: dict) -> bool:
    """``key`` lies inside a mapping any key may be added to (``*_kwargs``, ``*_options``, or a ``null`` slot)."""
    parts = key.split(".")
    for n in range(1, len(parts)):
        prefix = ".".join(parts[:n])
        if prefix in keys and (keys[prefix] is None or re.search(r"(_kwargs|_options)$", prefix)):
            return True
    return False


def _optional(key: str, keys: dict, optional: tuple[str, ...]) -> bool:
    """A key the script reads where it is set: ``optional`` ones, and an env file's (``<env node>.<ENV_OPTIONAL>``)."""
    if key in optional:
        return True
    parent, _, leaf = key.rpartition(".")
    return leaf in ENV_OPTIONAL and isinstance(keys.get(parent), dict) and "id" in keys[parent]


def _nearest(key: str, keys: dict) -> str:
    close = difflib.get_close_matches(key, list(keys), n=1, cutoff=0.5)
    leaf = key.rpartition(".")[2]
    if not close:  # the same leaf elsewhere (e.g. 'workers' for 'collector.workers')
        close = [k for k in keys if k.rpartition(".")[2] == leaf][:1]
    return f"; did you mean {close[0]!r}?" if close else ""


def check_command_line(
    config_dir: str | Path,
    config_name: str,
    argv: list[str] | None = None,
    optional: tuple[str, ...] = (),
) -> None:
    """Refuse, with ``SystemExit`` and one line, an override the script would fail on late or silently ignore
    (see the module docstring). ``argv`` defaults to ``sys.argv[1:]``; ``optional``: keys the script reads with a
    default when they are absent. Anything this check does not understand is left to Hydra."""
    argv = sys.argv[1:] if argv is None else list(argv)
    check_launcher(argv)
    try:
        from hydra._internal.utils import get_args_parser
        from hydra.core.override_parser.overrides_parser import OverridesParser
        from hydra.core.override_parser.types import OverrideType
        from hydra.errors import HydraException
    except ImportError:  # another Hydra than the one this was written for: Hydra's own checks only
        return
    args, _ = get_args_parser().parse_known_args(argv)
    if args.help or args.hydra_help or args.config_path or args.config_dir or args.experimental_rerun:
        return
    config_dir, config_name = Path(config_dir), args.config_name or config_name
    try:
        overrides = OverridesParser.create().parse_overrides(args.overrides)
    except HydraException:  # Hydra says what is wrong with the syntax
        return
    groups = {p.name for p in config_dir.iterdir() if p.is_dir()}
    group_args, value_overrides = [], []
    for o in overrides:
        key = o.key_or_group
        group = key.split("@")[0]
        if key.startswith("hydra") or o.package:
            continue
        if group in groups and o.type != OverrideType.DEL:
            choices = [str(v) for v in (o.sweep_string_iterator() if o.is_sweep_override() else [o.value()])]
            options = sorted(p.stem for p in (config_dir / group).glob("*.yaml"))
            for choice in choices:
                if choice not in options:
                    near = difflib.get_close_matches(choice, options, n=1)
                    hint = f"; did you mean {group}={near[0]}?" if near else ""
                    raise SystemExit(
                        f"{key}={choice}: no such option in {config_dir / group} ({', '.join(options)}){hint}"
                    )
            group_args.append((o, choices))
        else:
            value_overrides.append(o)
    if not value_overrides:
        return
    keys: dict = {}
    first = [f"{o.input_line.split('=', 1)[0]}={choices[0]}" for o, choices in group_args]
    variants = [first]
    for n, (_, choices) in enumerate(group_args):  # every choice of a swept group, the others at their first
        for choice in choices[1:]:
            variants.append([*first[:n], f"{first[n].split('=', 1)[0]}={choice}", *first[n + 1 :]])
    for variant in variants:
        try:
            keys.update(_flatten(_compose(config_dir, config_name, variant)))
        except HydraException:  # e.g. a config that needs what this check does not compose: Hydra's checks only
            return
    for o in value_overrides:
        key = o.key_or_group
        if key in keys or _free_form(key, keys) or _optional(key, keys, optional):
            continue
        raise SystemExit(
            f"{o.input_line}: the {config_name} config has no key {key!r}, so nothing would read it{_nearest(key, keys)} "
            "(every option and its default: docs/recipes.md)"
        )


# ---------------------------------------------------------------------------------------------- docs/recipes.md
def _comments(path: Path) -> dict:
    """``dotted key -> its end-of-line comment`` of a YAML config file (its nesting read from the indentation)."""
    out, stack = {}, []
    for line in path.read_text().splitlines():
        m = re.match(r"^(\s*)([A-Za-z_][\w@.]*):(.*)$", line)
        if not m or line.lstrip().startswith("-"):
            continue
        indent, key, rest = len(m.group(1)), m.group(2), m.group(3)
        while stack and stack[-1][0] >= indent:
            stack.pop()
        stack.append((indent, key))
        comment = rest.split("#", 1)[1].strip() if "#" in rest and not rest.strip().startswith(("'", '"')) else ""
        out[".".join(k for _, k in stack)] = comment
    return out


def _value(v) -> str:
    if isinstance(v, (dict, list)):
        import json

        text = json.dumps(v)
        return text if len(text) <= 60 else text[:57] + "..."
    return "null" if v is None else str(v)


def options_markdown(config_dir: str | Path) -> str:
    """``docs/recipes.md``: every recipe's options with their defaults and comments, the config groups' choices,
    and the optional keys of an env file. Generated (``python -m mmdil_recipes.cli > docs/recipes.md``); a test
    checks the committed page equals it."""
    config_dir = Path(config_dir)
    lines = [
        "# Recipe options",
        "",
        "Generated by `python -m mmdil_recipes.cli > docs/recipes.md` from `recipes/config/` (a test checks it is",
        "current). Set any option on the command line as a Hydra override (`python recipes/mmdil.py seed=3",
        "env=pendulum`); a key that is not listed here is refused with the nearest one that is, also with `+`.",
        "",
    ]
    for script, name in RECIPES.items():
        cfg = _compose(config_dir, name, [])
        comments: dict = {}
        for f in [config_dir / f"{name}.yaml", *(config_dir / "mmdil.yaml",) * (name == "dagger")]:
            comments.update({k: c for k, c in _comments(f).items() if c and not comments.get(k)})
        groups = [
            g
            for g in sorted(p.name for p in config_dir.iterdir() if p.is_dir())
            if g in cfg or _group_default(config_dir, name, g) != "?"  # (a preset: in the defaults, not a key)
        ]
        lines += [f"## `python {script}` (`recipes/config/{name}.yaml`)", ""]
        if groups:
            chosen = ", ".join(f"`{g}` (default `{_group_default(config_dir, name, g)}`)" for g in groups)
            lines += [f"Config groups: {chosen}.", ""]
        packaged = sorted({k.split(".")[0] for k in _packages(config_dir / f"{name}.yaml")})
        if packaged:  # the benchmark's tasks and learners: copies of the env and learner groups, listed below
            where = ", ".join(f"`{k}.<name>`" for k in packaged)
            variants = sorted(p.stem for p in config_dir.glob(f"{name}_*.yaml"))
            lines += [
                f"{where}: one env or learner config each, from the groups below (`env@tasks.<name>`, "
                "`learner@learners.<name>` in the defaults list). Other configs of this script (`--config-name`): "
                + ", ".join(f"`{v}`" for v in variants)
                + ".",
                "",
            ]
        lines += ["| option | default | what |", "|---|---|---|"]
        for key, v in _flatten({k: v for k, v in cfg.items() if k not in groups and k not in packaged}).items():
            if isinstance(v, dict) and v:
                continue  # its keys are listed
            what = comments.get(key, "").replace("|", "\\|")
            lines.append(f"| `{key}` | `{_value(v)}` | {what} |")
        lines.append("")
    lines += ["## Config groups", ""]
    for group in sorted(p.name for p in config_dir.iterdir() if p.is_dir()):
        options = sorted(p.stem for p in (config_dir / group).glob("*.yaml"))
        lines += [f"### `{group}=`", "", ", ".join(f"`{o}`" for o in options), ""]
        for option in options:
            f = config_dir / group / f"{option}.yaml"
            head, package = [], f"{group}."
            for line in f.read_text().splitlines():  # the file's leading comment block
                if not line.startswith("#"):
                    break
                if line.startswith("# @package _global_"):  # its keys are the recipe's own (a preset)
                    package = ""
                    continue
                head.append(line[1:].strip())
            about = " ".join(head).rstrip(".")
            about = f"{about}." if about else ""
            keys = [k for k in _comments(f) if "." not in k and not k.startswith("_") and k != "defaults"]
            what = "Sets" if not package else "Keys:"
            lines.append(f"- `{group}={option}`: {about} {what} {', '.join(f'`{package}{k}`' for k in keys)}.")
        lines.append("")
    lines += [
        "### What an env file may set beyond the usual keys",
        "",
        "Read only where set (`+env.<key>=...` adds one on the command line):",
        "",
        "| key | what |",
        "|---|---|",
        *(f"| `{k}` | {v.replace('|', chr(92) + '|')} |" for k, v in ENV_OPTIONAL.items()),
        "",
    ]
    return "\n".join(lines)


def _packages(path: Path) -> list[str]:
    """The packages (``env@tasks.car`` -> ``tasks.car``) a primary config's defaults list places groups at."""
    from omegaconf import OmegaConf

    defaults = OmegaConf.to_container(OmegaConf.load(path)).get("defaults", [])
    return [k.split("@", 1)[1] for d in defaults if isinstance(d, dict) for k in d if "@" in k]


def _group_default(config_dir: Path, name: str, group: str) -> str:
    from omegaconf import OmegaConf

    defaults = OmegaConf.to_container(OmegaConf.load(config_dir / f"{name}.yaml")).get("defaults", [])
    for d in defaults:
        if isinstance(d, dict) and group in d:
            return "none" if d[group] is None else str(d[group])
        if isinstance(d, str) and d != "_self_":  # another primary config (dagger.yaml: mmdil)
            found = _group_default(config_dir, d, group)
            if found != "?":
                return found
    return "?"


if __name__ == "__main__":
    print(options_markdown(Path(__file__).resolve().parents[1] / "config"), end="")


# ---------------------------------------------------------------------------------------------- resuming a run
def holds_labels(checkpoint: str | Path) -> bool:
    """A checkpoint directory with a commit (``LATEST``) or labels in flight (``pending/``)."""
    d = Path(checkpoint)
    return (d / "LATEST").exists() or any((d / "pending").glob("iteration_*/*.pt"))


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
    """The command that continues this run from ``checkpoint``: this script and its overrides, ``resume=`` set."""
    import os
    import shlex

    argv = sys.argv if argv is None else argv
    script = os.path.relpath(argv[0]) if not os.path.relpath(argv[0]).startswith("..") else argv[0]
    kept = [a for a in argv[1:] if not a.startswith(("resume=", "out_dir=", "hydra.run.dir="))]
    return shlex.join(["python", script, *kept, f"resume={checkpoint}"])


def no_empty_run_dir(task: Callable) -> Callable:
    """A Hydra task decorator: :func:`removing_an_empty_run_dir` around it (a plain function, so the task pickles
    for the joblib and Ray launchers; a context manager used as a decorator holds a generator, which does not)."""

    @functools.wraps(task)
    def wrapper(*args, **kwargs):
        with removing_an_empty_run_dir():
            return task(*args, **kwargs)

    return wrapper


@contextlib.contextmanager
def removing_an_empty_run_dir():
    """Inside a Hydra task: if the block raises before it wrote anything, remove the run's output folder that Hydra
    made for it (no file there but ``.hydra/`` and the job's log; and its parents, if that leaves them empty), so a
    refused run leaves no empty ``outputs/<name>/<time>/`` behind. A folder with any other file in it (a
    checkpoint's labels, a CSV) is kept."""
    try:
        yield
    except BaseException:
        try:
            from hydra.core.hydra_config import HydraConfig

            run_dir = Path(HydraConfig.get().runtime.output_dir)
        except Exception:  # not under Hydra: nothing it made
            raise
        written = [
            f
            for f in (run_dir.rglob("*") if run_dir.is_dir() else [])
            if not f.is_dir() and ".hydra" not in f.relative_to(run_dir).parts and f.suffix != ".log"
        ]  # a file besides Hydra's own: the run wrote something (labels, a CSV), keep the folder
        if run_dir.is_dir() and not written:
            shutil.rmtree(run_dir, ignore_errors=True)
            for parent in run_dir.parents:  # outputs/<name>/, outputs/: only if nothing else is there
                if parent == Path.cwd() or not parent.is_dir() or any(parent.iterdir()):
                    break
                parent.rmdir()
        raise
