# panda-gym's PandaReach-v3 (the [panda] extra; pybullet, CPU): move a Franka arm's end effector to a random
# goal; the episode ends at success (within 5 cm) or after 50 steps. Not in the paper. The dict observation is
# flattened (achieved_goal, desired_goal, observation: 12 features); the oracle is a scripted straight-line
# reach (mmdil_envs.panda_reach_oracle). panda-gym's unseeded reset() draws fresh OS entropy, so every reset
# is seeded from the run's seed (seed_every_reset; mmdil_envs.SeedEveryReset): runs repeat exactly.
id: panda_gym:PandaReach-v3
flatten: true
seed_every_reset: true
numpy_info: true            # panda-gym's info["is_success"] is a Python bool
oracle: mmdil_envs.panda_reach_oracle
frames_per_iteration: 50
iterations: 5
alpha: 0.3                  # as for the other third-party tasks
gamma: 0.6                  # 10 % of the action range in L1 (3 dims in [-1, 1]), the benchmark's rule
train_kwargs: {}
test_kwargs: {}
info_keys: [is_success]
test: success
test_episodes: 10
max_steps: 50
test_batch: 1
