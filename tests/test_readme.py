"""The README's TorchRL-loop example runs as written."""

import re
from pathlib import Path


def _run_first_block_after(heading: str) -> dict:
    """Runs the first python block of README.md after ``heading``; returns its namespace."""
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split(heading, 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    return namespace


def test_readme_loop_example_runs(capsys):
    namespace = _run_first_block_after("## In your own TorchRL loop")
    out = [line for line in capsys.readouterr().out.splitlines() if re.match(r"^\d+ queries", line)]
    assert len(out) == 5 and out[-1].startswith("5 queries")
    policy, buffer = namespace["policy"], namespace["buffer"]
    assert policy.num_experts == len(buffer) == buffer.index.num_partitions


def test_readme_learner_example_runs(capsys):
    namespace = _run_first_block_after("### Learners: `MLPLearner`, `EnsembleLearner`")
    lines = capsys.readouterr().out.splitlines()
    assert "torch.Size([5, 7, 2])" in lines
    records = namespace["records"]
    assert len(records) == 4 and records[0].fit_s > 0
    assert type(namespace["algo"].intervention.novelty).__name__ == "MemberDisagreement"
