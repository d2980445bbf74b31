from .common import IterationRecord, evaluate, oracle_demonstrations
from .dagger import DAgger, beta_schedule
from .mmdil import MMDIL

__all__ = ["MMDIL", "DAgger", "IterationRecord", "beta_schedule", "evaluate", "oracle_demonstrations"]
