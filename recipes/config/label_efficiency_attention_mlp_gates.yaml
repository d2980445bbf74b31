# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_mlp_gates
# The classic tasks at equal attention with the step-budget MLP, the other gates (label_efficiency_attention_mlp
# measured HG-DAgger against the k-NN gate with hold=5 only): MMD-IL, the MMD gate and the k-NN gate without a hold,
# and ThriftyDAgger's design (the ensemble policy's own members as the gate), all at r = 0.2. HG-DAgger's runs are
# read from the committed equal-attention MLP run (the same runs; one rerun as a check).
defaults:
  - label_efficiency_attention_mlp
  - _self_

methods: [hgdagger, "mmdil@0.2", "gated_mmd@0.2", "gated_knn@0.2", "gated_ensemble_policy@0.2"]
reuse: [benchmarks/results/label_efficiency_attention_mlp]
out_dir: outputs/label_efficiency_attention_mlp_gates   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_mlp_gates
