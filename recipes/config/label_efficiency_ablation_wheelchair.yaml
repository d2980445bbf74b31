# python benchmarks/label_efficiency.py --config-name label_efficiency_ablation_wheelchair
# The mixture ablation on the two wheelchair tasks (alpha = 0: the oracle watches every step, so
# labels="queried" would label every step, as DAgger does, and is left out here).
defaults:
  - label_efficiency_ablation
  - _self_

task_names: [wheelchair_static, wheelchair_pedestrian]
learner_names: [tree]
methods: ["mmdil_paper", "mmdil:cumulative", "mmdil:calibrated", "mmdil:min_size", "mmdil:calibrated+cumulative",
          "mmdil:calibrated+cumulative+min_size", "mmdil:soft+cumulative+min_size", "hgdagger", "dagger"]
out_dir: benchmarks/results/label_efficiency_ablation_wheelchair
