# The MLP trained by passes over the data: 200 of them (400 gradient steps on 300 labels, 1,400 on 1,650).
# The committed ablation results were made with it.
_target_: torchrl_mmdil.MLPLearner
num_cells: [64, 64]
epochs: 200
lr: 0.001
seed: 0
