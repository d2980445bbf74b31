"""How often the privileged oracle reaches the goal without collision, and how smoothly.

    python benchmarks/wheelchair_oracle.py [--seeds 200]

Per variant: successes / seeds, collisions, track departures, timeouts, mean steps to the goal, mean
minimum clearance, and mean |change of the turn command| per step (wiggling).
"""

import argparse

import numpy as np

from mmdil_envs import WheelchairEnv, navigation_oracle


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=200)
    args = ap.parse_args()
    for variant in ("static", "pedestrian"):
        env = WheelchairEnv(variant)
        res = {"success": 0, "collision": 0, "out_of_track": 0, "timeout": 0}
        steps, clear, dturn, failed = [], [], [], []
        for seed in range(args.seeds):
            obs, info = env.reset(seed=seed)
            turns, cmin = [], np.inf
            for t in range(env.max_steps):  # noqa: B007 - t is the episode length after the loop
                a = navigation_oracle(obs["oracle_state"])
                turns.append(a[1])
                obs, _, term, trunc, info = env.step(a)
                cmin = min(cmin, info["clearance"])
                if term or trunc:
                    break
            for k in ("success", "collision", "out_of_track"):
                res[k] += bool(info[k])
            if not (info["success"] or info["collision"] or info["out_of_track"]):
                res["timeout"] += 1
            if info["success"]:
                steps.append(t + 1)
            else:
                failed.append(seed)
            clear.append(cmin)
            dturn.append(np.abs(np.diff(turns)).mean())
        print(
            f"{variant}: success {res['success']}/{args.seeds} ({res['success'] / args.seeds:.1%}), "
            f"collisions {res['collision']}, track departures {res['out_of_track']}, timeouts {res['timeout']}; "
            f"mean steps to goal {np.mean(steps):.0f}, mean min clearance {np.mean(clear):.2f} m, "
            f"mean |d turn| {np.mean(dturn):.3f}/step; failed seeds {failed[:10]}",
            flush=True,
        )
        env.close()


if __name__ == "__main__":
    main()
