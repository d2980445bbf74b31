# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_metaworld_ensemble
# The one-learner ensemble gate (one MLP policy behind a 5-member bootstrap ensemble that is only the gate: two
# trainings per iteration) on the five Meta-World tasks at equal oracle attention, beside
# label_efficiency_attention_metaworld's gates. HG-DAgger is run again beside it, not read: the MLP's Meta-World rows
# differ between machines in the last digits (the same code, 3c3d21f, gives mw_reach's iteration-0 test return
# 420.30 on one 2-core AMD EPYC and 419.75 on another), so the comparison is made on one machine.
defaults:
  - label_efficiency_attention_metaworld
  - _self_

methods: [hgdagger, "gated_ensemble@0.2"]
gate_options: {}
reuse: []
out_dir: outputs/label_efficiency_attention_metaworld_ensemble   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_metaworld_ensemble
