# Meta-World window-open-v3 (see metaworld.yaml)
defaults:
  - metaworld
  - _self_
task: window-open-v3
