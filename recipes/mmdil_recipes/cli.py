"""The command line of the recipes and benchmarks, checked before anything heavy is imported.

``check_command_line(config_dir, config_name)`` runs first thing in every Hydra script (before torch is imported:
a mistyped override is reported in about a second, not after the imports): a missing launcher plugin is named with
its extra, a config-group choice that does not exist is named with the options there are, and a key the composed
config does not have — ``qurey_rate=0.2``, and also ``+qurey_rate=0.2`` or ``++qurey_rate=0.2``, which Hydra would
add and the recipe would never read — is refused with the nearest key that exists. Keys a recipe reads when they
are there (:data:`ENV_OPTIONAL`, an env file's optional settings) and keys inside free-form mappings (``*_kwargs``,
``*_options``, a ``null`` slot such as ``human.keymap``) may be added. Every option, with its default:
``docs/recipes.md`` (written by ``mmdil_recipes.options_doc``).
"""

from __future__ import annotations

import difflib
import importlib.util
import re
import sys
from pathlib import Path

__all__ = ["ENV_OPTIONAL", "RECIPES", "check_command_line", "check_launcher", "compose_config", "flat_keys"]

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


#: what a config's choices need beyond [recipes]: (key, value test, module, extra)
_NEEDS = (
    ("collector.kind", lambda v: v == "ray", "ray", "distributed"),
    ("logger.backend", lambda v: v == "tensorboard", "tensorboard", "loggers"),
    ("logger.backend", lambda v: v == "wandb", "wandb", "loggers"),
    ("env.id", lambda v: v == "mmdil/MetaWorld-v0", "metaworld", "metaworld"),
    ("env.id", lambda v: isinstance(v, str) and v.startswith("panda_gym:"), "panda_gym", "panda"),
)


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ModuleNotFoundError, ValueError):  # a parent package missing, or a blocked module
        return False


def _check_extras(cfg) -> None:
    """A choice whose package is not installed (``collector=ray`` without Ray, ``logger.backend=tensorboard``,
    a Meta-World or panda-gym task) is named with its extra now, not after the imports as a traceback."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    for key, chosen, module, extra in _NEEDS:
        try:
            value = OmegaConf.select(cfg, key, default=None)
        except OmegaConfBaseException:
            continue
        if chosen(value) and not _installed(module):
            raise SystemExit(f"{key}={value}: needs {module}: pip install 'torchrl-mmdil[{extra}]'")


def check_launcher(argv: list[str] | None = None) -> None:
    """``hydra/launcher=joblib|ray`` on the command line needs a Hydra plugin: name its extra before Hydra
    composes the config (Hydra's own error lists the launchers it found and names no package)."""
    argv = sys.argv[1:] if argv is None else argv
    for arg in argv:
        key, _, value = arg.lstrip("+").partition("=")
        if key == "hydra/launcher" and value in _PLUGINS:
            if not _installed(_PLUGINS[value]):
                raise SystemExit(
                    f"hydra/launcher={value} needs Hydra's {value} launcher plugin: "
                    "pip install 'torchrl-mmdil[distributed]'"
                )


def flat_keys(node, prefix: str = "", lists: bool = True) -> dict:
    """Every dotted key of a plain (unresolved) config container -> its value (a list's items by index too, unless
    ``lists=False``)."""
    out = {}
    items = node.items() if isinstance(node, dict) else enumerate(node) if lists and isinstance(node, list) else ()
    for k, v in items:  # list items: alphas.0=0.2 is a key Hydra composes
        key = f"{prefix}{k}"
        out[key] = v
        out.update(flat_keys(v, key + ".", lists))
    return out


def _composed(config_dir: Path, config_name: str, overrides: list[str]):
    """``config_name`` composed with ``overrides`` by Hydra's compose API (a ``DictConfig``, outside any run)."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(config_dir.resolve()), version_base="1.3"):
        return compose(config_name, overrides=overrides)


def compose_config(config_dir: Path, config_name: str, overrides: list[str]) -> dict:
    """``config_name`` composed with ``overrides`` by Hydra's compose API, as a plain container (unresolved)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(_composed(config_dir, config_name, overrides), resolve=False)


def _check_workers(cfg) -> None:
    """With worker collectors, each worker collects ``frames_per_iteration / workers`` steps: a count that does not
    divide is refused here, naming the nearest counts that do (the loop refused it after the imports)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        kind = OmegaConf.select(cfg, "collector.kind", default=None)
        workers = OmegaConf.select(cfg, "collector.workers", default=None)
        frames = OmegaConf.select(cfg, "frames_per_iteration", default=None)
    except OmegaConfBaseException:
        return
    if kind not in ("multisync", "ray") or not all(isinstance(v, int) and v > 0 for v in (workers, frames)):
        return
    if frames % workers:
        fewer = max(w for w in range(1, workers + 1) if frames % w == 0)
        raise SystemExit(
            f"collector.workers={workers}: frames_per_iteration ({frames}) must be a multiple of it (each worker "
            f"collects frames_per_iteration / workers steps): e.g. collector.workers={fewer}, or "
            f"frames_per_iteration={frames + workers - frames % workers}"
        )


def _free_form(key: str, keys: dict) -> bool:
    """``key`` lies inside a mapping any key may be added to (``*_kwargs``, ``*_options``, or a ``null`` slot)."""
    parts = key.split(".")
    for n in range(1, len(parts)):
        prefix = ".".join(parts[:n])
        if prefix in keys and (keys[prefix] is None or re.search(r"(_kwargs|_options)$", prefix)):
            return True
    return False


def _optional(key: str, keys: dict) -> bool:
    """A key the script reads where it is set: an env file's (``<env node>.<ENV_OPTIONAL>``)."""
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
) -> None:
    """Refuse, with ``SystemExit`` and one line, an override the script would fail on late or silently ignore
    (see the module docstring). ``argv`` defaults to ``sys.argv[1:]``. Anything this check does not understand is left to Hydra."""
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
    if args.help or args.hydra_help or args.config_path or args.config_dir or getattr(args, "experimental_rerun", None):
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
        if key == "hydra" or key.startswith(("hydra.", "hydra/")) or o.package:  # Hydra's own: its checks
            continue
        if group in groups:
            if o.type == OverrideType.DEL:  # ~preset: a defaults entry removed (Hydra checks it)
                continue
            try:
                choices = [str(v) for v in (o.sweep_string_iterator() if o.is_sweep_override() else [o.value()])]
            except HydraException:  # e.g. glob(pend*): Hydra expands it, and checks it
                return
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
    single = not args.multirun and not any(o.is_sweep_override() for o in overrides)
    mine = [a for a in args.overrides if not a.lstrip("+~").startswith(("hydra.", "hydra/"))]  # Hydra's: its own
    if not value_overrides:
        if group_args and single:  # a group's choice alone (env=mw_reach): what it needs installed, its frames
            _check_values(config_dir, config_name, mine)
        return
    keys: dict = {}
    first = [f"{o.input_line.split('=', 1)[0]}={choices[0]}" for o, choices in group_args]
    variants = [first]
    for n, (_, choices) in enumerate(group_args):  # every choice of a swept group, the others at their first
        for choice in choices[1:]:
            variants.append([*first[:n], f"{first[n].split('=', 1)[0]}={choice}", *first[n + 1 :]])
    for variant in variants:
        try:
            keys.update(flat_keys(compose_config(config_dir, config_name, variant)))
        except HydraException:  # e.g. a config that needs what this check does not compose: Hydra's checks only
            return
    for o in value_overrides:
        key = o.key_or_group
        if key in keys or _free_form(key, keys) or _optional(key, keys):
            continue
        raise SystemExit(
            f"{o.input_line}: the {config_name} config has no key {key!r}, so nothing would read it{_nearest(key, keys)} "
            "(every option and its default: docs/recipes.md)"
        )
    if single:
        _check_values(config_dir, config_name, mine)


def _rate(v) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v <= 1)


#: values a recipe would refuse only after torch is imported, checked here first: key -> (test, what it must be)
VALUES = {
    "query_rate": (_rate, "a number in (0, 1] (a fraction of the steps) or null"),
    "keep_partial": (lambda v: isinstance(v, bool), "true or false"),
    "record_steps": (lambda v: isinstance(v, bool), "true or false"),
    "oracle": (lambda v: v in ("scripted", "human"), "scripted or human"),
    "logger.backend": (
        lambda v: v in ("csv", "tensorboard", "wandb", "", None),
        'csv, tensorboard, wandb or "" (none)',
    ),
    "collector.kind": (lambda v: v in ("single", "multisync", "ray"), "single, multisync or ray"),
    "seed": (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    "seeds": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1, "an integer >= 1"),
    "index.method": (lambda v: v in ("exact", "nystrom", "rff"), "exact, nystrom or rff"),
    "index.precision": (lambda v: v in ("float32", "float64"), "float32 or float64"),
}


def _check_values(config_dir: Path, config_name: str, overrides: list[str]) -> None:
    """The values of :data:`VALUES` and ``resume=`` (a checkpoint there, or ``last`` and one under ./outputs/), in
    the config as the command line composes it; anything this cannot compose is left to Hydra."""
    from hydra.errors import HydraException
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        cfg = _composed(config_dir, config_name, overrides)
    except (HydraException, OmegaConfBaseException):
        return
    absent = object()
    for key, (ok, must) in VALUES.items():
        try:
            value = OmegaConf.select(cfg, key, default=absent)
        except OmegaConfBaseException:  # an interpolation only Hydra's run can resolve
            continue
        if value is absent:  # this recipe has no such key
            continue
        if not ok(value):
            raise SystemExit(f"{key}={value!r}: {key} must be {must}")
    _check_workers(cfg)
    _check_extras(cfg)
    method = OmegaConf.select(cfg, "method", default=None)
    if isinstance(method, str):  # the one-method recipes (the benchmark's are a list, checked by the benchmark)
        from .methods import METHODS, ROBOT_GATED, MethodName

        try:
            MethodName.parse(method)
        except ValueError:
            near = difflib.get_close_matches(method, METHODS, n=1)
            hint = f"; did you mean method={near[0]}?" if near else ""
            raise SystemExit(f"method={method!r}: method must be one of {', '.join(METHODS)}{hint}") from None
        if OmegaConf.select(cfg, "query_rate", default=None) is not None and method not in ROBOT_GATED:
            raise SystemExit(f"query_rate is for the robot-gated methods {ROBOT_GATED}; method={method!r} is not one")
    if OmegaConf.select(cfg, "resume", default=None) is not None:
        from .runs import env_key, find_resume

        try:
            env = OmegaConf.select(cfg, "env", default=None)
            key = env_key(OmegaConf.to_container(env, resolve=False)) if env is not None else None
            find_resume(str(cfg.resume), str(OmegaConf.select(cfg, "name", default="")), env=key)
        except ValueError as e:
            raise SystemExit(str(e)) from None
        except OmegaConfBaseException:
            return
