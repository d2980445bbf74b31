# python recipes/paper_wheelchair.py   (the paper's navigation results: Figs. 5-8 and a safety table)
defaults:
  - env@static: wheelchair_static
  - env@pedestrian: wheelchair_pedestrian
  - learner: tree
  - _self_

variants: [static, pedestrian]
methods: [mmdil_paper, mmdil, dagger]   # MMD-IL as in the paper (Algorithm 1), the library's default, DAgger
iterations: 8
test_runs: 4                  # assisted test runs per iteration (the paper: 4)
layout_seed: 0                # obstacles fixed (the paper's one lab); null: a new layout per episode
test_rule: danger             # test runs: oracle takes over where a collision / track departure is imminent; gamma: ||a*-a||_1 > gamma
danger:
  horizon_s: 0.8              # the policy's action, held this long, ...
  margin: 0.05                # ... brings the robot's edge this close to an obstacle, the pedestrian or a wall
  hold_s: 1.0                 # once it takes over, the oracle drives this long before handing back
demo_frames: 150              # one oracle run from start to goal
seeds: 3                      # training runs per method (figures: mean over seeds; error bars: std over test runs)
seed: 0
threads: 1
workers: 2
parallel: fork         # fork | joblib | ray (the runs spread over a Ray cluster); results do not depend on it
trajectory_iterations: [0, 1, 2, 3, 5, 8]
index:
  method: exact
  bandwidth: null
  bandwidth_scale: 1.0
out_dir: outputs/paper_wheelchair   # the committed results: out_dir=benchmarks/results/wheelchair
hydra:
  run:
    dir: ${out_dir}/hydra
