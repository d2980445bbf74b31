"""Per-step cost of the MMD-IL policy chain (mixture + gate) against a plain policy that calls the oracle.

    python benchmarks/collector_overhead.py [--steps 400] [--repeats 5]

The plain policy is what a hand-written HG-DAgger step does: the learner's action, then the oracle on the
same state (a ``TensorDictSequential`` of the expert and a module calling the oracle). The chain is
``TensorDictSequential(MMDMixturePolicy(K experts), OracleIntervention(alpha=0.3, gamma=0.1))`` with K = 1
and K = 100 experts (decision trees on D_0 and on 99 small correction sets near it: the worst case for soft
routing, which blends every expert within reach) under the default soft routing and the paper's min routing.
Both run in ``env.rollout`` on the car (one env, and a ``SerialEnv`` of 8), alternating, ``--repeats``
times; the printed ratio is the median chain time over the median plain time, per step.
"""

import argparse
import statistics
import time

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import GymEnv, SerialEnv

import mmdil_envs
from torchrl_mmdil import DecisionTreeLearner, MMDIndex, MMDMixturePolicy, OracleIntervention


class _OracleCall(torch.nn.Module):
    def forward(self, observation):
        return torch.as_tensor(mmdil_envs.car_oracle(observation))


def build(k: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    env = GymEnv("mmdil/CarPedal-v0")
    env.set_seed(seed)
    demo = env.rollout(200, TensorDictModule(_OracleCall(), ["observation"], ["action"]))
    obs, act = demo["observation"], demo["action"]
    learner = DecisionTreeLearner(max_depth=8)
    index = MMDIndex()
    index.add_partition(obs)
    experts = [learner.fit(obs, act)]
    for _ in range(k - 1):  # small correction sets near D_0, as later iterations add
        o = obs[torch.randint(0, obs.shape[0], (8,), generator=g)] + 0.05 * torch.randn(8, obs.shape[-1], generator=g)
        index.add_partition(o)
        experts.append(learner.fit(o, torch.as_tensor(mmdil_envs.car_oracle(o))))
    env.close()
    return experts, index


def time_rollout(env, policy, steps: int) -> float:
    t = time.perf_counter()
    env.rollout(steps, policy, break_when_any_done=False)
    return (time.perf_counter() - t) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; median of {args.repeats} alternating runs")
    print(f"{'env':>10} {'experts':>8} {'routing':>8} {'plain ms/step':>14} {'chain ms/step':>14} {'ratio':>6} {'target':>7}")
    for env_name, make in (("car", lambda: GymEnv("mmdil/CarPedal-v0")),
                           ("serial x8", lambda: SerialEnv(8, lambda: GymEnv("mmdil/CarPedal-v0")))):
        env = make()
        for k, target, routing in ((1, 1.5, "soft"), (100, 2.0, "soft"), (100, 2.0, "min")):
            experts, index = build(k)
            plain = TensorDictSequential(experts[0], TensorDictModule(_OracleCall(), ["observation"], [("oracle", "action")]))
            chain = TensorDictSequential(MMDMixturePolicy(experts, index, routing=routing),
                                         OracleIntervention(mmdil_envs.car_oracle, alpha=0.3, gamma=0.1))
            time_rollout(env, plain, 20), time_rollout(env, chain, 20)  # warm-up
            tp, tc = [], []
            for _ in range(args.repeats):
                tp.append(time_rollout(env, plain, args.steps))
                tc.append(time_rollout(env, chain, args.steps))
            p, c = statistics.median(tp), statistics.median(tc)
            print(f"{env_name:>10} {k:>8} {routing:>8} {1e3 * p:>14.3f} {1e3 * c:>14.3f} {c / p:>6.2f} {'<= ' + str(target):>7}")
        env.close()


if __name__ == "__main__":
    main()
