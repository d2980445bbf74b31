# Car velocity control with pedals (docs/environments.md); the paper's first domain.
id: mmdil/CarPedal-v0
oracle: mmdil_envs.car_oracle
frames_per_iteration: 100   # one trajectory of T = 100 steps per iteration
alpha: 0.3                  # default query threshold for recipes/mmdil.py
gamma: 0.1                  # the paper's mistake threshold (L1, pedal units)
train_kwargs: {}            # training and demonstrations: no noise (the paper adds noise at test time)
test_kwargs:
  velocity_noise_std: 0.1
  gain_noise: 0.1
test_batch: 15              # test episodes run side by side in a SerialEnv
iterations: 10
test: return                # test metric: undiscounted return over test episodes
test_episodes: 15
max_steps: 100
keymap: car                 # recipes/teleop.py and oracle=human: up = throttle, down = brake
control_hz: 10
