from .common import InteractiveLoop, IterationRecord, evaluate, oracle_demonstrations
from .dagger import BC, DAgger, HGDAgger, beta_schedule
from .mmdil import EXPERT_DATA, MMDIL, VARIANTS

__all__ = ["MMDIL", "DAgger", "HGDAgger", "BC", "InteractiveLoop", "IterationRecord", "beta_schedule", "evaluate",
           "oracle_demonstrations", "VARIANTS", "EXPERT_DATA"]
