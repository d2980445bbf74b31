"""The recipes run end to end with tiny overrides and write what they promise."""

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from forkserver import ForkServer

ROOT = Path(__file__).resolve().parents[1]
#: the recipes run as fresh processes, forked from one that has imported torch & co. once (tests/forkserver.py)
SCRIPTS = ForkServer()


@pytest.fixture(scope="module", autouse=True)
def _close_the_fork_server():
    yield
    SCRIPTS.close()


def run(script, tmp_path, *overrides):
    out = tmp_path / script.replace(".py", "")
    cmd = [sys.executable, str(ROOT / "recipes" / script), f"out_dir={out}", f"hydra.run.dir={out}/hydra", *overrides]
    proc = SCRIPTS.run(cmd, tmp_path, 600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout


def header(path):
    with open(path) as f:
        return next(csv.reader(f)), sum(1 for _ in f)


# a smoke-test table in the style of TorchRL's test_sota.py: every method, logger backend and oracle the
# recipes advertise, with tiny overrides; (script, overrides, csv written, where the logger writes)
SMOKE = {
    "mmdil": ("mmdil.py", [], "mmdil.csv", "logs/mmdil/scalars/test_reward_mean.csv"),
    "mmdil_paper": ("mmdil.py", ["method=mmdil_paper"], "mmdil_paper.csv", "logs/mmdil_paper/scalars/labels.csv"),
    "hgdagger": ("mmdil.py", ["method=hgdagger"], "hgdagger.csv", "logs/hgdagger/scalars/labels.csv"),
    "bc": ("mmdil.py", ["method=bc"], "bc.csv", "logs/bc/scalars/labels.csv"),
    "dagger": ("dagger.py", ["beta_schedule=0.5"], "dagger.csv", "logs/dagger/scalars/test_reward_mean.csv"),
    "tensorboard": ("mmdil.py", ["logger.backend=tensorboard"], "mmdil.csv", "logs/mmdil/events.out.tfevents.*"),
    "wandb": ("mmdil.py", ["logger.backend=wandb"], "mmdil.csv", "logs/wandb/offline-run-*/run-*.wandb"),
    "no_logger": ("mmdil.py", ["logger.backend="], "mmdil.csv", None),
    "multisync": ("mmdil.py", ["collector=multisync"], "mmdil.csv", "logs/mmdil/scalars/labels.csv"),
    "query_rate": ("mmdil.py", ["query_rate=0.2"], "mmdil.csv", "logs/mmdil/scalars/burden/alpha.csv"),
    "gated_knn": (
        "mmdil.py",
        ["method=gated_knn", "query_rate=0.2"],
        "gated_knn.csv",
        "logs/gated_knn/scalars/labels.csv",
    ),
    # a task no one here wrote: Meta-World with its own scripted expert, the success rate as the test
    "metaworld": (
        "mmdil.py",
        ["env=mw_reach", "env.frames_per_iteration=30", "env.max_steps=40", "query_rate=0.2"],
        "mmdil.csv",
        "logs/mmdil/scalars/test_success_rate.csv",
    ),
}


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in ("tensorboard", "wandb") else n for n in SMOKE]
)
def test_recipe_smoke(tmp_path, name):
    script, overrides, csv_name, logged = SMOKE[name]
    out, stdout = run(script, tmp_path, "iterations=2", "test_episodes=2", *overrides)
    cols, n = header(out / csv_name)
    for c in (
        "iteration",
        "queries",
        "labels",
        "interventions",
        "cumulative_labels",
        "test_reward_mean",
        "test_reward_std",
    ):
        assert c in cols
    assert n == 3  # iterations 0, 1, 2
    if logged is None:
        assert not (out / "logs").exists()
    else:
        assert list(out.glob(logged)), f"{logged} not written under {out}"


def test_the_env_group_sets_iterations_and_the_test(tmp_path):
    # the wheelchair's own iterations and test protocol: assisted runs, reported as the intervention ratio
    out, _ = run(
        "dagger.py",
        tmp_path,
        "env=wheelchair_static",
        "env.iterations=1",
        "env.test_episodes=1",
        "env.frames_per_iteration=40",
        "env.demo_frames=40",
        "env.max_steps=60",
        "logger.backend=",
    )
    cols, n = header(out / "dagger.csv")
    assert n == 2 and "intervention_ratio_mean" in cols and "test_reward_mean" not in cols
    with open(out / "dagger.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(0 <= float(r["intervention_ratio_mean"]) <= 1 for r in rows)


def test_refused_runs_say_why_and_leave_no_folder_behind(tmp_path):
    """Arguments refused inside the recipe (past the command-line check, tests/test_cli.py): the message says what is
    wrong, the oracle is asked nothing, and the run leaves nothing under ./outputs/ (Hydra's run folder, made before
    the recipe ran, is removed). The wheelchair's test-time rule is checked before training (it was found after)."""
    for override, message in (
        ("index.bandwidth=-1", "bandwidth must be None or a number in"),
        ("env=wheelchair_static danger.horizon_s=0", "horizon_s must be > 0"),
    ):
        cmd = [sys.executable, str(ROOT / "recipes" / "mmdil.py"), *override.split()]
        proc = SCRIPTS.run(cmd, tmp_path, 300)
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
        assert not (tmp_path / "outputs").exists(), list((tmp_path / "outputs").rglob("*"))
        assert "MMD-IL (default):" not in proc.stderr  # no iteration started: the oracle was asked nothing


@pytest.mark.slow  # (Ray collection itself: tests/test_ray.py)
def test_collector_ray_gives_the_multisync_run(tmp_path):
    # Ray workers (a local Ray instance started by the run) seeded as the MultiSyncCollector's processes
    pytest.importorskip("ray")
    runs = {}
    for kind in ("multisync", "ray"):
        (tmp_path / kind).mkdir()
        out, stdout = run(
            "mmdil.py", tmp_path / kind, "iterations=2", "test_episodes=2", f"collector={kind}", "logger.backend="
        )
        runs[kind] = (out / "mmdil.csv").read_text()
    assert runs["ray"] == runs["multisync"]
    assert "policy=_Slot" not in stdout  # Ray printed each worker's multi-line collector repr (39 lines a run)


def test_teleop_then_an_interactive_session(tmp_path):
    # a scripted "person" drives the real window (SDL's dummy driver): demonstration, then MMD-IL with oracle=human
    import os

    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy"}
    demo = tmp_path / "demo"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "teleop.py"),
        f"out={demo}",
        "frames=40",
        "human.input=scripted",
        "human.realtime=false",
        f"hydra.run.dir={tmp_path}/t",
    ]
    proc = SCRIPTS.run(cmd, tmp_path, 600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    from tensordict import TensorDict

    d = TensorDict.load_memmap(demo)
    assert d.shape == (40,) and d["action"].shape == (40, 2) and d["observation"].shape == (40, 4)
    out = tmp_path / "session"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "mmdil.py"),
        "oracle=human",
        "human.input=scripted",
        "human.realtime=false",
        f"demonstrations={demo}",
        "iterations=1",
        "test_episodes=2",
        "alpha=0.3",
        f"out_dir={out}",
        f"hydra.run.dir={out}/hydra",
    ]
    proc = SCRIPTS.run(cmd, tmp_path, 600, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "mmdil.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["labels"] == "40"  # D_0 is the recorded demonstration, not a new oracle run


def test_paper_car_recipe(tmp_path):
    """The README's first command, ``python recipes/paper_car.py preset=smoke``, as written (only the output folder
    moved): the whole protocol, small."""
    out, stdout = run("paper_car.py", tmp_path, "preset=smoke")
    for f in ("iterations.csv", "depth.csv", "oracle.csv", "claims.md"):
        assert (out / f).stat().st_size > 0
    for f in ("fig1_reward.png", "fig2_labels.png", "fig3_depth.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cols, n = header(out / "iterations.csv")
    assert {"method", "alpha", "seed", "iteration", "labels", "test_reward_mean"} <= set(cols)
    assert n == 2 * 3 * 6  # 2 seeds x (MMD-IL paper a=0.3, MMD-IL default a=0.3, DAgger) x iterations 0..5
    assert header(out / "depth.csv")[1] == 2 * 2 * 2 * 6  # 2 seeds x depths 3, 7 x (MMD-IL, DAgger) x iterations 0..5
    assert (out / "claims.md").read_text().startswith("2 seeds, 5 test episodes")
    assert "(4) MMD-IL with depth-3" in (out / "claims.md").read_text()
    assert (
        json.loads((out / "versions.json").read_text())["torch"] == torch.__version__
    )  # what the results were made with


def test_paper_comparison_does_not_depend_on_workers_or_backend():
    import functools

    from torchrl.envs import GymEnv, SerialEnv

    import mmdil_envs
    from mmdil_recipes.paper import paper_comparison
    from torchrl_mmdil import DecisionTreeLearner

    def go(workers, backend="fork"):
        test_env = lambda: SerialEnv(2, functools.partial(GymEnv, "mmdil/CarPedal-v0", velocity_noise_std=0.1))  # noqa: E731
        return paper_comparison(
            lambda: GymEnv("mmdil/CarPedal-v0"),
            test_env,
            mmdil_envs.car_oracle,
            lambda d: DecisionTreeLearner(max_depth=d),
            seeds=[0, 1],
            alphas=[0.3],
            iterations=2,
            frames_per_iteration=100,
            gamma=0.1,
            test_episodes=2,
            depth_sweep=[2],
            depth_iterations=1,
            workers=workers,
            backend=backend,
            progress=False,
        )

    one = go(1)
    assert len(one["iterations"]) == 2 * 2 * 3
    # forked processes; joblib's loky processes and Ray workers, which get the context with each job
    for other in (go(2), go(2, "joblib"), go(2, "ray")):
        assert one["iterations"] == other["iterations"] and one["depth"] == other["depth"]
        assert one["oracle"] == other["oracle"]


@pytest.mark.parametrize("script,env", [("mmdil.py", "wheelchair_static"), ("dagger.py", "wheelchair_pedestrian")])
def test_single_method_recipes_on_the_wheelchair(tmp_path, script, env):
    out, stdout = run(script, tmp_path, f"env={env}", "iterations=1", "test_episodes=1", "env.frames_per_iteration=60")
    cols, n = header(out / script.replace(".py", ".csv"))
    assert {"iteration", "labels", "interventions", "intervention_ratio_mean"} <= set(cols)  # the env's test: assisted
    assert n == 2  # iterations 0, 1


def test_paper_wheelchair_recipe(tmp_path):
    out, stdout = run(
        "paper_wheelchair.py",
        tmp_path,
        "iterations=1",
        "test_runs=1",
        "workers=1",
        "seeds=1",
        "trajectory_iterations=[0,1]",
    )
    for f in (
        "fig5_static_ratio.png",
        "fig6_static_paths.png",
        "fig7_pedestrian_paths.png",
        "fig8_pedestrian_ratio.png",
    ):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    cols, n = header(out / "iterations.csv")
    assert {
        "variant",
        "method",
        "iteration",
        "intervention_ratio_mean",
        "intervention_ratio_std",
        "train_collision",
        "train_out_of_track",
    } <= set(cols)
    assert n == 2 * 3 * 2  # (static, pedestrian) x (MMD-IL paper, MMD-IL default, DAgger) x iterations 0..1
    with open(out / "iterations.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(0.0 <= float(r["intervention_ratio_mean"]) <= 1.0 for r in rows)
    # iteration 0 is the same policy (trained on the one demonstration) for both methods
    it0 = {(r["variant"], r["method"]): r["intervention_ratio_mean"] for r in rows if r["iteration"] == "0"}
    assert it0[("static", "mmdil")] == it0[("static", "dagger")] == it0[("static", "mmdil_paper")]
    table = (out / "safety.md").read_text()
    assert "| static | MMD-IL (paper) |" in table and "| static | MMD-IL (default) |" in table
    # the claims table: written by the recipe, and the same from the CSV alone
    claims = (out / "claims.md").read_text()
    assert "MMD-IL needs far fewer oracle labels" in claims
    proc = SCRIPTS.run([sys.executable, str(ROOT / "benchmarks" / "wheelchair_claims.py"), str(out)], ROOT, 120)
    assert proc.returncode == 0 and (out / "claims.md").read_text() == claims
    assert "| pedestrian | DAgger |" in table


def test_mmdil_recipe_interrupted_says_how_to_resume_and_resume_last_continues_it(tmp_path):
    """A real Ctrl-C (SIGINT) in the middle of a recipe run: the error names where the labels are and the command
    that continues the run; ``resume=last keep_partial=true`` continues it (the committed iterations' labels as
    they were, the interrupted one's kept), leaves no pending labels, and other arguments are refused."""
    import shlex
    import signal
    import time

    args = ["iterations=12", "test_episodes=2", "env=pendulum", "env.frames_per_iteration=50"]
    cmd = [sys.executable, str(ROOT / "recipes" / "mmdil.py"), *args]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not list(tmp_path.glob("outputs/mmdil/*/checkpoint/pending/iteration_0003/*.pt")):
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before it could be interrupted"
            time.sleep(0.02)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    assert proc.returncode != 0 and "KeyboardInterrupt" in err
    (ckpt,) = tmp_path.glob("outputs/mmdil/*/checkpoint")
    assert "label chunks (one file per oracle answer) given in iteration" in err and str(ckpt / "pending") in err
    printed = next(line for line in err.splitlines() if line.startswith("to resume: "))
    assert shlex.split(printed.split("  (resume=last", 1)[0])[2:] == [
        "python",
        cmd[1],
        *args,
        f"resume={ckpt}",
        "keep_partial=true",
    ]
    committed = int((ckpt / "LATEST").read_text().split("_")[1])
    assert 2 <= committed < 12
    in_flight = len(list((ckpt / "pending" / f"iteration_{committed + 1:04d}").glob("*.pt")))  # one row each
    done = SCRIPTS.run([*cmd, "resume=last", "keep_partial=true"], tmp_path, 600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert f"resuming {ckpt.relative_to(tmp_path)}" in done.stdout or f"resuming {ckpt}" in done.stdout
    assert (ckpt / "LATEST").read_text() == "iteration_0012"
    assert not list((ckpt / "pending").iterdir())  # every pending label absorbed, none left behind
    (out2,) = [d for d in tmp_path.glob("outputs/mmdil/*") if d != ckpt.parent]
    cols, n = header(out2 / "mmdil.csv")
    assert n == 13
    with open(out2 / "mmdil.csv") as f:
        rows = list(csv.DictReader(f))
    assert int(rows[committed + 1]["labels"]) == in_flight  # the interrupted iteration: its labels kept, no more
    bad = SCRIPTS.run([*cmd, "gamma=0.9", f"resume={ckpt}"], tmp_path, 600)
    assert bad.returncode != 0 and "gamma" in bad.stderr


def test_joblib_and_ray_sweeps_equal_the_sequential_one(tmp_path):
    # the same grid as a Hydra multirun, jobs in parallel (joblib; Ray) and one after another (basic);
    # the runs' CSVs are identical, and the aggregation step reads them into one table
    grid = ["method=mmdil,dagger", "seed=3", "iterations=1", "test_episodes=2", "env.frames_per_iteration=50"]
    outs = {}
    launch = {
        "joblib": ["hydra.launcher.n_jobs=2"],
        "basic": [],
        "ray": ["+hydra.launcher.ray.init.num_cpus=2"],
    }  # hydra-ray-launcher: a local Ray instance
    if not os.environ.get("MMDIL_SLOW"):  # the Ray launcher with the slow tests (a Ray start costs half a minute)
        del launch["ray"]
    for launcher, extra in launch.items():
        sweep = tmp_path / launcher
        cmd = [
            sys.executable,
            str(ROOT / "recipes" / "mmdil.py"),
            "--multirun",
            f"hydra/launcher={launcher}",
            f"hydra.sweep.dir={sweep}",
            *grid,
            *extra,
        ]
        proc = SCRIPTS.run(cmd, tmp_path, 600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs[launcher] = sweep
    for job, name in ((0, "mmdil.csv"), (1, "dagger.csv")):
        for launcher in set(launch) - {"basic"}:
            assert (outs[launcher] / str(job) / name).read_bytes() == (outs["basic"] / str(job) / name).read_bytes()
    proc = SCRIPTS.run(
        [sys.executable, str(ROOT / "benchmarks" / "aggregate_sweep.py"), str(outs["joblib"])], ROOT, 300
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (outs["joblib"] / "summary.md").read_text()
    assert "| mmdil/CarPedal-v0 | mmdil |" in table and "| mmdil/CarPedal-v0 | dagger |" in table
    cols, n = header(outs["joblib"] / "iterations.csv")
    assert {"env", "method", "seed", "job", "cumulative_labels"} <= set(cols) and n == 2 * 2


def _two_iterations(job):
    from mmdil_recipes import experiment

    experiment.iteration_done()
    experiment.iteration_done()
    return job, experiment._ITERATIONS.value


@pytest.mark.parametrize("workers", [1, 2])
def test_map_jobs_keeps_order_and_counts_the_iterations_inside_runs(workers):
    from mmdil_recipes.experiment import map_jobs

    out = map_jobs(_two_iterations, list(range(6)), workers=workers, progress=False)
    assert [j for j, _ in out] == list(range(6))  # job order, whatever finished first
    assert max(n for _, n in out) == 12  # one counter shared by the forked workers
    with pytest.raises(ValueError, match="backend"):
        map_jobs(_two_iterations, [0], backend="dask")


def test_panda_reach_recipe_runs_repeat_exactly(tmp_path):
    # panda-gym draws fresh entropy at every unseeded reset; the env group seeds every reset (seed_every_reset)
    pytest.importorskip("panda_gym")
    runs = []
    for k in range(2):
        (tmp_path / str(k)).mkdir()
        out, _ = run(
            "mmdil.py", tmp_path / str(k), "env=panda_reach", "iterations=2", "env.test_episodes=3", "logger.backend="
        )
        runs.append((out / "mmdil.csv").read_text())
    assert runs[0] == runs[1] and "test_success_rate" in runs[0].splitlines()[0]


ENV_CONFIGS = sorted(p.stem for p in (ROOT / "recipes" / "config" / "env").glob("*.yaml") if p.stem != "metaworld")


@pytest.mark.parametrize("env_name", ENV_CONFIGS)
def test_every_env_config_can_keep_a_session_log(env_name):
    """``record_steps=true`` on every env config: each flag the recipe counts gets a column of its own, the log's
    own columns are left as they are (the wheelchair's ``cut`` flag took the log's ``cut`` and was refused, on
    exactly the tasks a person drives)."""
    from omegaconf import OmegaConf

    from mmdil_recipes.cli import compose_config
    from mmdil_recipes.wiring import make_env
    from torchrl_mmdil.session import COLUMNS, check_loggable, flag_column, session_rows

    if env_name.startswith("mw_"):
        pytest.importorskip("metaworld")
    if env_name == "panda_reach":
        pytest.importorskip("panda_gym")
    cfg = OmegaConf.create(compose_config(ROOT / "recipes" / "config", "mmdil", [f"env={env_name}"]))
    safety_keys = [k for k in cfg.env.get("info_keys", []) if k not in ("success", "is_success")]  # as the recipe
    env = make_env(cfg.env, "mmdil")
    try:
        check_loggable(env, tuple(safety_keys))
        batch = env.rollout(5, break_when_any_done=False)
    finally:
        env.close()
    rows = session_rows(batch, 1, 0, flag_keys=tuple(safety_keys))
    assert set(COLUMNS) - {"success"} <= set(rows.keys())
    assert torch.equal(rows["cut"], torch.tensor([False] * 4 + [True]) & ~rows["done"])  # the iteration's end
    for key in safety_keys:
        assert torch.equal(rows[flag_column(key)], batch["next", key].reshape(-1).bool()), key
    if "cut" in safety_keys:
        assert flag_column("cut") == "env_cut"


def test_the_wheelchair_recipe_keeps_a_session_log(tmp_path):
    from torchrl_mmdil.session import read_session

    out, _ = run("mmdil.py", tmp_path, "env=wheelchair_static", "record_steps=true", "iterations=1",
                 "env.frames_per_iteration=40", "env.demo_frames=40", "test_episodes=1", "env.max_steps=40",
                 "logger.backend=")  # fmt: skip
    rows = read_session(out / "checkpoint")
    assert {"env_cut", "collision", "out_of_track", "cut"} <= set(rows.keys()) and rows.shape[0] == 80


def test_a_ctrl_c_while_testing_says_where_the_training_is_and_how_to_test_again(tmp_path):
    """Every iteration committed, then a Ctrl-C in the tests: two lines (no traceback), the training counts written
    to the CSV, and the printed command tests again without asking the oracle anything."""
    import shlex
    import signal
    import time

    args = ["iterations=1", "test_episodes=200", "env=pendulum", "env.frames_per_iteration=50", "logger.backend="]
    cmd = [sys.executable, str(ROOT / "recipes" / "mmdil.py"), *args]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not any(p.read_text() == "iteration_0001" for p in tmp_path.glob("outputs/mmdil/*/checkpoint/LATEST")):
            assert proc.poll() is None and time.monotonic() < deadline, "the run ended before its tests"
            time.sleep(0.02)
        time.sleep(1.0)  # the commit's last steps done: the tests run
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=300)
    finally:
        proc.kill()
    (ckpt,) = tmp_path.glob("outputs/mmdil/*/checkpoint")
    assert proc.returncode == 130 and "Traceback" not in err, err[-3000:]
    assert f"Ctrl-C while testing: every iteration is committed in {ckpt}" in err
    printed = next(line for line in err.splitlines() if line.startswith("to test again: "))
    assert f"resume={ckpt}" in printed
    cols, n = header(ckpt.parent / "mmdil.csv")
    assert n == 2 and "labels" in cols and "test_reward_mean" not in cols
    # the printed command, run as printed (test_episodes=2 to keep it short): the tests, nothing trained
    again = shlex.split(printed[len("to test again: ") :].split("  (", 1)[0])
    again = [sys.executable, *[a if not a.startswith("test_episodes=") else "test_episodes=2" for a in again[1:]]]
    done = SCRIPTS.run(again, tmp_path, 600)
    assert done.returncode == 0 and f"resuming {ckpt}" in done.stdout, done.stderr[-3000:]
    (tested,) = [d for d in tmp_path.glob("outputs/mmdil/*") if d != ckpt.parent]
    cols, n = header(tested / "mmdil.csv")
    assert n == 2 and "test_reward_mean" in cols
    assert (ckpt / "LATEST").read_text() == "iteration_0001"  # nothing more committed
