"""Steps/s of one MMD-IL iteration's collection on the wheelchair with 1, 2 and 4 worker processes.

    python benchmarks/collection_scaling.py [--frames 600] [--repeats 3]

The policy chain is what an iteration runs: the mixture (one decision-tree expert trained on an oracle
demonstration) and the gate at alpha = 0 asking the privileged navigation oracle at every step. "single" is
one torchrl Collector in this process (``collect``); "workers=n" a MultiSyncCollector of n processes
(``collect_workers``), built afresh as every iteration builds it, so its process start-up is in the time;
"warm, n" is the same collector's second batch (the workers already up). "ray, n" is ``RayWorkers(n)``'s
collection (torchrl RayCollector on a local Ray instance): "first" the first iteration's (actors started),
"kept" a later iteration's on the kept workers (new chain and seeds sent, envs reset: what every
iteration after the first costs). Printed side by side in one run, median of ``--repeats``, with the
ratio to the single-process figure; ``--no-ray`` leaves the Ray rows out.
"""

import argparse
import functools
import os
import statistics
import time

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import GymEnv

import mmdil_envs
from torchrl_mmdil import DecisionTreeLearner, MMDIndex, MMDMixturePolicy, OracleIntervention, oracle_demonstrations
from torchrl_mmdil.collection import PolicyChain, collect, collect_workers

ENV_ID = "mmdil_envs:mmdil/WheelchairStatic-v0"  # importable by name in spawned workers


def make_env():
    return GymEnv(ENV_ID)


def build():
    oracle = TensorDictModule(mmdil_envs.navigation_oracle, in_keys=["oracle_state"], out_keys=["action"])
    env = make_env()
    demo = oracle_demonstrations(env, oracle, 150, seed=0)
    index = MMDIndex()
    index.add_partition(demo["observation"])
    expert = DecisionTreeLearner().fit(demo["observation"], demo["action"])
    chain = PolicyChain(  # declares its outputs: no collector calls it (asks the oracle) when it is built
        env, MMDMixturePolicy([expert], index, routing="soft"), OracleIntervention(oracle, alpha=0.0, gamma=0.2)
    )
    return env, chain


def warm_batch(chain, frames: int, n: int):
    """The second batch of one MultiSyncCollector of n workers (start-up excluded); returns that batch."""
    from torchrl.collectors import MultiSyncCollector
    from torchrl.weight_update import SharedMemWeightSyncScheme

    col = MultiSyncCollector(
        [make_env] * n,
        chain,
        frames_per_batch=frames,
        total_frames=-1,
        auto_register_policy_transforms=False,
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )
    try:
        it = iter(col)
        next(it)
        t = time.perf_counter()
        batch = next(it)
        warm_batch.elapsed = time.perf_counter() - t
    finally:
        col.shutdown()
    return batch


def ray_batch(chain, frames: int, n: int, kept: bool):
    """One iteration over ``RayWorkers(n)``: the first round (actors started) or a later one (kept)."""
    from torchrl_mmdil import RayWorkers
    from torchrl_mmdil.distributed import RayRounds

    rounds = RayRounds(make_env, RayWorkers(n, actor_options={"num_cpus": min(1.0, os.cpu_count() / n)}))
    try:
        t = time.perf_counter()
        batch = rounds.batch(chain, frames, 1)
        if kept:
            t = time.perf_counter()
            batch = rounds.batch(chain, frames, 2)
        ray_batch.elapsed = time.perf_counter() - t
    finally:
        rounds.close()
    return batch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-ray", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    env, chain = build()
    print(
        f"wheelchair (static), {args.frames} frames per iteration, {os.cpu_count()} CPU cores, median of {args.repeats}"
    )
    print(f"{'collection':>16} {'s/iteration':>12} {'steps/s':>9} {'vs single':>10}")
    runs = {"single": lambda: collect(env, chain, args.frames, seed=1)}
    for n in (2, 4):
        runs[f"workers={n}"] = functools.partial(collect_workers, make_env, chain, args.frames, 1, n)
    for n in (2, 4):
        runs[f"warm, {n}"] = functools.partial(warm_batch, chain, args.frames, n)
    if not args.no_ray:
        import ray

        t = time.perf_counter()
        ray.init(num_cpus=os.cpu_count(), include_dashboard=False, logging_level="warning", log_to_driver=False)
        print(f"(a local Ray instance started in {time.perf_counter() - t:.1f} s, once)")
        for n in (2, 4):
            runs[f"ray, {n}, first"] = functools.partial(ray_batch, chain, args.frames, n, False)
            runs[f"ray, {n}, kept"] = functools.partial(ray_batch, chain, args.frames, n, True)
    base = None
    for name, run in runs.items():
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            batch = run()
            elapsed = time.perf_counter() - t
            times.append(
                warm_batch.elapsed
                if name.startswith("warm")
                else ray_batch.elapsed
                if name.startswith("ray")
                else elapsed
            )
            assert batch.batch_size.numel() == args.frames
        t = statistics.median(times)
        base = base or t
        print(f"{name:>16} {t:>12.2f} {args.frames / t:>9.0f} {base / t:>9.2f}x", flush=True)
    env.close()


if __name__ == "__main__":
    main()
