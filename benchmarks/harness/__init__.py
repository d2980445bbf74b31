"""The experiment harness (installed as ``mmdil_harness``): run methods and test them per iteration,
the paper's protocols and claims tables, the label-efficiency benchmark, figures.

It sits outside the plugin on purpose: ``torchrl_mmdil`` holds components and loops only and imports
neither matplotlib, hydra nor pybullet; recipes and benchmarks import this package.
"""
