from .dagger import BC, DAgger, HGDAgger
from .evaluation import evaluate
from .gated import RobotGatedDAgger
from .loop import InteractiveLoop
from .mmdil import MMDIL, VARIANTS
from .records import IterationRecord
from .updates import EXPERT_DATA, Aggregate, Mixture, Update

__all__ = [
    "MMDIL",
    "RobotGatedDAgger",
    "DAgger",
    "HGDAgger",
    "BC",
    "InteractiveLoop",
    "Update",
    "Aggregate",
    "Mixture",
    "IterationRecord",
    "evaluate",
    "VARIANTS",
    "EXPERT_DATA",
]
