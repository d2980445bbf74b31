# python benchmarks/label_efficiency.py --config-name label_efficiency_metaworld
# Tasks no one here wrote: five Meta-World manipulation tasks with their own scripted experts (the [metaworld]
# extra), every method of label_efficiency (the query-rate axis included), trees and MLPs, 3 seeds; the metric is
# the success rate on the same 10 test episodes for every method (reset(seed=10000 + j)).
defaults:
  - label_efficiency
  - env@tasks.mw_reach: mw_reach
  - env@tasks.mw_push: mw_push
  - env@tasks.mw_drawer_close: mw_drawer_close
  - env@tasks.mw_button_press: mw_button_press
  - env@tasks.mw_window_open: mw_window_open
  - override learner@learners.mlp: mlp   # the step-budget MLP (MLPLearner's defaults)
  - _self_

task_names: [mw_reach, mw_push, mw_drawer_close, mw_button_press, mw_window_open]
# label_efficiency's 13 methods and ThriftyDAgger's design at r = 0.2 (an ensemble policy whose members are the gate)
methods: [mmdil_paper, mmdil, hgdagger, dagger, bc, "mmdil@0.05", "mmdil@0.2", "gated_mmd@0.05", "gated_mmd@0.2",
          "gated_ensemble@0.05", "gated_ensemble@0.2", "gated_knn@0.05", "gated_knn@0.2", "gated_ensemble_policy@0.2"]
out_dir: outputs/label_efficiency_metaworld   # the committed results: out_dir=benchmarks/results/label_efficiency_metaworld
