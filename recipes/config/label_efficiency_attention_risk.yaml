# python benchmarks/label_efficiency.py --config-name label_efficiency_attention_risk
# ThriftyDAgger's risk half on the classic tasks that have failure flags (the wheelchair's collision and
# departure), at equal attention (label_efficiency_attention.yaml, whose plain-gate runs are read): the ensemble and
# k-NN gates at r = 0.2 with a FailureRisk allowed up to 5 of the 20 % of steps (horizon 20 steps = 2 s).
defaults:
  - label_efficiency_attention
  - _self_

task_names: [wheelchair_static, wheelchair_pedestrian]
methods: ["gated_ensemble@0.2", "gated_ensemble:risk@0.2", "gated_knn@0.2", "gated_knn:risk@0.2"]
gate_options:
  "gated_ensemble:risk@0.2": {risk_rate: 0.05, risk_horizon: 20}
  "gated_knn:risk@0.2": {risk_rate: 0.05, risk_horizon: 20}
reuse: [benchmarks/results/label_efficiency_attention]
out_dir: outputs/label_efficiency_attention_risk   # the committed results: out_dir=benchmarks/results/label_efficiency_attention_risk
