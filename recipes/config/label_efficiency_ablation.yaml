# python benchmarks/label_efficiency.py --config-name label_efficiency_ablation
# Which mixture options close the gap to the oracle: each option alone and in combination, same gate,
# same tasks, seeds and test episodes as the main benchmark. "mmdil:<tag>" runs MMDIL with the options
# below (all four given explicitly, so the tag means the same whatever the default is).
defaults:
  - label_efficiency
  - override learner@learners.mlp: mlp_epochs   # the MLP its committed results were made with (200 epochs)
  - _self_

task_names: [car, car_train_noise, pendulum, lunar_lander]
methods: ["mmdil_paper", "mmdil:cumulative", "mmdil:calibrated", "mmdil:min_size", "mmdil:with_d0", "mmdil:queried",
          "mmdil:calibrated+cumulative", "mmdil:calibrated+cumulative+min_size", "mmdil:soft+cumulative+min_size",
          "mmdil:calibrated+cumulative+min_size+queried", "hgdagger", "dagger"]
mmdil_options:
  "mmdil:cumulative": {routing: min, min_expert_size: 1, expert_data: cumulative, labels: intervened}
  "mmdil:calibrated": {routing: calibrated, min_expert_size: 1, expert_data: own, labels: intervened}
  "mmdil:min_size": {routing: min, min_expert_size: 10, expert_data: own, labels: intervened}
  "mmdil:with_d0": {routing: min, min_expert_size: 1, expert_data: with_d0, labels: intervened}
  "mmdil:queried": {routing: min, min_expert_size: 1, expert_data: own, labels: queried}
  "mmdil:calibrated+cumulative": {routing: calibrated, min_expert_size: 1, expert_data: cumulative, labels: intervened}
  "mmdil:calibrated+cumulative+min_size": {routing: calibrated, min_expert_size: 10, expert_data: cumulative, labels: intervened}
  "mmdil:soft+cumulative+min_size": {routing: soft, min_expert_size: 10, expert_data: cumulative, labels: intervened}
  "mmdil:calibrated+cumulative+min_size+queried": {routing: calibrated, min_expert_size: 10, expert_data: cumulative, labels: queried}
out_dir: benchmarks/results/label_efficiency_ablation
