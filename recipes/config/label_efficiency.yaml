# python benchmarks/label_efficiency.py   (tasks x methods x learners x seeds; table + one figure per task)
defaults:
  - env@tasks.car: car_pedal
  - env@tasks.car_train_noise: car_pedal
  - env@tasks.pendulum: pendulum
  - env@tasks.mountain_car: mountain_car
  - env@tasks.lunar_lander: lunar_lander
  - env@tasks.wheelchair_static: wheelchair_static
  - env@tasks.wheelchair_pedestrian: wheelchair_pedestrian
  - learner@learners.tree: tree
  - learner@learners.mlp: mlp   # the step-budget MLP (MLPLearner's defaults; the 200-epoch one: mlp_epochs)
  - _self_

tasks:
  car_train_noise:               # the car with the test noise in training as well
    train_kwargs: {velocity_noise_std: 0.1, gain_noise: 0.1}
  wheelchair_static:             # one room (fixed obstacles), as in the paper's lab
    train_kwargs: {layout_seed: 0}
    test_kwargs: {layout_seed: 0}
  wheelchair_pedestrian:
    train_kwargs: {layout_seed: 0}
    test_kwargs: {layout_seed: 0}

task_names: [car, car_train_noise, pendulum, mountain_car, lunar_lander, wheelchair_static, wheelchair_pedestrian]
# and the robot-gated methods at target query rates, "<method>@<r>": MMD-IL (default) and one learner on all labels
# behind the MMD, bootstrap-ensemble or k-NN novelty gate
methods: [mmdil_paper, mmdil, hgdagger, dagger, bc, "mmdil@0.05", "mmdil@0.2", "gated_mmd@0.05", "gated_mmd@0.2",
          "gated_ensemble@0.05", "gated_ensemble@0.2", "gated_knn@0.05", "gated_knn@0.2"]
learner_names: [tree, mlp]
seeds: 3
seed: 0
iterations: null                 # null: each task's own (env.iterations)
test_seed: 10000                 # test episodes on seeds test_seed, test_seed + 1, ...: the same for every method
danger:                          # the navigation tasks' test-time mistake (as recipes/paper_wheelchair.py)
  horizon_s: 0.8
  margin: 0.05
  hold_s: 1.0
mmdil_options: {}                # per method name, overrides of MMD-IL's mixture options (ablations)
gate_options: {}                 # per method name, a robot-gated gate's options: {always_ask_novel: false, hold: 3}
                                 # (a tagged name, e.g. "gated_ensemble:hold3@0.2": {hold: 3})
protocol: equal_steps            # equal_steps: every method F steps per iteration; equal_attention: a method at
                                 # rate r collects F / r (at most attention_cap * F), asking about as often as
                                 # HG-DAgger watches
attention_cap: 10
threads: 1
workers: 2
parallel: fork                   # fork | joblib | ray (the runs spread over a Ray cluster); results do not depend on it
index:
  method: exact
  bandwidth: null
  bandwidth_scale: 1.0
out_dir: outputs/label_efficiency   # the committed results: out_dir=benchmarks/results/label_efficiency
reuse: []                        # finished runs' directories: their runs are read, not rerun (same settings: config.yaml)
reuse_check: 1                   # of each reused directory, this many runs (spread over the job order) are rerun: the very same rows or refused
reuse_learners: null             # only the runs of these learners are read from reuse (null: every learner whose config is unchanged)
retest_unchanged: false          # an iteration that added no label keeps the previous policy: false: its test numbers
                                 # are the previous iteration's (what testing it again gives); true: test it again
hydra:
  run:
    dir: ${out_dir}/hydra
