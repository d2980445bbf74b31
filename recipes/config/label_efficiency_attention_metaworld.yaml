# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_metaworld
# The five Meta-World tasks at equal oracle attention (see label_efficiency_attention.yaml), the step-budget MLP:
# HG-DAgger (its runs read from the seeded Meta-World rerun, the same runs under either protocol) against
# ThriftyDAgger's design (an ensemble policy whose members are the gate) with and without its risk half (a
# FailureRisk on "an episode ending without success", at most 5 of the 20 % of steps), and the k-NN gate with and
# without the strict budget (the MMD and k-NN gates over-ask on 39-D states: a state more novel than the window is
# always asked unless the budget is strict); MMD-IL and the MMD gate at r = 0.2, whose rates overshot at equal steps.
defaults:
  - label_efficiency_metaworld
  - _self_

protocol: equal_attention
attention_cap: 10
learner_names: [mlp]
methods: [hgdagger, "mmdil@0.2", "gated_mmd@0.2", "gated_ensemble_policy@0.2", "gated_ensemble_policy:risk@0.2",
          "gated_knn@0.2", "gated_knn:strict@0.2"]
gate_options:
  "gated_ensemble_policy:risk@0.2": {risk_rate: 0.05, risk_horizon: 20}
  "gated_knn:strict@0.2": {always_ask_novel: false}
reuse: [benchmarks/results/label_efficiency_metaworld_steps]
out_dir: outputs/label_efficiency_attention_metaworld   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_metaworld
