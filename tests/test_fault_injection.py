"""SIGKILL at the K-th file-system operation of a checkpointed run, then resume (tests/fault_injection.py):
a sample of K's in every run of the suite, every K when MMDIL_SLOW=1 (about 500 kill points, an hour or more)."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_injection  # noqa: E402


def test_killed_at_sampled_file_operations_resumes_as_if_never_killed(tmp_path):
    # 12 kill points (4 before the runs were forked from one process: the same time bought 3 times the cases)
    cases, failures = fault_injection.sweep(tmp_path, sample=12, seed=0)
    assert cases == 12 and not failures, "\n".join(failures)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("MMDIL_SLOW"), reason="the full sweep: set MMDIL_SLOW=1")
def test_killed_at_every_file_operation_resumes(tmp_path):
    cases, failures = fault_injection.sweep(tmp_path)
    assert cases > 100 and not failures, "\n".join(failures)
