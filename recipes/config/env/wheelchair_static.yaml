# Wheelchair in a 3 m x 15 m hallway (docs/environments.md), variant 'static'; the paper's section IV-B.
id: mmdil/WheelchairStatic-v0
oracle: mmdil_envs.navigation_oracle
oracle_key: oracle_state       # the privileged oracle reads the true poses, not the sensor grid
alpha: 0.0                     # the paper: the oracle watches every step (a pedestrian must never be hit)
gamma: 0.2                     # the paper's mistake threshold, actions scaled to [0, 1]
frames_per_iteration: 150      # about one run from start to goal
info_keys: [collision, out_of_track, success, cut]
train_kwargs: {}
dagger_kwargs:                 # DAgger only (its oracle never drives): the operator stops a run whose collision is imminent,
  cut_clearance: 0.05          # i.e. the robot's edge would come within 5 cm of something ...
  cut_horizon_s: 0.5           # ... within 0.5 s if it held its current command
test_kwargs: {}
test_batch: 1                  # episodes end at different times: run them one by one
max_steps: 300
iterations: 8
test: assisted              # test metric: oracle intervention ratio of assisted runs (the paper's Figs. 5, 8)
test_episodes: 4            # assisted test runs per iteration (the paper: 4)
demo_frames: 150            # one oracle run from start to goal
keymap: wheelchair             # oracle=human: up/down speed, left/right turn
control_hz: 10                 # 1 / dt
