# Wheelchair in a 3 m x 15 m hallway (shared/specs/wheelchair.md), variant 'static'; the paper's section IV-B.
id: mmdil/WheelchairStatic-v0
oracle: mmdil_envs.navigation_oracle
oracle_key: oracle_state       # the privileged oracle reads the true poses, not the sensor grid
alpha: 0.0                     # the paper: the oracle watches every step (a pedestrian must never be hit)
gamma: 0.2                     # the paper's mistake threshold, actions scaled to [0, 1]
frames_per_iteration: 150      # about one run from start to goal
info_keys: [collision, out_of_track, success, cut]
train_kwargs:
  cut_clearance: 0.05          # a training run is stopped when a collision is imminent
test_kwargs: {}
test_batch: 1                  # episodes end at different times: run them one by one
max_steps: 300
