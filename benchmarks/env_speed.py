"""Steps/s of the wheelchair envs (sensor included) and the oracle's cost per call.

    python benchmarks/env_speed.py [--steps 2000]

Prints, per variant: env.step alone (random actions, resets excluded), the oracle alone (one state per
call, and a batch of 64 states per call), the test-time danger check (one state per call), env.step +
oracle (what a collector does with alpha = 0), and the ratio of the step rate to the 500 steps/s target.
"""

import argparse
import time

import numpy as np

from mmdil_envs import WheelchairEnv, imminent_danger, navigation_oracle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args()
    print(
        f"{'variant':>11} {'step/s':>8} {'vs 500':>7} {'oracle us/call':>15} {'oracle us/state (B=64)':>23} {'danger us/call':>15} {'step+oracle/s':>14}"
    )
    for variant in ("static", "pedestrian"):
        env = WheelchairEnv(variant)
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=0)
        states, t_step, n = [], 0.0, 0
        while n < args.steps:
            a = rng.uniform([0.3, 0.3], [1.0, 0.7])
            t = time.perf_counter()
            obs, _, term, trunc, _ = env.step(a)
            t_step += time.perf_counter() - t
            n += 1
            states.append(obs["oracle_state"])
            if term or trunc:
                obs, _ = env.reset(seed=n)
        states = np.array(states)
        navigation_oracle(states[0])  # warm-up
        t = time.perf_counter()
        for s in states[:500]:
            navigation_oracle(s)
        t_or = (time.perf_counter() - t) / 500
        t = time.perf_counter()
        for k in range(0, 640, 64):
            navigation_oracle(states[k : k + 64])
        t_or64 = (time.perf_counter() - t) / 640
        acts = rng.uniform(0, 1, (500, 2))
        t = time.perf_counter()
        for s, a in zip(states[:500], acts):
            imminent_danger(s, a)
        t_danger = (time.perf_counter() - t) / 500
        obs, _ = env.reset(seed=0)
        t, m = time.perf_counter(), 0
        while m < args.steps // 2:
            obs, _, term, trunc, _ = env.step(navigation_oracle(obs["oracle_state"]))
            m += 1
            if term or trunc:
                obs, _ = env.reset(seed=m)
        t_both = (time.perf_counter() - t) / m
        print(
            f"{variant:>11} {n / t_step:8.0f} {n / t_step / 500:6.2f}x {t_or * 1e6:15.0f} {t_or64 * 1e6:23.1f} {t_danger * 1e6:15.0f} {1 / t_both:14.0f}"
        )
        env.close()


if __name__ == "__main__":
    main()
