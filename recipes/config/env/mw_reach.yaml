# Meta-World reach-v3 (see metaworld.yaml)
defaults:
  - metaworld
  - _self_
task: reach-v3
