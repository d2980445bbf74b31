# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_mlp
# The classic tasks at equal attention with the step-budget MLP (MLPLearner's defaults; label_efficiency_attention
# is the trees' half): HG-DAgger against the one gate setting that met the target on every tree cell, the k-NN gate
# at r = 0.2 with hold=5. No runs to reuse (the main run's MLP is the 200-epoch one).
defaults:
  - label_efficiency_attention
  - override learner@learners.mlp: mlp
  - _self_

learner_names: [mlp]
methods: [hgdagger, "gated_knn:hold5@0.2"]
reuse: []
out_dir: outputs/label_efficiency_attention_mlp   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_mlp
