# gymnasium's MountainCarContinuous-v0 with a scripted oracle; not in the paper (benchmark task).
id: MountainCarContinuous-v0
oracle: mmdil_envs.mountain_car_oracle
frames_per_iteration: 200   # the oracle reaches the flag in about 107 steps; the collector resets and goes on
iterations: 10
alpha: 0.3                  # the car's middle value (the paper gives none for this task)
gamma: 0.2                  # 10 % of the action range in L1 (force in [-1, 1])
train_kwargs: {}
test_kwargs: {}
test: return
test_episodes: 10
max_steps: 300              # test episodes are cut at 300 steps (the oracle needs at most 109)
test_batch: 10
