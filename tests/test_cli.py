"""The recipes' command line (``mmdil_recipes.cli``), their option page (``options_doc``) and run folders (``runs``)."""

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.processes
@pytest.mark.parametrize(
    "script, override, message",
    [
        ("mmdil.py", "qurey_rate=0.2", "did you mean 'query_rate'"),
        ("mmdil.py", "+qurey_rate=0.2", "did you mean 'query_rate'"),  # Hydra would add it and nothing read it
        ("mmdil.py", "++qurey_rate=0.2", "did you mean 'query_rate'"),
        ("mmdil.py", "workers=2", "did you mean 'collector.workers'"),
        ("mmdil.py", "env=pendulm", "did you mean env=pendulum"),
        ("dagger.py", "+beta_shedule=0.5", "did you mean 'beta_schedule'"),
        ("paper_car.py", "seed=0 alphas=[0.1] +depth_sweeps=[3]", "did you mean 'depth_sweep'"),
        ("teleop.py", "+screenshots=a.png", "did you mean 'screenshot'"),
    ],
)
def test_unknown_keys_are_refused_before_torch_is_imported(tmp_path, script, override, message):
    """A key no code reads is an error naming the nearest one, reported before the heavy imports (torch is
    blocked here: the script must exit with the message, not with torch's ImportError), and nothing is written."""
    argv = [str(ROOT / "recipes" / script), *override.split()]
    code = (
        "import runpy, sys; sys.modules['torch'] = None; "
        f"sys.argv = {argv!r}; sys.path.insert(0, {argv[0].rsplit('/', 1)[0]!r}); "  # as python <script> sets it
        "runpy.run_path(sys.argv[0], run_name='__main__')"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
    assert "ImportError" not in proc.stderr and not (tmp_path / "outputs").exists()


def test_the_command_line_check_lets_through_what_the_recipes_read():
    from mmdil_recipes.cli import check_command_line

    config = ROOT / "recipes" / "config"
    for argv in (
        ["query_rate=0.2", "method=gated_knn"],
        ["-m", "env=pendulum,car_pedal", "seed=0,1", "gamma=0.2"],  # a sweep over group choices and values
        ["env=pendulum", "+env.demo_frames=50"],  # an env file's optional key, read where it is set
        ["+env.train_kwargs.layout_seed=3", "env=wheelchair_static"],  # inside a free-form mapping
        ["human.keymap={keys: {}}", "hydra.run.dir=x", "hydra/launcher=basic"],
        ["collector=multisync", "collector.workers=2"],
        ["--cfg", "job"],
        ["-m", "env=glob(pend*)"],  # Hydra expands the glob
    ):
        check_command_line(config, "mmdil", argv)  # returns: nothing refused
    check_command_line(config, "label_efficiency", ["--config-name", "label_efficiency_attention", "attention_cap=5"])
    with pytest.raises(SystemExit, match="attention_caps"):
        check_command_line(config, "label_efficiency", ["attention_caps=5"])
    with pytest.raises(SystemExit, match="no such option"):
        check_command_line(config, "mmdil", ["-m", "env=pendulum,pendulm"])
    check_command_line(config, "paper_car", ["alphas.0=0.2", "~preset"])  # a list item; a defaults entry removed
    with pytest.raises(SystemExit, match="hydrate"):  # not Hydra's own key, though it starts like it
        check_command_line(config, "mmdil", ["+hydrate=1"])


def test_docs_recipes_md_lists_every_option_as_the_configs_have_it():
    from mmdil_recipes.options_doc import options_markdown

    committed = (ROOT / "docs" / "recipes.md").read_text()
    assert committed == options_markdown(ROOT / "recipes" / "config"), (
        "docs/recipes.md is stale: PYTHONPATH=recipes python -m mmdil_recipes.options_doc > docs/recipes.md"
    )
    for key in ("query_rate", "resume", "keep_partial", "depth_sweep", "attention_cap", "collector.workers"):
        assert f"`{key}`" in committed


def test_resume_last_finds_the_newest_run_with_labels_and_the_command_keeps_the_overrides(tmp_path):
    import os
    import time

    from mmdil_recipes.runs import find_resume, resume_command

    older, newer, empty = (tmp_path / "outputs" / "mmdil" / t / "checkpoint" for t in ("t1", "t2", "t3"))
    older.mkdir(parents=True), (older / "LATEST").write_text("iteration_0001")
    (newer / "pending" / "iteration_0000").mkdir(parents=True)
    (newer / "pending" / "iteration_0000" / "0000000.pt").write_bytes(b"x")  # an interrupted D_0: labels, no commit
    empty.mkdir(parents=True)  # a run refused before it asked anything
    past = time.time() - 100
    for f in [older, *older.rglob("*")]:
        os.utime(f, (past, past))
    assert find_resume("last", "mmdil", tmp_path / "outputs") == str(newer)
    assert find_resume(str(older), "mmdil") == str(older) and find_resume(None, "mmdil") is None
    for bad in (str(empty), str(tmp_path / "nowhere")):
        with pytest.raises(ValueError, match="holds no checkpoint"):
            find_resume(bad, "mmdil")
    with pytest.raises(ValueError, match="resume=last: no run of 'hgdagger'"):
        find_resume("last", "hgdagger", tmp_path / "outputs")
    argv = ["recipes/mmdil.py", "env=pendulum", "out_dir=x", "resume=old", "gamma=0.2", "keep_partial=false"]
    assert resume_command(older, argv) == f"python recipes/mmdil.py env=pendulum gamma=0.2 resume={older}"
    # labels of an interrupted iteration on disk: the printed command keeps them
    assert (
        resume_command(newer, argv)
        == f"python recipes/mmdil.py env=pendulum gamma=0.2 resume={newer} keep_partial=true"
    )


def test_a_refused_run_removes_only_the_folder_it_left_empty(tmp_path, monkeypatch):
    """The decorator removes Hydra's run folder when nothing but Hydra's record is in it (and the empty parents below
    the launch folder), and keeps everything when the run wrote a file, in the run folder or in out_dir."""
    from hydra.core.hydra_config import HydraConfig

    from mmdil_recipes.runs import no_empty_run_dir

    def refused(cfg):
        raise ValueError("refused")

    def case(run_dir, out_dir, written=None):
        (run_dir / ".hydra").mkdir(parents=True)
        (run_dir / ".hydra" / "config.yaml").write_text("x")
        (run_dir / "job.log").write_text("")
        if written is not None:
            written.parent.mkdir(parents=True, exist_ok=True)
            written.write_text("a result")
        runtime = SimpleNamespace(runtime=SimpleNamespace(output_dir=str(run_dir), cwd=str(tmp_path)))
        monkeypatch.setattr(HydraConfig, "get", classmethod(lambda cls: runtime))
        with pytest.raises(ValueError, match="refused"):
            no_empty_run_dir(refused)({"out_dir": str(out_dir)})

    case(tmp_path / "outputs" / "mmdil" / "t1", tmp_path / "outputs" / "mmdil" / "t1")
    assert not (tmp_path / "outputs").exists()  # the run folder and its empty parents
    out = tmp_path / "outputs" / "paper_car"  # the paper recipes: Hydra's folder inside out_dir, results beside it
    case(out / "hydra", out, written=out / "iterations.csv")
    assert (out / "hydra" / ".hydra" / "config.yaml").exists() and (out / "iterations.csv").exists()
    ck = tmp_path / "outputs" / "mmdil" / "t2"
    case(ck, ck, written=ck / "checkpoint" / "pending" / "iteration_0000" / "0000000.pt")
    assert (ck / "checkpoint" / "pending" / "iteration_0000" / "0000000.pt").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("query_rate=1.5", "query_rate must be a number in (0, 1]"),
        ("query_rate=0", "query_rate must be a number in (0, 1]"),
        ("keep_partial=maybe", "keep_partial must be true or false"),
        ("logger.backend=tensorbord", "logger.backend must be csv, tensorboard, wandb"),
        ("seed=1.5", "seed must be an integer"),
        ("index.precision=float16", "index.precision must be float32 or float64"),
        ("index.method=kdtree", "index.method must be exact, nystrom or rff"),
        ("resume=no_such_dir", "holds no checkpoint"),
        ("resume=last", "resume=last: no run of 'mmdil'"),
        ("method=mmdl", "did you mean method=mmdil?"),
        ("method=hgdagger query_rate=0.2", "query_rate is for the robot-gated methods"),
        # the README's cluster command as it was: 150 frames over 16 Ray workers, refused 12 s in
        (
            "env=wheelchair_static collector=ray collector.workers=16 collector.address=auto",
            "collector.workers=16: frames_per_iteration (150) must be a multiple of it .* e.g. collector.workers=15, "
            "or frames_per_iteration=160",
        ),
        ("collector=multisync collector.workers=7", "collector.workers=7: frames_per_iteration"),
    ],
)
def test_values_the_recipe_would_refuse_late_are_refused_first(tmp_path, monkeypatch, override, message):
    from mmdil_recipes.cli import check_command_line

    monkeypatch.chdir(tmp_path)  # resume=last looks under ./outputs/
    with pytest.raises(SystemExit, match=message.replace("(", r"\(").replace(")", r"\)")):
        check_command_line(ROOT / "recipes" / "config", "mmdil", [*override.split(), "hydra.run.dir=x"])


def test_resume_last_takes_the_newest_run_of_the_same_env(tmp_path):
    """``resume=last`` used to take the newest run of the method whatever its env (and the resume then refused it
    with a 500-character line); it takes the newest of the same env (and task: Meta-World's share one id), or says
    which envs there are."""
    import json
    import os
    import time

    import yaml

    from mmdil_recipes.runs import committed_env, env_key, find_resume, run_env

    def run(name, age, fingerprint_env, config_env=None):
        ck = tmp_path / "outputs" / "mmdil" / name / "checkpoint"
        (ck / "iteration_0001").mkdir(parents=True)
        (ck / "LATEST").write_text("iteration_0001")
        (ck / "iteration_0001" / "state.json").write_text(json.dumps({"fingerprint": {"env": fingerprint_env}}))
        if config_env is not None:  # what Hydra writes beside the checkpoint of a recipe run
            (ck.parent / ".hydra").mkdir()
            (ck.parent / ".hydra" / "config.yaml").write_text(yaml.safe_dump({"env": config_env}))
        for f in [ck.parent, *ck.parent.rglob("*")]:
            os.utime(f, (time.time() - age, time.time() - age))
        return ck

    push = {"id": "mmdil/MetaWorld-v0", "task": "push-v3"}
    reach = {"id": "mmdil/MetaWorld-v0", "task": "reach-v3"}
    pendulum = run("t1", 500, "Pendulum-v1")  # no Hydra config: the commit's env id
    mw_push = run("t2", 400, "mmdil/MetaWorld-v0", push)
    panda = run("t3", 300, "PandaReach-v3")  # the fingerprint's id has no package prefix
    run("t4", 100, "mmdil/MetaWorld-v0", reach)  # the newest: another task of the same id
    outputs = tmp_path / "outputs"
    assert committed_env(pendulum) == "Pendulum-v1" and committed_env(tmp_path / "nowhere") is None
    assert run_env(mw_push) == "mmdil/MetaWorld-v0 task=push-v3" == env_key(push)
    assert find_resume("last", "mmdil", outputs, env="Pendulum-v1") == str(pendulum)
    assert find_resume("last", "mmdil", outputs, env=env_key(push)) == str(mw_push)
    assert find_resume("last", "mmdil", outputs, env=env_key({"id": "panda_gym:PandaReach-v3"})) == str(panda)
    assert find_resume("last", "mmdil", outputs) == str(outputs / "mmdil" / "t4" / "checkpoint")  # no env: newest
    with pytest.raises(ValueError, match=r"were trained on \[.*'Pendulum-v1'.*\], not 'MountainCarContinuous-v0'"):
        find_resume("last", "mmdil", outputs, env="MountainCarContinuous-v0")
    # a FIFO where LATEST should be: not read (the command-line check would block on it forever)
    fifo = tmp_path / "outputs" / "mmdil" / "t5" / "checkpoint"
    fifo.mkdir(parents=True)
    os.mkfifo(fifo / "LATEST")
    assert committed_env(fifo) is None


@pytest.mark.parametrize(
    "override, module, extra",
    [
        ("collector=ray collector.workers=2", "ray", "distributed"),
        ("logger.backend=tensorboard", "tensorboard", "loggers"),
        ("logger.backend=wandb", "wandb", "loggers"),
        ("env=mw_reach", "metaworld", "metaworld"),
        ("env=panda_reach", "panda_gym", "panda"),
    ],
)
def test_a_choice_whose_package_is_missing_names_its_extra_first(monkeypatch, override, module, extra):
    """It failed after the imports, as a Hydra traceback (Ray: 4.75 s in); now before torch is imported."""
    import importlib.util

    from mmdil_recipes.cli import check_command_line

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == module else real(name, *a))
    with pytest.raises(SystemExit, match=rf"needs {module}: pip install 'torchrl-mmdil\[{extra}\]'"):
        check_command_line(ROOT / "recipes" / "config", "mmdil", [*override.split(), "hydra.run.dir=x"])
    monkeypatch.undo()
    check_command_line(ROOT / "recipes" / "config", "mmdil", [*override.split(), "hydra.run.dir=x"])  # installed: on
