# An MLP trained for at most 2,000 gradient steps whatever the number of labels, held-out labels choosing how
# many (MLPLearner's defaults: EarlyStopping(), 20 % held out, at least 200 steps, the final fit on every label).
_target_: torchrl_mmdil.MLPLearner
num_cells: [64, 64]
steps: 2000
lr: 0.001
seed: 0
