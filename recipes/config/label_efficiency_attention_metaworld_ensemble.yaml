# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_metaworld_ensemble
# The one-learner ensemble gate (one MLP policy behind a 5-member bootstrap ensemble that is only the gate: two
# trainings per iteration) on the five Meta-World tasks at equal oracle attention, beside
# label_efficiency_attention_metaworld's gates (its HG-DAgger runs are read, one rerun as a check).
defaults:
  - label_efficiency_attention_metaworld
  - _self_

methods: [hgdagger, "gated_ensemble@0.2"]
gate_options: {}
reuse: [benchmarks/results/label_efficiency_attention_metaworld]
out_dir: outputs/label_efficiency_attention_metaworld_ensemble   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_metaworld_ensemble
