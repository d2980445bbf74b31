# python recipes/mmdil.py env=car_pedal alpha=0.3
defaults:
  - env: car_pedal
  - learner: tree
  - _self_

alpha: ${env.alpha}
gamma: ${env.gamma}
norm: 1
iterations: 10
test_episodes: 15
seed: 0
threads: 1
index:
  method: exact          # exact | nystrom | rff
  bandwidth: null        # null: median heuristic on the standardised demonstration
  bandwidth_scale: 1.0
logger:
  backend: csv           # csv | tensorboard | wandb | "" (none)
out_dir: ${hydra:runtime.output_dir}
