# The paper's learner: scikit-learn's MSE decision tree (max_depth null = grown fully, sklearn's default).
_target_: torchrl_mmdil.DecisionTreeLearner
max_depth: null
random_state: 0
