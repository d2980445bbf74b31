# torchrl's RayCollector: `workers` Ray workers (actors), kept for the whole run, each with its own env; every
# iteration sends them the new policy chain (mixture + gate + oracle) and the env seeds, and the labels come back
# with the batch; the buffer and the learners stay here. Worker k is seeded as env k of a SerialEnv.
# address: null starts a local Ray instance (or joins $RAY_ADDRESS); "auto" joins a running `ray start --head`.
kind: ray
workers: 2
address: null
cpus_per_worker: 1
