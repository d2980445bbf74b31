# python benchmarks/label_efficiency.py --config-name label_efficiency_steps
# The classic benchmark's MLP half with the step-budget MLP (MLPLearner's defaults: 64 x 64, 2,000 gradient steps
# per fit), for the methods the r = 0.2 target turns on: MMD-IL (default) at r = 0.2, the best robot-gated peer
# of the main run (the bootstrap-ensemble gate) and ThriftyDAgger's ensemble policy. Made before the main run
# (label_efficiency) had the step-budget MLP too; only its ensemble policy is not in the main run.
defaults:
  - label_efficiency
  - override learner@learners.mlp: mlp
  - _self_

learner_names: [mlp]
methods: ["mmdil@0.2", "gated_ensemble@0.2", "gated_ensemble_policy@0.2"]
out_dir: outputs/label_efficiency_steps   # the committed results: out_dir=benchmarks/results/label_efficiency_steps
