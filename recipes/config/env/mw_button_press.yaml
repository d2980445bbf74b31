# Meta-World button-press-v3 (see metaworld.yaml)
defaults:
  - metaworld
  - _self_
task: button-press-v3
