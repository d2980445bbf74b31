from .common import InteractiveLoop
from .dagger import BC, DAgger, HGDAgger
from .evaluation import evaluate
from .gated import RobotGatedDAgger
from .mmdil import EXPERT_DATA, MMDIL, VARIANTS
from .records import IterationRecord

__all__ = [
    "MMDIL",
    "RobotGatedDAgger",
    "DAgger",
    "HGDAgger",
    "BC",
    "InteractiveLoop",
    "IterationRecord",
    "evaluate",
    "VARIANTS",
    "EXPERT_DATA",
]
