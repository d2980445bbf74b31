"""Per-step cost of the MMD-IL policy chain (mixture + gate) against a plain policy that calls the oracle.

    python benchmarks/collector_overhead.py [--steps 400] [--repeats 9]

The plain policy is what a hand-written HG-DAgger step does: the learner's action, then the oracle on the
same state (a ``TensorDictSequential`` of the expert and a module calling the oracle). The chain is
``TensorDictSequential(MMDMixturePolicy(K experts), OracleIntervention(alpha=0.3, gamma=0.1))`` with K = 1
and K = 100 experts (decision trees on D_0 and on 99 small correction sets near it: the worst case for soft
routing, which blends every expert within reach) under the default soft routing and the paper's min routing.
Both run in ``env.rollout`` on the car (one env, and a ``SerialEnv`` of 8), back to back, ``--repeats``
times; the printed times are medians per step and the ratio is the median of the paired ratios (each chain
run over the plain run just before it), which load that comes and goes on a shared machine skews least.

A third policy shows the floor that no computation sets: the plain policy plus a module that only writes
the chain's output keys (the ``("mmdil", ...)`` entries of the key contract, as constants). A rollout carries
and stacks every key it is given, so on a step as cheap as the car's those entries alone cost a share of it.
The last column is the chain with every fast path off (``torchrl_mmdil.set_fast_paths(False)``: the reference
paths), over the same plain runs.
"""

import argparse
import statistics
import time

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torchrl.envs import GymEnv, SerialEnv

import mmdil_envs
from torchrl_mmdil import DecisionTreeLearner, MMDIndex, MMDMixturePolicy, OracleIntervention, fast_paths
from torchrl_mmdil.keys import ALPHA, EXPERT, INTERVENED, LABELLED, LEARNER_ACTION, MMD, ORACLE_ACTION, QUERIED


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


class _ContractKeys(TensorDictModuleBase):
    """Writes the chain's ("mmdil", ...) keys as constants: what the key contract costs a rollout by itself."""

    def __init__(self) -> None:
        super().__init__()
        self.in_keys, self.out_keys = ["action"], [*_KEYS]

    def forward(self, td):
        batch, action = td.batch_size, td.get("action")
        flag = torch.zeros(batch, dtype=torch.bool)
        td.set(LEARNER_ACTION, action)
        td.set(ORACLE_ACTION, action)
        td.set(QUERIED, flag)
        td.set(INTERVENED, flag)
        td.set(LABELLED, flag)
        td.set(EXPERT, torch.zeros(batch, dtype=torch.long))
        td.set(MMD, torch.zeros(batch))
        td.set(ALPHA, torch.zeros(batch))
        return td


_KEYS = [LEARNER_ACTION, ORACLE_ACTION, QUERIED, INTERVENED, LABELLED, ALPHA, EXPERT, MMD]


def time_rollout(env, policy, steps: int) -> float:
    t = time.perf_counter()
    env.rollout(steps, policy, break_when_any_done=False)
    return (time.perf_counter() - t) / steps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; {args.repeats} back-to-back runs, medians")
    print(
        f"{'env':>10} {'experts':>8} {'routing':>8} {'plain ms/step':>14} {'chain ms/step':>14} {'ratio':>6} {'target':>7}"
        f" {'keys only':>10} {'fast off':>9}"
    )
    for env_name, make in (
        ("car", lambda: GymEnv("mmdil/CarPedal-v0")),
        ("serial x8", lambda: SerialEnv(8, lambda: GymEnv("mmdil/CarPedal-v0"))),
    ):
        env = make()
        for k, target, routing in ((1, 1.5, "soft"), (100, 2.0, "soft"), (100, 2.0, "min")):
            experts, index = build(k)
            plain = TensorDictSequential(
                experts[0], TensorDictModule(_OracleCall(), ["observation"], [("oracle", "action")])
            )
            keys = TensorDictSequential(*plain, _ContractKeys())
            chain = TensorDictSequential(
                MMDMixturePolicy(experts, index, routing=routing),
                OracleIntervention(mmdil_envs.car_oracle, alpha=0.3, gamma=0.1),
            )
            for policy in (plain, chain, keys):  # warm-up
                time_rollout(env, policy, 20)
            tp, tc, tk, ts = [], [], [], []
            for _ in range(args.repeats):
                tp.append(time_rollout(env, plain, args.steps))
                tc.append(time_rollout(env, chain, args.steps))
                tk.append(time_rollout(env, keys, args.steps))
                with fast_paths(False):  # the same chain on the reference paths (torchrl_mmdil.set_fast_paths)
                    ts.append(time_rollout(env, chain, args.steps))
            ratio = statistics.median(c / p for c, p in zip(tc, tp))
            floor = statistics.median(c / p for c, p in zip(tk, tp))
            slow = statistics.median(c / p for c, p in zip(ts, tp))
            p, c = statistics.median(tp), statistics.median(tc)
            print(
                f"{env_name:>10} {k:>8} {routing:>8} {1e3 * p:>14.3f} {1e3 * c:>14.3f} {ratio:>6.2f} {'<= ' + str(target):>7}"
                f" {floor:>10.2f} {slow:>9.2f}"
            )
        env.close()


if __name__ == "__main__":
    main()
