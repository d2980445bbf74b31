"""Writes ``tests/data/lerobot_reference/`` with lerobot's own writer (``LeRobotDataset.create`` / ``add_frame`` /
``save_episode`` / ``finalize``): the reference that ``tests/test_lerobot.py`` holds this library's LeRobot export and
import against. Needs lerobot (see ``.ci/lerobot``); the committed copy was written with lerobot 0.4.4.

    python tests/data/make_lerobot_reference.py
"""

import shutil
from pathlib import Path

import numpy as np

ROOT = Path(__file__).parent / "lerobot_reference"
FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (3,), "names": None},
    "action": {"dtype": "float32", "shape": (2,), "names": None},
    "intervention": {"dtype": "bool", "shape": (1,), "names": None},
    "novelty": {"dtype": "float32", "shape": (1,), "names": None},
}


def frame(episode: int, t: int) -> dict:
    """Frame t of episode e: values anyone can recompute (the test does)."""
    return {
        "observation.state": np.array([episode, t, 10 * episode + t], np.float32),
        "action": np.array([t / 4, -episode], np.float32),
        "intervention": np.array([t % 2 == 0]),
        "novelty": np.array([np.nan if t == 0 else t / 8], np.float32),
        "task": "reach the goal",
    }


if __name__ == "__main__":
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shutil.rmtree(ROOT, ignore_errors=True)
    ds = LeRobotDataset.create("torchrl_mmdil/reference", fps=10, root=ROOT, features=FEATURES, use_videos=False)
    for episode, length in enumerate((4, 5)):
        for t in range(length):
            ds.add_frame(frame(episode, t))
        ds.save_episode()
    ds.finalize()
    print(f"wrote {ROOT}")
