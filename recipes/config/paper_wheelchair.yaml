# python recipes/paper_wheelchair.py   (the paper's navigation results: Figs. 5-8 and a safety table)
defaults:
  - env@static: wheelchair_static
  - env@pedestrian: wheelchair_pedestrian
  - learner: tree
  - _self_

variants: [static, pedestrian]
iterations: 8
test_runs: 4                  # assisted test runs per iteration (the paper: 4)
demo_frames: 150              # one oracle run from start to goal
seeds: 1
seed: 0
threads: 1
workers: 2
trajectory_iterations: [0, 1, 2, 3, 5, 8]
index:
  method: exact
  bandwidth: null
  bandwidth_scale: 1.0
out_dir: benchmarks/results/wheelchair
hydra:
  run:
    dir: ${out_dir}/hydra
