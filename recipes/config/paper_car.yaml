# python recipes/paper_car.py   (the paper's car protocol: Figs. 1-3, several seeds)
defaults:
  - env: car_pedal
  - learner: tree
  - _self_
  - preset: null         # preset=smoke: the same protocol, small (well under a minute); after _self_, so it wins

seeds: 5
alphas: [0.1, 0.3, 0.5]                # MMD-IL, the paper's Algorithm 1 (variant="paper")
default_alphas: [0.3]                  # the library's default MMD-IL, shown beside it
iterations: 10
test_episodes: 15
max_depth: null                        # trees of Figs. 1 and 2
depth_sweep: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
depth_iterations: 5                    # Fig. 3: after 5 iterations, MMD-IL with alpha 0.3
depth_alpha: 0.3
beta_schedule: zero
threads: 1                             # torch threads per process
workers: 2                             # runs in parallel; results do not depend on it
parallel: fork                         # fork (forked processes) | joblib (loky processes) | ray (a Ray cluster)
seed: 0
index:
  method: exact
  bandwidth: null
  bandwidth_scale: 1.0
out_dir: outputs/paper_car      # the committed results: out_dir=benchmarks/results/car
hydra:
  run:
    dir: ${out_dir}/hydra
