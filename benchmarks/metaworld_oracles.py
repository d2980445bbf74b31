"""Each Meta-World task's scripted expert on the benchmark's test episodes: python benchmarks/metaworld_oracles.py

For every task of ``mmdil_envs.metaworld.TASKS``: the expert (``MetaWorldOracle``) drives ``episodes`` episodes of
``GymEnv("mmdil/MetaWorld-v0", task=...)`` from ``reset(seed=seed + j)`` (the label-efficiency benchmark's test
episodes: seed 10000, 10 episodes); prints its success rate, the mean episode length (an episode ends at success
or at 150 steps) and the env steps per second, and writes them to ``benchmarks/results/metaworld_oracles.md``
(``out=...``). Needs the ``[metaworld]`` extra.
"""

import sys
import time
from pathlib import Path

from torchrl.envs import GymEnv
from torchrl.envs.libs.gym import default_info_dict_reader

from mmdil_envs.metaworld import HORIZON, TASKS, MetaWorldOracle

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))  # mmdil_recipes (not installed)

from mmdil_recipes.experiment import write_markdown
from torchrl_mmdil import evaluate


def main(episodes: int = 10, seed: int = 10_000, out: str = "benchmarks/results/metaworld_oracles.md") -> str:
    lines = [
        f"Meta-World experts on {episodes} test episodes (reset(seed={seed} + j)), horizon {HORIZON}, "
        "an episode ending at success.",
        "",
        "| task | expert success rate | mean episode length | env steps / s (expert driving) |",
        "|---|---|---|---|",
    ]
    for task in TASKS:
        env = GymEnv("mmdil/MetaWorld-v0", task=task)
        env.set_info_dict_reader(default_info_dict_reader(["success"]))
        start = time.perf_counter()
        res = evaluate(MetaWorldOracle(task), env, episodes, HORIZON, seed=seed, details=True)
        wall = time.perf_counter() - start
        steps = int(res["length"].sum())
        lines.append(
            f"| {task} | {res['success'].mean().item():.2f} | {res['length'].float().mean().item():.1f} | "
            f"{steps / wall:,.0f} |"
        )
    return write_markdown(lines, out)


if __name__ == "__main__":
    kw = dict(a.split("=", 1) for a in sys.argv[1:])
    print(
        main(
            int(kw.get("episodes", 10)),
            int(kw.get("seed", 10_000)),
            kw.get("out", "benchmarks/results/metaworld_oracles.md"),
        )
    )
