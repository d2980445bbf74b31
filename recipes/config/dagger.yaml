# python recipes/dagger.py env=car_pedal
defaults:
  - env: car_pedal
  - learner: tree
  - _self_

beta_schedule: zero      # zero: beta_i = 0 for i >= 1; a float p: beta_i = p**i
iterations: 10
test_episodes: 15
seed: 0
threads: 1
logger:
  backend: csv
checkpoint_dir: ${out_dir}/checkpoint   # committed after every iteration; null: none
resume: null             # a checkpoint_dir of an earlier run: continue it (same arguments)
out_dir: ${hydra:runtime.output_dir}
