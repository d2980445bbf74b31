# A Meta-World MT1 task (metaworld 3.1, MuJoCo, CPU) with the task's own scripted expert as the oracle; the
# [metaworld] extra. The env: mmdil_envs.make_metaworld (episodes cut at 150 steps, ending at success; 39-D
# float64 observations, 4-D actions in [-1, 1]). docs/environments.md has the set-up and the experts' success.
task: reach-v3
id: mmdil/MetaWorld-v0
oracle: mmdil_envs.MetaWorldOracle
oracle_kwargs: {task: "${..task}"}
frames_per_iteration: 150      # at most one horizon; the expert ends an episode in 40-100 steps
iterations: 10
alpha: 0.3                     # the car's middle value, as for the other third-party tasks
gamma: 0.8                     # 10 % of the action range in L1 (4 dims in [-1, 1]), the benchmark's rule
train_kwargs: {task: "${..task}"}
test_kwargs: {task: "${..task}"}
info_keys: [success]
test: success                  # test metric: success rate over the test episodes (reset(seed=test_seed + j))
test_episodes: 10
max_steps: 150
test_batch: 1
