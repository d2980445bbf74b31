# python recipes/mmdil.py env=car_pedal method=mmdil  (recipes/dagger.py: the same with method=dagger)
defaults:
  - env: car_pedal
  - learner: tree
  - collector: single      # single | multisync (collector.workers processes) | ray (Ray workers)
  - _self_

method: mmdil            # mmdil | mmdil_paper (Algorithm 1 exactly) | hgdagger | dagger | bc | gated_mmd | gated_ensemble | gated_knn
name: ${method}          # the CSV's and logger's name
oracle: scripted         # scripted (the env's) | human (recipes/teleop.py's window; the [human] extra)
demonstrations: null     # D*: a directory written by recipes/teleop.py; null: the oracle drives it

frames_per_iteration: ${env.frames_per_iteration}   # environment steps per iteration

# gate (MMD-IL, HG-DAgger) and DAgger's mixture
alpha: ${env.alpha}       # MMD-IL's query threshold: ask where min_k MMD(s, D_k) > alpha
query_rate: null         # a target fraction of queried steps instead of alpha (MMD-IL and the gated_* peers)
gamma: ${env.gamma}       # the mistake threshold: take over where |a* - a| > gamma
norm: 1                  # the norm of |a* - a| (1: L1, the paper's)
beta_schedule: zero      # DAgger: zero (beta_i = 0 for i >= 1) | a float p (beta_i = p**i)

# MMD index (MMD-IL)
index:
  method: exact          # exact | nystrom | rff
  bandwidth: null        # null: median heuristic on the standardised demonstration
  bandwidth_scale: 1.0   # times the bandwidth
  precision: float32     # the exact index's batched path: float32 (fast) | float64 (a state's MMD independent of its batch)

# the person (oracle=human)
human:
  input: keyboard        # keyboard | gamepad | scripted (the env's scripted oracle plays the person)
  keymap: null           # null: the env's (car | wheelchair), or {keys: {name: [axis, direction]}, rest: [...]}
  realtime: true         # pace at the env's control rate
  cue: true              # a bell when the gate asks after watching

# loop
iterations: ${env.iterations}         # the env group's (the car: 10; the wheelchair: 8)
test_episodes: ${env.test_episodes}   # the env group's; test=assisted (the wheelchair): assisted runs, intervention ratio
danger:                  # test=assisted: the test-time mistake (as recipes/paper_wheelchair.py and the benchmark)
  horizon_s: 0.8         # the test-time mistake: the current command held this long would collide
  margin: 0.05           # imminent: the robot's edge within this many metres of an obstacle, person or wall
  hold_s: 1.0            # the oracle then keeps control this long
seed: 0                  # envs, learner and index are seeded from it
threads: 1               # torch threads (tiny tensors: more threads cost more than they give)
logger:
  backend: csv           # csv | tensorboard | wandb (the [loggers] extra; wandb runs offline) | "" (none)
checkpoint_dir: ${out_dir}/checkpoint   # committed after every iteration; null: none
resume: null             # last (this method's newest run under outputs/) or an earlier run's checkpoint_dir: continue it
keep_partial: false      # resuming: the interrupted iteration's labels become its data
record_steps: false      # keep every step (who drove, what was asked) in the checkpoint: python -m torchrl_mmdil.export
out_dir: ${hydra:runtime.output_dir}   # one run: outputs/<name>/<time>; a --multirun sweep: one folder per job
hydra:
  run:
    dir: outputs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:                 # --multirun (hydra/launcher=joblib runs the jobs in parallel): benchmarks/aggregate_sweep.py
    dir: outputs/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
