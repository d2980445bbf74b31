"""Versions: torch's floor named at import, fingerprints that survive a Python or torch upgrade between a run and its
resume, a checkpoint of a newer format refused with nothing on disk touched."""

import json
import re

import pytest
from conftest import make_point_env, point_oracle

from torchrl_mmdil import DecisionTreeLearner, HGDAgger
from torchrl_mmdil.modules import PYTHON_TAG, identity, without_code_digests
from torchrl_mmdil.storage import atomic_write
from torchrl_mmdil.versions import check_torch, written_with


def _function(source: str, name: str = "rule", **env):
    """A function named ``name`` compiled from ``source`` (as an edited module would define it)."""
    namespace = dict(env)
    exec(compile(source, "<rules>", "exec"), namespace)
    return namespace[name]


# ---------------------------------------------------------------------------- the torch floor
@pytest.mark.parametrize("version", ["2.10.3", "2.9.1+cu126", "1.13.0", "not a version"])
def test_a_torch_below_the_floor_is_named(version):
    with pytest.raises(
        ImportError, match=re.escape(f"needs torch>=2.11 (torchrl 0.15's floor); this environment has torch {version}")
    ):
        check_torch(version)


@pytest.mark.parametrize("version", ["2.11.0", "2.11.0a0+git1234", "2.13.0+cpu", "2.14.1", "3.0.0"])
def test_a_torch_in_the_range_passes(version):
    check_torch(version)


def test_the_installed_torch_passes_and_is_recorded():
    import torch

    check_torch()
    versions = written_with()
    assert versions["torch"] == torch.__version__ and versions["python"].startswith(PYTHON_TAG[2:] + ".")
    assert set(versions) == {"python", "torchrl-mmdil", "torch", "torchrl", "tensordict"}


# ---------------------------------------------------------------------------- what a function's identity holds
def test_a_function_is_its_name_parameters_and_data_and_its_code_on_one_python():
    base = _function("def rule(td, a, b, *, margin=0.1):\n    return (a - b).abs().sum(-1) > margin\n")
    same = _function("def rule(td, a, b, *, margin=0.1):\n    return (a - b).abs().sum(-1) > margin\n")
    # the same name and parameters, other bytecode (what another Python's compiler gives the same source)
    body = _function("def rule(td, a, b, *, margin=0.1):\n    d = (a - b).abs()\n    return d.sum(-1) > margin\n")
    default = _function("def rule(td, a, b, *, margin=0.2):\n    return (a - b).abs().sum(-1) > margin\n")
    renamed = _function("def other(td, a, b, *, margin=0.1):\n    return (a - b).abs().sum(-1) > margin\n", "other")
    params = _function("def rule(td, a, c, *, margin=0.1):\n    return (a - c).abs().sum(-1) > margin\n")
    threshold = _function("def rule(td, a, b):\n    return (a - b).abs().sum(-1) > T\n", T=0.1)
    threshold_edited = _function("def rule(td, a, b):\n    return (a - b).abs().sum(-1) > T\n", T=0.3)

    assert identity(base) == identity(same)
    assert identity(base).startswith("rule(td, a, b, *, margin=)@") and f" code@{PYTHON_TAG}:" in identity(base)
    assert identity(body) != identity(base)  # on one Python its code counts
    assert without_code_digests(identity(body)) == without_code_digests(identity(base))  # across Pythons it does not
    for other in (default, renamed, params):  # what is data counts everywhere
        assert without_code_digests(identity(other)) != without_code_digests(identity(base))
    assert without_code_digests(identity(threshold)) != without_code_digests(identity(threshold_edited))


def test_a_closure_value_counts_everywhere():
    def make(level):
        def rule(td, a, b):
            return (a - b).abs().sum(-1) > level

        return rule

    assert identity(make(0.1)) == identity(make(0.1))
    assert without_code_digests(identity(make(0.1))) != without_code_digests(identity(make(0.2)))


def _helper(x):
    return x


def test_a_function_holding_functions_is_the_same_on_another_python(monkeypatch):
    """A rule built by a factory or given a function as a default: the functions it holds bring their own code
    digests, which must stay out of its data digest (else a Python upgrade refuses it after all)."""
    import functools

    import torchrl_mmdil.modules as modules

    def make(h):
        def rule(td, a, b):
            return h(a) > 0

        return rule

    def with_default(td, a, b, f=_helper):
        return f(a) > 0

    compiled = modules._code_signature
    for fn in (make(_helper), with_default, functools.partial(with_default, f=_helper)):
        here = identity(fn)
        # another interpreter: other tags, other bytecode for the same source
        monkeypatch.setattr(modules, "PYTHON_TAG", "py3.99")
        monkeypatch.setattr(modules, "_code_signature", lambda code: ("another compiler", compiled(code)))
        there = identity(fn)
        monkeypatch.undo()
        assert here != there and without_code_digests(here) == without_code_digests(there), (here, there)
    # on one Python the body of a function it holds counts: another helper of the same name is another rule
    other = _function("def _helper(x):\n    return -x\n", "_helper")
    assert identity(make(other)) != identity(make(_helper))
    assert without_code_digests(identity(make(other))) == without_code_digests(identity(make(_helper)))


# ---------------------------------------------------------------------------- a resume after an upgrade
TOLERANCE = 0.05


def far_off(td, oracle_action, learner_action):
    return (oracle_action - learner_action).abs().sum(-1) > TOLERANCE


def _make(gamma=0.05):
    return HGDAgger(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(max_depth=4),
        gamma=gamma,
        frames_per_iteration=40,
        mistake=far_off,
        progress=False,
    )


def _edit_state(ck, edit):
    """Edit the last commit's state.json (``edit(state) -> state``) and make its manifest agree."""
    d = next(ck.glob("iteration_*"))
    state = edit(json.loads((d / "state.json").read_text()))
    manifest = json.loads((d / "manifest.json").read_text())
    manifest["files"]["state.json"] = atomic_write(json.dumps(state).encode(), d / "state.json")
    (d / "manifest.json").write_text(json.dumps(manifest))


def _as_if_written_on(python: str, code_digest: str = "0123456789abcdef"):
    """A state as another interpreter writes it: its function code digests differ and its versions name it."""

    def edit(state):
        text = re.sub(r" code@py\d+\.\d+:[0-9a-f]{16}", f" code@py{python[:4]}:{code_digest}", json.dumps(state))
        state = json.loads(text)
        state["versions"]["python"] = python
        return state

    return edit


def _files(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and p.name != "LOCK"}


def test_a_python_upgrade_between_a_run_and_its_resume_resumes(tmp_path):
    want = _make().train(3)
    _make().train(2, checkpoint_dir=tmp_path / "ck")
    state = json.loads(next((tmp_path / "ck").glob("iteration_*/state.json")).read_text())
    assert state["versions"] == written_with()
    assert f"code@{PYTHON_TAG}:" in state["fingerprint"]["mistake"] and state["fingerprint"]["oracle"].startswith(
        "point_oracle(obs)@"
    )
    _edit_state(tmp_path / "ck", _as_if_written_on("3.10.14"))
    with pytest.warns(UserWarning, match=r"written on py3\.10 and is resumed on py3\.\d+: the code of its functions"):
        got = _make().train(3, checkpoint_dir=tmp_path / "ck")
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want]


def test_a_torch_upgrade_alone_is_not_a_difference(tmp_path):
    _make().train(1, checkpoint_dir=tmp_path / "ck")

    def older_torch(state):
        state["versions"].update(torch="2.11.0", torchrl="0.15.0", tensordict="0.15.2")
        return state

    _edit_state(tmp_path / "ck", older_torch)
    assert len(_make().train(2, checkpoint_dir=tmp_path / "ck")) == 3


def test_an_edited_function_on_the_same_python_is_refused_with_the_versions_named(tmp_path):
    _make().train(1, checkpoint_dir=tmp_path / "ck")
    before = _files(tmp_path / "ck")
    _edit_state(tmp_path / "ck", _as_if_written_on(written_with()["python"]))  # same Python, other code
    with pytest.raises(ValueError, match=r"mistake: checkpoint 'far_off\(td, oracle_action, learner_action\)@") as e:
        _make().train(2, checkpoint_dir=tmp_path / "ck")
    assert "Nothing in" in str(e.value) and "was changed" in str(e.value)

    def other_torch(state):
        state["versions"]["torch"] = "2.11.0"
        return state

    _edit_state(tmp_path / "ck", other_torch)
    with pytest.raises(ValueError, match=r"gamma: .*it was written with python \S+, torchrl-mmdil \S+, torch 2\.11\.0"):
        _make(gamma=0.3).train(2, checkpoint_dir=tmp_path / "ck")
    assert set(_files(tmp_path / "ck")) == set(before)


def test_a_checkpoint_of_a_newer_format_is_refused_and_left_as_it_is(tmp_path):
    class Stop(Exception):
        pass

    calls = [0]

    def oracle(obs):  # answers 50 steps, then the run is killed mid-iteration: its labels are pending on disk
        calls[0] += 1
        if calls[0] > 50:
            raise Stop
        return point_oracle(obs)

    make = lambda o: HGDAgger(make_point_env(), o, DecisionTreeLearner(max_depth=4), gamma=0.05,  # noqa: E731
                              frames_per_iteration=40, progress=False)  # fmt: skip
    with pytest.raises(Stop):
        make(oracle).train(3, checkpoint_dir=tmp_path / "ck")
    assert list((tmp_path / "ck" / "pending").rglob("*.pt"))  # labels in flight

    def newer(state):  # a later release's layout: the format first, whatever else it changed
        state["format_version"] = 2
        state["versions"]["torchrl-mmdil"] = "0.3.0"
        state["fingerprint_v2"] = state.pop("fingerprint")
        return state

    _edit_state(tmp_path / "ck", newer)
    before = _files(tmp_path / "ck")
    with pytest.raises(
        ValueError, match=r"checkpoint format 2 \(written with .*torchrl-mmdil 0\.3\.0.*\); this version"
    ) as e:
        make(oracle).train(3, checkpoint_dir=tmp_path / "ck", keep_partial=True)
    assert "reads format 1: upgrade torchrl-mmdil to resume it" in str(e.value)
    assert _files(tmp_path / "ck") == before  # the pending labels and the commit, byte for byte


# ---------------------------------------------------------------------------- the release's metadata
def test_the_package_says_the_version_and_license_pyproject_declares():
    import tomllib
    from pathlib import Path

    import torchrl_mmdil

    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    assert torchrl_mmdil.__version__ == project["version"]
    assert project["license"] == "MIT" and (root / "LICENSE").read_text().startswith("MIT License")
    assert f"## [{project['version']}]" in (root / "CHANGELOG.md").read_text()
    # ranges, not pins: no dependency of the library or of an extra is pinned to one release
    pinned = [d for d in [*project["dependencies"], *sum(project["optional-dependencies"].values(), [])] if "==" in d]
    assert pinned == ["ruff==0.17.5"], pinned  # ruff's formatting is part of CI: the one pin, on purpose
    assert any(d.replace(" ", "") == "torch>=2.11" for d in project["dependencies"])
