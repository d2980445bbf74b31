"""torchrl-mmdil: MMD imitation learning (Kim & Pineau, RSS 2013) as TorchRL components."""

from .versions import check_torch

check_torch()  # before torchrl is imported: an older torch is named here, not deep inside torchrl

# isort: split
from ._accel import fast_paths, fast_paths_enabled, set_fast_paths
from .algorithms import (
    BC,
    MMDIL,
    Aggregate,
    DAgger,
    HGDAgger,
    InteractiveLoop,
    IterationRecord,
    Mixture,
    RobotGatedDAgger,
    Update,
    evaluate,
)
from .checkpoint import Checkpoint
from .collection import PolicyChain, collect
from .distributed import RayWorkers
from .intervention import BetaSchedule, DAggerMixture, OracleGate, OracleIntervention, beta_schedule
from .keys import ALPHA, EXPERT, INTERVENED, LABELLED, LEARNER_ACTION, MMD, NOVELTY, ORACLE_ACTION, QUERIED, RISK
from .learners import (
    DecisionTreeLearner,
    EarlyStopping,
    EnsembleLearner,
    Learner,
    LossLearner,
    MLPLearner,
    SklearnRegressorModule,
    member_actions,
)
from .mmd import MMDIndex, gaussian_kernel, median_heuristic
from .modules import as_module
from .novelty import EnsembleNovelty, KNNNovelty, MemberDisagreement, MMDNovelty, NoveltyGate
from .oracle import OperatorStop, OracleError, oracle_demonstrations
from .partition import PartitionedReplayBuffer, as_pairs
from .policy import ROUTINGS, MMDMixturePolicy
from .risk import FailureRisk, failure_labels
from .threshold import QueryRateThreshold

__all__ = [
    "fast_paths",
    "fast_paths_enabled",
    "set_fast_paths",
    "Checkpoint",
    "PolicyChain",
    "collect",
    "RayWorkers",
    "MMDIndex",
    "gaussian_kernel",
    "median_heuristic",
    "PartitionedReplayBuffer",
    "as_pairs",
    "MMDMixturePolicy",
    "ROUTINGS",
    "OracleGate",
    "OracleIntervention",
    "DAggerMixture",
    "BetaSchedule",
    "OracleError",
    "OperatorStop",
    "as_module",
    "DecisionTreeLearner",
    "MLPLearner",
    "LossLearner",
    "EarlyStopping",
    "Learner",
    "EnsembleLearner",
    "member_actions",
    "SklearnRegressorModule",
    "MMDIL",
    "DAgger",
    "HGDAgger",
    "BC",
    "InteractiveLoop",
    "Update",
    "Aggregate",
    "Mixture",
    "IterationRecord",
    "beta_schedule",
    "evaluate",
    "oracle_demonstrations",
    "LEARNER_ACTION",
    "EXPERT",
    "MMD",
    "ORACLE_ACTION",
    "QUERIED",
    "INTERVENED",
    "LABELLED",
    "ALPHA",
    "QueryRateThreshold",
    "NOVELTY",
    "EnsembleNovelty",
    "KNNNovelty",
    "MemberDisagreement",
    "MMDNovelty",
    "NoveltyGate",
    "FailureRisk",
    "failure_labels",
    "RISK",
    "RobotGatedDAgger",
]
__version__ = "0.1.0"
