"""SIGKILL at the K-th file-system operation of a checkpointed run, then resume (tests/fault_injection.py):
a sample of K's in every run of the suite, every K when MMDIL_SLOW=1 (about 500 kill points, an hour or more)."""

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_injection  # noqa: E402


@pytest.mark.parametrize("loop, sample", [("alpha", 12), ("rate", 6), ("gated", 6), ("steps", 8)])
def test_killed_at_sampled_file_operations_resumes_as_if_never_killed(tmp_path, loop, sample):
    # a quarter of the kill points (at least 2, both keep_partial settings) while D_0 is driven; the runs are forked
    # from one process, so the time 4 points took before buys 12, and the loops at a query rate
    cases, failures = fault_injection.sweep(tmp_path, sample=sample, seed=0, loop=loop)
    assert cases == sample and not failures, "\n".join(failures)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("MMDIL_SLOW"), reason="the full sweep: set MMDIL_SLOW=1")
@pytest.mark.parametrize("loop", fault_injection.LOOPS)
def test_killed_at_every_file_operation_resumes(tmp_path, loop):
    cases, failures = fault_injection.sweep(tmp_path, loop=loop)
    assert cases > 100 and not failures, "\n".join(failures)
