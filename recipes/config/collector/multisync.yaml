# A torchrl MultiSyncCollector: each iteration's frames gathered by `workers` processes, each with its own env
# and a copy of the policy chain (mixture + gate + oracle) rebuilt from this iteration's experts; the labels
# come back with the batch, the buffer and the learners stay here. Worker k is seeded as env k of a SerialEnv.
kind: multisync
workers: 2
