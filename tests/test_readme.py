"""The README's TorchRL-loop example runs as written."""

import re
from pathlib import Path


def test_readme_loop_example_runs(capsys):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## In your own TorchRL loop", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    out = [line for line in capsys.readouterr().out.splitlines() if re.match(r"^\d+ queries", line)]
    assert len(out) == 5 and out[-1].startswith("5 queries")
    policy, buffer = namespace["policy"], namespace["buffer"]
    assert policy.num_experts == len(buffer) == buffer.index.num_partitions


def test_readme_learner_example_runs(capsys):
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("### Learners: `MLPLearner`, `EnsembleLearner`", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    lines = capsys.readouterr().out.splitlines()
    assert "torch.Size([5, 7, 2])" in lines
    records = namespace["records"]
    assert len(records) == 4 and records[0].fit_s > 0
    assert type(namespace["algo"].intervention.novelty).__name__ == "MemberDisagreement"
