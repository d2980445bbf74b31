# Meta-World drawer-close-v3 (see metaworld.yaml)
defaults:
  - metaworld
  - _self_
task: drawer-close-v3
