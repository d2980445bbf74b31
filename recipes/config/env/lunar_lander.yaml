# gymnasium's LunarLanderContinuous-v3 with a scripted PD oracle; not in the paper (benchmark task; needs
# the [recipes] extra: box2d, pygame).
id: LunarLanderContinuous-v3
oracle: mmdil_envs.lunar_lander_oracle
frames_per_iteration: 300   # the oracle lands in 150-285 steps; the collector resets and goes on
iterations: 10
alpha: 0.3                  # the car's middle value (the paper gives none for this task)
gamma: 0.4                  # 10 % of the action range in L1 ([-1, 1]^2)
train_kwargs: {}
test_kwargs: {}
test: return
test_episodes: 10
max_steps: 400              # test episodes are cut at 400 steps (the oracle needs at most 285)
test_batch: 10
