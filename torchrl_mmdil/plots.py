"""Figures of the paper's car experiment from result rows (see ``experiment.py``); matplotlib, headless."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .experiment import aggregate  # noqa: E402

__all__ = ["plot_reward_per_iteration", "plot_labels_per_iteration", "plot_depth_sweep", "label"]


def label(method: str, alpha) -> str:
    return "DAgger" if method == "dagger" else f"MMD-IL a={alpha:g}"


def _series(rows, value):
    agg = aggregate(rows, ["method", "alpha", "iteration"], value)
    series: dict[tuple, list] = {}
    for a in sorted(agg, key=lambda a: a["iteration"]):
        series.setdefault((a["method"], a["alpha"]), []).append(a)
    return dict(sorted(series.items(), key=lambda kv: (kv[0][0] != "dagger", kv[0][1] or 0)))


def plot_reward_per_iteration(rows: Sequence[dict], path, oracle: tuple[float, float] | None = None,
                              title: str = "Test reward per iteration (Fig. 1)") -> Path:
    """Mean test reward per iteration, error bars = std over seeds; the oracle as a horizontal band."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for (method, alpha), pts in _series(rows, "test_reward_mean").items():
        x = [p["iteration"] for p in pts]
        ax.errorbar(x, [p["mean"] for p in pts], yerr=[p["std"] for p in pts], marker="o", ms=3, capsize=2,
                    label=label(method, alpha), ls="--" if method == "dagger" else "-")
    if oracle is not None:
        ax.axhline(oracle[0], color="k", lw=1, label="oracle")
        ax.axhspan(oracle[0] - oracle[1], oracle[0] + oracle[1], color="k", alpha=0.08)
    ax.set_xlabel("iteration")
    ax.set_ylabel("cumulative reward over T = 100 (test, noise on)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_labels_per_iteration(rows: Sequence[dict], path, cumulative: bool = True,
                              title: str = "Oracle labels (Fig. 2)") -> Path:
    """Oracle labels (cumulative by default) per iteration, mean and std over seeds."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    value = "cumulative_labels" if cumulative else "labels"
    for (method, alpha), pts in _series(rows, value).items():
        x = [p["iteration"] for p in pts]
        ax.errorbar(x, [p["mean"] for p in pts], yerr=[p["std"] for p in pts], marker="o", ms=3, capsize=2,
                    label=label(method, alpha), ls="--" if method == "dagger" else "-")
    ax.set_xlabel("iteration")
    ax.set_ylabel("cumulative oracle labels" if cumulative else "oracle labels in the iteration")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_depth_sweep(rows: Sequence[dict], path, oracle: tuple[float, float] | None = None,
                     title: str = "Tree depth vs test reward after 5 iterations (Fig. 3)") -> Path:
    """Final-iteration test reward against the trees' ``max_depth``, per method."""
    last = {}
    for r in rows:
        key = (r["method"], r.get("alpha"), r["max_depth"], r["seed"])
        if key not in last or r["iteration"] > last[key]["iteration"]:
            last[key] = r
    agg = aggregate(last.values(), ["method", "alpha", "max_depth"], "test_reward_mean")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for key in sorted({(a["method"], a["alpha"]) for a in agg}, key=lambda k: k[0] != "dagger"):
        pts = sorted((a for a in agg if (a["method"], a["alpha"]) == key), key=lambda a: a["max_depth"])
        ax.errorbar([p["max_depth"] for p in pts], [p["mean"] for p in pts], yerr=[p["std"] for p in pts],
                    marker="o", ms=3, capsize=2, label=label(*key), ls="--" if key[0] == "dagger" else "-")
    if oracle is not None:
        ax.axhline(oracle[0], color="k", lw=1, label="oracle")
    ax.set_xlabel("max depth of the decision trees")
    ax.set_ylabel("cumulative reward (test, noise on)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
