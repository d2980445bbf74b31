# python benchmarks/label_efficiency.py --config-name label_efficiency_attention
# The classic tasks at equal oracle attention: HG-DAgger and DAgger watch every one of an iteration's F steps;
# a robot-gated method at r = 0.2 collects F / 0.2 = 5 F steps and asks at about a fifth of them, so every
# method asks the oracle about F times per iteration, for the same iterations and the same D_0. Each gate
# beside its hand-over variant (hold: after a take-over the oracle keeps the episode until the learner has agreed
# with it for 5 steps in a row; one setting for every task) and its strict-budget variant. The trees are the
# learner (fast fits; the methods watched at every step are the main run's own runs, reused).
defaults:
  - label_efficiency
  - _self_

protocol: equal_attention
attention_cap: 10
learner_names: [tree]
methods: [hgdagger, dagger, bc,
          "mmdil@0.2", "mmdil:hold5@0.2", "mmdil:strict@0.2",
          "gated_mmd@0.2", "gated_mmd:hold5@0.2", "gated_mmd:strict@0.2",
          "gated_ensemble@0.2", "gated_ensemble:hold5@0.2", "gated_ensemble:strict@0.2",
          "gated_knn@0.2", "gated_knn:hold5@0.2", "gated_knn:strict@0.2"]
gate_options:
  "mmdil:hold5@0.2": {hold: 5}
  "gated_mmd:hold5@0.2": {hold: 5}
  "gated_ensemble:hold5@0.2": {hold: 5}
  "gated_knn:hold5@0.2": {hold: 5}
  "mmdil:strict@0.2": {always_ask_novel: false}
  "gated_mmd:strict@0.2": {always_ask_novel: false}
  "gated_ensemble:strict@0.2": {always_ask_novel: false}
  "gated_knn:strict@0.2": {always_ask_novel: false}
reuse: [benchmarks/results/label_efficiency]   # hgdagger, dagger, bc: the same runs under either protocol
out_dir: outputs/label_efficiency_attention   # the committed results: out_dir=benchmarks/results/label_efficiency_attention
