"""The package's layout rules, checked on the source: one import path per name (no module re-exports a name
another module defines) and no private name imported across modules."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [ROOT / d for d in ("torchrl_mmdil", "envs", "recipes", "benchmarks", "tests")]


#: the repository's packages and where their code is (pyproject.toml's package-dir; the last two are not installed)
PACKAGES = {
    "torchrl_mmdil": ROOT / "torchrl_mmdil",
    "mmdil_envs": ROOT / "envs",
    "mmdil_recipes": ROOT / "recipes" / "mmdil_recipes",
    "mmdil_harness": ROOT / "benchmarks" / "mmdil_harness",
}


def _module_file(module: str) -> tuple[Path | None, bool]:
    """The file of ``<package>.<...>`` (one of ``PACKAGES``) and whether it is a package."""
    top, *rest = module.split(".")
    path = PACKAGES[top].joinpath(*rest)
    if (path / "__init__.py").exists():
        return path / "__init__.py", True
    if path.with_suffix(".py").exists():
        return path.with_suffix(".py"), False
    return None, False


def _defined(path: Path) -> set[str]:
    """The names a module binds at its top level by def, class or assignment (not by import)."""
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in node.targets if isinstance(node, ast.Assign) else [node.target]:
                names.update(n.id for n in ast.walk(target) if isinstance(n, ast.Name))
    return names


def _package_of(f: Path) -> list[str]:
    """The dotted package a file is in, as a list (``envs/x.py`` -> ``["mmdil_envs"]``)."""
    for name, where in sorted(PACKAGES.items(), key=lambda kv: -len(kv[1].parts)):
        if where in f.parents:
            return [name, *f.parent.relative_to(where).parts]
    return list(f.relative_to(ROOT).parts[:-1])


def _imports():
    """Every ``from <package>... import name`` of the repository (``PACKAGES``): (file, line, module, name)."""
    for source in SOURCES:
        for f in source.rglob("*.py"):
            for node in ast.walk(ast.parse(f.read_text())):
                if not isinstance(node, ast.ImportFrom):
                    continue
                if node.level:  # relative: resolved against the file's package
                    package = _package_of(f)
                    package = package[: len(package) - (node.level - 1)]
                    module = ".".join(package + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                if module.split(".")[0] in PACKAGES:
                    for alias in node.names:
                        yield f.relative_to(ROOT), node.lineno, module, alias.name


def test_every_name_is_imported_from_the_module_that_defines_it():
    found = []
    for f, line, module, name in _imports():
        path, package = _module_file(module)
        if path is not None and not package and name not in _defined(path):
            found.append(f"{f}:{line}: {name} from {module}")
    assert not found, "imported from a module that only re-exports them:\n" + "\n".join(found)


def test_no_private_name_is_imported_across_the_package():
    found = [
        f"{f}:{line}: {name} from {module}"
        for f, line, module, name in _imports()
        if str(f).startswith("torchrl_mmdil")
        and module.startswith("torchrl_mmdil")
        and name.startswith("_")
        and _module_file(f"{module}.{name}")[0] is None
    ]  # (a private submodule, ``from . import _accel``, is the package's own)
    assert not found, "private names imported from another module:\n" + "\n".join(found)


def test_defined_names_leave_imported_ones_out(tmp_path):
    """What the first rule counts as defined: def, class and assignment, not an import."""
    re_exporter = tmp_path / "m.py"
    re_exporter.write_text("from torch import nn\nX = 1\ndef f(): ...\nclass C: ...\n")
    assert _defined(re_exporter) == {"X", "f", "C"}


def test_one_registry_names_every_method_and_builds_its_loop():
    """The recipes' method table and the package's novelty table agree, and every entry builds the loop it says."""
    from conftest import make_point_env, point_oracle

    from mmdil_recipes.experiment import MethodSpec, make_algorithm
    from mmdil_recipes.methods import GATED_NOVELTY, LABELS, METHODS, REGISTRY, ROBOT_GATED
    from torchrl_mmdil import BC, MMDIL, DAgger, DecisionTreeLearner, EnsembleLearner, HGDAgger, RobotGatedDAgger
    from torchrl_mmdil.novelty import NOVELTIES, EnsembleNovelty, KNNNovelty, MemberDisagreement, MMDNovelty

    assert METHODS == tuple(REGISTRY) and list(LABELS) == list(METHODS)
    assert set(GATED_NOVELTY.values()) <= set(NOVELTIES)
    loops = {"mmdil": MMDIL, "gated": RobotGatedDAgger, "hgdagger": HGDAgger, "dagger": DAgger, "bc": BC}
    novelty = {"mmd": MMDNovelty, "knn": KNNNovelty, "ensemble": EnsembleNovelty}
    for name, method in REGISTRY.items():
        spec = MethodSpec(name, query_rate=0.2 if name in ROBOT_GATED else None, alpha=0.1, gamma=0.1)
        loop = make_algorithm(spec, make_point_env(), point_oracle, DecisionTreeLearner(3), 10)
        assert type(loop) is loops[method.loop], name
        if method.loop == "gated":
            want = MemberDisagreement if method.ensemble_policy else novelty[method.novelty]
            assert type(loop.intervention.novelty) is want, name
            assert isinstance(loop.learner, EnsembleLearner) == method.ensemble_policy, name
        if method.loop == "mmdil":
            assert loop.variant == method.variant, name


def test_the_query_rate_is_a_field_and_a_result_rows_name_says_it():
    """``MethodSpec(method, query_rate=r)``: the rate is a field; the row name ``"<method>@<r>"`` (how results and
    benchmark configs name the method) is parsed to the same spec once. Giving the rate twice, to a method without
    a query threshold, or outside (0, 1] is refused naming it."""
    import dataclasses

    from mmdil_recipes.experiment import MethodSpec

    by_field, by_name = MethodSpec("mmdil:hold5", query_rate=0.2), MethodSpec("mmdil:hold5@0.2")
    assert by_field.query_rate == by_name.query_rate == 0.2 and str(by_field.name) == str(by_name.name)
    assert str(by_field.name) == "mmdil:hold5@0.2" and MethodSpec("mmdil").query_rate is None
    assert by_field == by_name and by_name.method == "mmdil:hold5"  # one spelling: replace() and == work
    assert dataclasses.replace(by_name, gamma=0.3).query_rate == 0.2
    for kwargs, match in [
        (dict(method="mmdil@0.2", query_rate=0.2), "give query_rate or '@r', not both"),
        (dict(method="hgdagger", query_rate=0.2), "query_rate is for the robot-gated methods"),
        (dict(method="mmdil", query_rate=1.5), r"query_rate must be a number in \(0, 1\]"),
        (dict(method="mmdil", query_rate=True), r"query_rate must be a number in \(0, 1\]"),
    ]:
        with pytest.raises(ValueError, match=match):
            MethodSpec(**kwargs)


@pytest.mark.processes
def test_importing_the_plugin_imports_no_extra_and_nothing_outside_it():
    """``import torchrl_mmdil`` brings neither the recipes' wiring (not installed) nor hydra, matplotlib, pybullet
    or gymnasium's environments of this repository."""
    import subprocess
    import sys

    code = (
        "import sys, torchrl_mmdil; "
        "print(sorted(m for m in ('hydra', 'matplotlib', 'pybullet', 'mmdil_envs', 'mmdil_recipes', 'mmdil_harness') "
        "if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT / "tests")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip() == "[]"


def test_every_package_of_the_plugin_is_in_the_wheel():
    """pyproject's explicit package list names every package directory (a new subpackage left out installs
    nowhere but an editable checkout)."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    listed = set(tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(root).parts)
        for p in (root / "torchrl_mmdil").rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert found - listed == set(), f"packages missing from pyproject.toml: {sorted(found - listed)}"
