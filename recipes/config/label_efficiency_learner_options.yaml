# python benchmarks/label_efficiency.py --config-name label_efficiency_learner_options
# The MLP learner's options, each on vs off: HG-DAgger (the oracle's take-overs on the learner's states) on every
# task of both benchmarks with the default MLP warm-started across iterations, and with the take-overs weighted
# as much as the demonstration (IWR's balance). "Off" is the default MLP's HG-DAgger rows of
# --config-name label_efficiency_learners (the same seeds). Results: benchmarks/results/learner_options.
defaults:
  - label_efficiency_learners
  - _self_

methods: [hgdagger]
learners:
  mlp_warm: {_target_: torchrl_mmdil.MLPLearner, num_cells: [64, 64], steps: 2000, lr: 0.001, seed: 0, warm_start: true}
  mlp_balanced: {_target_: torchrl_mmdil.MLPLearner, num_cells: [64, 64], steps: 2000, lr: 0.001, seed: 0, intervention_weight: balanced}
learner_names: [mlp_warm, mlp_balanced]
out_dir: outputs/label_efficiency_learner_options   # the committed results: out_dir=benchmarks/results/learner_options
