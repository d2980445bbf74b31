# An MLP trained for a fixed number of gradient steps whatever the number of labels (MLPLearner's defaults; held-out
# early stopping instead: early_stopping: {holdout: 0.2}, measured worse on the pendulum, label_efficiency_small_data).
_target_: torchrl_mmdil.MLPLearner
num_cells: [64, 64]
steps: 2000
lr: 0.001
seed: 0
