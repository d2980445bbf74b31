# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_panda
# ThriftyDAgger's risk half on panda-gym's PandaReach-v3 (the [panda] extra), at equal oracle attention: the
# ensemble-policy and k-NN gates at r = 0.2, each with and without a FailureRisk on "an episode ending without
# success" (panda has no failure flag) allowed up to 5 of the 20 % of steps (horizon 20 steps), against
# HG-DAgger, which watches every step. Trees and the step-budget MLP, 3 seeds.
defaults:
  - label_efficiency_attention
  - env@tasks.panda_reach: panda_reach
  - override learner@learners.mlp: mlp   # the step-budget MLP (MLPLearner's defaults)
  - _self_

task_names: [panda_reach]
learner_names: [tree, mlp]
methods: [hgdagger, "gated_ensemble_policy@0.2", "gated_ensemble_policy:risk@0.2", "gated_knn@0.2", "gated_knn:risk@0.2"]
gate_options:
  "gated_ensemble_policy:risk@0.2": {risk_rate: 0.05, risk_horizon: 20}
  "gated_knn:risk@0.2": {risk_rate: 0.05, risk_horizon: 20}
reuse: []
out_dir: outputs/label_efficiency_attention_panda   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_panda
