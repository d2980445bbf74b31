# python benchmarks/label_efficiency.py --config-name label_efficiency_learners
# How the MLP learner's defaults were chosen: BC (the expert's own states) and HG-DAgger (the learner's states,
# every step watched) on every task of both benchmarks (7 classic + 5 Meta-World), with candidate MLPs trained
# for a fixed number of gradient steps; one setting for all tasks. Results: benchmarks/results/learner_defaults.
defaults:
  - label_efficiency_metaworld
  - _self_

task_names: [car, car_train_noise, pendulum, mountain_car, lunar_lander, wheelchair_static, wheelchair_pedestrian,
             mw_reach, mw_push, mw_drawer_close, mw_button_press, mw_window_open]
methods: [bc, hgdagger]
learners:
  mlp_64_s5000: {_target_: torchrl_mmdil.MLPLearner, num_cells: [64, 64], steps: 5000, lr: 0.001, seed: 0}
  mlp_256_s2000: {_target_: torchrl_mmdil.MLPLearner, num_cells: [256, 256], steps: 2000, lr: 0.001, seed: 0}
learner_names: [mlp, mlp_64_s5000, mlp_256_s2000]   # mlp: the default, 64 x 64, 2,000 steps
seeds: 2
out_dir: outputs/label_efficiency_learners   # the committed results: out_dir=benchmarks/results/learner_defaults
