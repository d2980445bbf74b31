# python benchmarks/label_efficiency.py --config-name label_efficiency_small_data
# The MLP learner's default at small label counts: the pendulum (the benchmark's task and oracle; MMD-IL ends
# with fewer than 400 labels there) with MMD-IL (default), HG-DAgger and BC, three MLP settings, 3 seeds:
#   mlp        the default: a fixed 2,000 gradient steps per fit
#   mlp_early  at most 2,000 steps, held-out labels choosing how many (EarlyStopping(): 20 % held out, >= 200)
#   mlp_e100   the earlier setting: 100 epochs, lr 3e-3, batches of 128 (about 200 steps at 200-400 labels)
# Read 'metric @ 200 labels' and '@ 400 labels' of summary.md. Results: benchmarks/results/small_data.
defaults:
  - label_efficiency
  - _self_

task_names: [pendulum]
methods: [mmdil, hgdagger, bc]
learners:
  mlp_early: {_target_: torchrl_mmdil.MLPLearner, num_cells: [64, 64], steps: 2000, lr: 0.001, seed: 0, early_stopping: {holdout: 0.2}}
  mlp_e100: {_target_: torchrl_mmdil.MLPLearner, num_cells: [64, 64], epochs: 100, lr: 0.003, batch_size: 128, seed: 0}
learner_names: [mlp, mlp_early, mlp_e100]
seeds: 3
out_dir: outputs/label_efficiency_small_data   # the committed results: out_dir=benchmarks/results/small_data
