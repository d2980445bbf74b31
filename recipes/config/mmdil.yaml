# python recipes/mmdil.py env=car_pedal alpha=0.3
defaults:
  - env: car_pedal
  - learner: tree
  - _self_

variant: default         # default | paper (Algorithm 1 exactly)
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
checkpoint_dir: ${out_dir}/checkpoint   # committed after every iteration; null: none
resume: null             # a checkpoint_dir of an earlier run: continue it (same arguments)
out_dir: ${hydra:runtime.output_dir}
