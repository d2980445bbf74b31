# @package _global_
# python recipes/paper_car.py preset=smoke: the paper's car protocol made small (2 seeds, 5 iterations, alpha 0.3, two
# tree depths), well under a minute on two cores: the same figures and claims table, to see the method working
seeds: 2
alphas: [0.3]
default_alphas: [0.3]
iterations: 5
test_episodes: 5
depth_sweep: [3, 7]
out_dir: outputs/paper_car_smoke
