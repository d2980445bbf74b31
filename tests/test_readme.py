"""Every python block of the README runs as written, each on its own (a fresh namespace: none continues another)."""

import re
import warnings
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks() -> list[tuple[str, str]]:
    """``(the heading above it, its code)`` for every python block of the README, in order."""
    out, heading = [], ""
    for part in re.split(r"(```python\n.*?```)", README.read_text(), flags=re.S):
        if part.startswith("```python"):
            out.append((heading, part[len("```python\n") : -3]))
        else:
            headings = re.findall(r"^#+ (.+)$", part, re.M)
            heading = headings[-1] if headings else heading
    return out


BLOCKS = _blocks()
#: the one change the test makes: the learner example's 2,000 gradient steps as 50 (what it prints is the same)
SMALLER = {"steps=2000": "steps=50"}


def _check_loop_example(ns, out):
    lines = [line for line in out.splitlines() if re.match(r"^\d+ queries", line)]
    assert len(lines) == 5 and lines[-1].startswith("5 queries")
    assert ns["policy"].num_experts == len(ns["buffer"]) == ns["buffer"].index.num_partitions


def _check_composed(ns, out):
    """The loop composed by hand gives MMDIL's records, and BC (no gate) labels every step."""
    from torchrl.envs import GymEnv

    from torchrl_mmdil import MMDIL

    env = GymEnv("mmdil/CarPedal-v0", velocity_noise_std=0.1, gain_noise=0.1)
    want = MMDIL(env, ns["oracle"], ns["learner"], alpha=0.3, gamma=0.1, frames_per_iteration=100, progress=False)
    assert [r.as_dict() for r in ns["records"]] == [r.as_dict() for r in want.train(3)]
    assert "BC labels [100, 100, 100, 100]" in out


def _check_query_rate(ns, out):
    records = ns["records"]
    assert len(records) == 11 and 0 < records[-1].burden()["queries"] < 100  # asked at about 1 step in 10
    assert records[-1].cumulative_labels > records[0].cumulative_labels  # the noisy car: corrections after D_0
    assert "'query_rate': 0.1" in out and ns["peer"].intervention is not None


def _check_risk(ns, out):
    records = ns["records"]
    assert len(records) == 3 and records[-1].cumulative_labels > records[0].cumulative_labels


def _check_learner(ns, out):
    assert "torch.Size([5, 7, 2])" in out.splitlines()
    records = ns["records"]
    assert len(records) == 3 and records[0].fit_s > 0 and sum(r.labels for r in records[1:]) > 0
    assert type(ns["algo"].intervention.novelty).__name__ == "MemberDisagreement"
    assert type(ns["actor"]).__name__ == "ProbabilisticActor"  # a TorchRL actor of the user's, trained as given


def _check_session(ns, out):
    steps, records = ns["steps"], ns["records"]
    from torchrl_mmdil.lerobot_format import read_lerobot

    assert steps.shape[0] == 400 and len(ns["buffer"]) == 400 and ns["minari_dataset"].total_steps == 400
    assert read_lerobot(ns["lerobot_dir"]).shape[0] == 400 and ns["lerobot_dir"].name == "car"
    assert f"the oracle drove {int(steps['intervened'].sum())} of 400 steps" in out
    assert records[0].labels == int(steps["labelled"].sum())  # D_0 = the first session's labels


def _check_ray(ns, out):
    assert ns["algo"].workers == 16  # built; Ray itself starts at train()


CHECKS = {
    "In your own TorchRL loop": (_check_loop_example, _check_composed),
    "Ask the oracle at a rate you choose: `query_rate=`": (_check_query_rate, _check_risk),
    "Learners: bring your TorchRL actor and loss": _check_learner,
    "Collection over worker processes and Ray workers": _check_ray,
    "Your data, elsewhere": _check_session,
}


def _cases():
    seen: dict[str, int] = {}
    for heading, code in BLOCKS:
        n = seen[heading] = seen.get(heading, -1) + 1
        yield pytest.param(heading, n, code, id=f"{heading[:30]}-{n}")


def test_every_python_block_has_its_check():
    assert len(BLOCKS) == 7 and {h for h, _ in BLOCKS} == set(CHECKS)


@pytest.mark.parametrize("heading, n, code", list(_cases()))
def test_readme_block_runs_as_written(capsys, heading, n, code):
    for a, b in SMALLER.items():
        code = code.replace(a, b)
    namespace: dict = {"__name__": "readme"}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(compile(code, "README.md", "exec"), namespace)
    # quiet: no warning a user could not act on (torchrl's own deprecations of its internals aside)
    loud = [f"{w.category.__name__}: {w.message}" for w in caught if not issubclass(w.category, DeprecationWarning)]
    assert not loud, loud
    check = CHECKS[heading]
    check = check[n] if isinstance(check, tuple) else check
    check(namespace, capsys.readouterr().out)
