tasks:
  car:
    id: mmdil/CarPedal-v0
    oracle: mmdil_envs.car_oracle
    frames_per_iteration: 100
    alpha: 0.3
    gamma: 0.1
    train_kwargs: {}
    test_kwargs:
      velocity_noise_std: 0.1
      gain_noise: 0.1
    test_batch: 15
    iterations: 10
    test: return
    test_episodes: 15
    max_steps: 100
    keymap: car
    control_hz: 10
  car_train_noise:
    id: mmdil/CarPedal-v0
    oracle: mmdil_envs.car_oracle
    frames_per_iteration: 100
    alpha: 0.3
    gamma: 0.1
    train_kwargs:
      velocity_noise_std: 0.1
      gain_noise: 0.1
    test_kwargs:
      velocity_noise_std: 0.1
      gain_noise: 0.1
    test_batch: 15
    iterations: 10
    test: return
    test_episodes: 15
    max_steps: 100
    keymap: car
    control_hz: 10
  pendulum:
    id: Pendulum-v1
    oracle: mmdil_envs.pendulum_oracle
    frames_per_iteration: 200
    iterations: 10
    alpha: 0.3
    gamma: 0.4
    train_kwargs: {}
    test_kwargs: {}
    test: return
    test_episodes: 10
    max_steps: 200
    test_batch: 10
  mountain_car:
    id: MountainCarContinuous-v0
    oracle: mmdil_envs.mountain_car_oracle
    frames_per_iteration: 200
    iterations: 10
    alpha: 0.3
    gamma: 0.2
    train_kwargs: {}
    test_kwargs: {}
    test: return
    test_episodes: 10
    max_steps: 300
    test_batch: 10
  lunar_lander:
    id: LunarLanderContinuous-v3
    oracle: mmdil_envs.lunar_lander_oracle
    frames_per_iteration: 300
    iterations: 10
    alpha: 0.3
    gamma: 0.4
    train_kwargs: {}
    test_kwargs: {}
    test: return
    test_episodes: 10
    max_steps: 400
    test_batch: 10
  wheelchair_static:
    id: mmdil/WheelchairStatic-v0
    oracle: mmdil_envs.navigation_oracle
    oracle_key: oracle_state
    alpha: 0.0
    gamma: 0.2
    frames_per_iteration: 150
    info_keys:
    - collision
    - out_of_track
    - success
    - cut
    train_kwargs:
      layout_seed: 0
    dagger_kwargs:
      cut_clearance: 0.05
      cut_horizon_s: 0.5
    test_kwargs:
      layout_seed: 0
    test_batch: 1
    max_steps: 300
    iterations: 8
    test: assisted
    test_episodes: 4
    demo_frames: 150
    keymap: wheelchair
    control_hz: 10
  wheelchair_pedestrian:
    id: mmdil/WheelchairPedestrian-v0
    oracle: mmdil_envs.navigation_oracle
    oracle_key: oracle_state
    alpha: 0.0
    gamma: 0.2
    frames_per_iteration: 150
    info_keys:
    - collision
    - out_of_track
    - success
    - cut
    train_kwargs:
      layout_seed: 0
    dagger_kwargs:
      cut_clearance: 0.05
      cut_horizon_s: 0.5
    test_kwargs:
      layout_seed: 0
    test_batch: 1
    max_steps: 300
    iterations: 8
    test: assisted
    test_episodes: 4
    demo_frames: 150
    keymap: wheelchair
    control_hz: 10
learners:
  tree:
    _target_: torchrl_mmdil.DecisionTreeLearner
    max_depth: null
    random_state: 0
  mlp:
    _target_: torchrl_mmdil.MLPLearner
    num_cells:
    - 64
    - 64
    steps: 2000
    lr: 0.001
    seed: 0
  mlp_early:
    _target_: torchrl_mmdil.MLPLearner
    num_cells:
    - 64
    - 64
    steps: 2000
    lr: 0.001
    seed: 0
    early_stopping:
      holdout: 0.2
  mlp_e100:
    _target_: torchrl_mmdil.MLPLearner
    num_cells:
    - 64
    - 64
    epochs: 100
    lr: 0.003
    batch_size: 128
    seed: 0
iterations: null
test_seed: 10000
danger:
  horizon_s: 0.8
  margin: 0.05
  hold_s: 1.0
mmdil_options: {}
gate_options: {}
protocol: equal_steps
attention_cap: 10
index:
  method: exact
  bandwidth: null
  bandwidth_scale: 1.0
