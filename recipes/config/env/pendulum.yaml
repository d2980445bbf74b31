# gymnasium's Pendulum-v1 (swing up and balance) with a scripted oracle; not in the paper (benchmark task).
id: Pendulum-v1
oracle: mmdil_envs.pendulum_oracle
frames_per_iteration: 200   # one episode (gymnasium truncates at 200 steps)
iterations: 10
alpha: 0.3                  # the car's middle value (the paper gives none for this task)
gamma: 0.4                  # 10 % of the action range in L1 (torque in [-2, 2]), as the wheelchair's 0.2 of [0, 1]^2
train_kwargs: {}
test_kwargs: {}
test: return
test_episodes: 10
max_steps: 200
test_batch: 10
