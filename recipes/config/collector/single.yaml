# One torchrl Collector in this process (over one env).
kind: single
workers: 1
