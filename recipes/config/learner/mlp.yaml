_target_: torchrl_mmdil.MLPLearner
num_cells: [64, 64]
epochs: 200
lr: 0.001
seed: 0
