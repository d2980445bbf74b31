"""Train(D): the learners that turn the loop's labelled pairs into an expert module.

The one way to bring a policy: a learner's ``fit(data)`` is handed the labelled pairs as a TensorDict (the loop's
observation and action keys, and ``("mmdil", "iteration")``: the dataset D_i each pair joined) and returns a
TensorDictModule reading the observation and writing the action (:class:`Learner`). Any TorchRL actor with any
TorchRL loss module trains through :class:`LossLearner`; :class:`MLPLearner` (the default) is a preset of it;
:class:`EnsembleLearner` stacks bootstrap members the tensordict way; :class:`DecisionTreeLearner` is the paper's.
A ``fit(observations, actions)`` learner keeps working: the loop calls it through :class:`PairLearner`.
"""

from ..keys import ITERATION
from .data import (
    Learner,
    PairLearner,
    as_learner,
    check_data,
    check_device,
    intervention_weights,
    labelled_data,
    minibatches,
    takes_tensordict,
)
from .ensemble import EnsembleLearner, StackedExperts, member_actions
from .loss import DEFAULT_STEPS, EarlyStopping, LossLearner, TrainedActor, total_loss
from .mlp import ACTIVATIONS, MLPLearner
from .trees import DecisionTreeLearner, SklearnRegressorModule

__all__ = [
    "ACTIVATIONS",
    "DEFAULT_STEPS",
    "DecisionTreeLearner",
    "EarlyStopping",
    "EnsembleLearner",
    "ITERATION",
    "Learner",
    "LossLearner",
    "MLPLearner",
    "PairLearner",
    "SklearnRegressorModule",
    "StackedExperts",
    "TrainedActor",
    "as_learner",
    "check_data",
    "check_device",
    "intervention_weights",
    "labelled_data",
    "member_actions",
    "minibatches",
    "takes_tensordict",
    "total_loss",
]
