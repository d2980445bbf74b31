# python benchmarks/label_efficiency.py --config-name label_efficiency_attention
# The query-rate axis of the label-efficiency benchmark: every robot-gated method at r = 0.05 and 0.2, on the same
# tasks, learners, seeds and test episodes as label_efficiency (whose rows hold MMD-IL at fixed alpha, HG-DAgger,
# DAgger and BC).
defaults:
  - label_efficiency
  - _self_

methods: ["mmdil@0.05", "mmdil@0.2", "gated_mmd@0.05", "gated_mmd@0.2", "gated_ensemble@0.05", "gated_ensemble@0.2",
          "gated_knn@0.05", "gated_knn@0.2"]
out_dir: outputs/label_efficiency_attention   # the committed results: out_dir=benchmarks/results/label_efficiency_attention
