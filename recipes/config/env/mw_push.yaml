# Meta-World push-v3 (see metaworld.yaml)
defaults:
  - metaworld
  - _self_
task: push-v3
