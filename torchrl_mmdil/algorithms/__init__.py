from ..intervention import beta_schedule
from .common import InteractiveLoop, IterationRecord, evaluate, oracle_demonstrations
from .dagger import BC, DAgger, HGDAgger
from .gated import RobotGatedDAgger
from .mmdil import EXPERT_DATA, MMDIL, VARIANTS

__all__ = [
    "MMDIL",
    "RobotGatedDAgger",
    "DAgger",
    "HGDAgger",
    "BC",
    "InteractiveLoop",
    "IterationRecord",
    "beta_schedule",
    "evaluate",
    "oracle_demonstrations",
    "VARIANTS",
    "EXPERT_DATA",
]
