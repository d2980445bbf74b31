"""Figures of the paper's car experiment from result rows (see ``experiment.py``); matplotlib, headless."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .experiment import aggregate  # noqa: E402
from .methods import LABELS, MethodName, method_label  # noqa: E402

__all__ = [
    "plot_reward_per_iteration",
    "plot_labels_per_iteration",
    "plot_depth_sweep",
    "plot_intervention_ratio",
    "plot_image_grid",
    "plot_label_curves",
    "label",
]


def label(method: str, alpha) -> str:
    name = LABELS.get(method, method)
    return f"{name} α={alpha:g}" if MethodName.parse(method).is_mmdil and alpha else name


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def _style(i: int, n: int, method: str) -> dict:
    """Series i of n: its own marker, dashed for DAgger, and a small x offset (``dodge``) so series that
    coincide (e.g. MMD-IL at several alpha with the same labels) stay distinguishable."""
    return {
        "marker": _MARKERS[i % len(_MARKERS)],
        "ms": 4,
        "capsize": 2,
        "ls": "--" if method == "dagger" else "-",
        "dodge": (i - (n - 1) / 2) * 0.06,
    }


def _errorbar(ax, x, pts, i, n, method, label_text):
    st = _style(i, n, method)
    dodge = st.pop("dodge")
    ax.errorbar([v + dodge for v in x], [p["mean"] for p in pts], yerr=[p["std"] for p in pts], label=label_text, **st)


def _oracle(ax, oracle, band: bool = True) -> None:
    """The oracle as a line (and its std as a band), kept off the frame by a margin."""
    if oracle is None:
        return
    ax.axhline(oracle[0], color="k", lw=1, label="oracle")
    if band:
        ax.axhspan(oracle[0] - oracle[1], oracle[0] + oracle[1], color="k", alpha=0.08)
    lo, hi = ax.get_ylim()
    pad = 0.06 * (hi - lo)
    ax.set_ylim(min(lo, oracle[0] - oracle[1] - pad), max(hi, oracle[0] + oracle[1] + pad))


def _series(rows, value):
    agg = aggregate(rows, ["method", "alpha", "iteration"], value)
    series: dict[tuple, list] = {}
    for a in sorted(agg, key=lambda a: a["iteration"]):
        series.setdefault((a["method"], a["alpha"]), []).append(a)
    return dict(sorted(series.items(), key=lambda kv: (kv[0][0] != "dagger", kv[0][1] or 0)))


def plot_reward_per_iteration(
    rows: Sequence[dict],
    path,
    oracle: tuple[float, float] | None = None,
    title: str = "Test reward per iteration (Fig. 1)",
) -> Path:
    """Mean test reward per iteration, error bars = std over seeds; the oracle as a horizontal band."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    series = _series(rows, "test_reward_mean")
    for i, ((method, alpha), pts) in enumerate(series.items()):
        _errorbar(ax, [p["iteration"] for p in pts], pts, i, len(series), method, label(method, alpha))
    _oracle(ax, oracle)
    ax.set_xlabel("iteration")
    ax.set_ylabel("cumulative reward over T = 100 (test, noise on)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_labels_per_iteration(
    rows: Sequence[dict], path, cumulative: bool = True, title: str = "Oracle cost (Fig. 2)"
) -> Path:
    """Oracle labels (answers trained on) and, where the rows have them, oracle queries (answers asked
    for), cumulative by default, per iteration; mean and std over seeds. The paper's "demonstration
    actions" may be either."""
    panels = [("labels", "cumulative_labels" if cumulative else "labels")]
    if any("cumulative_queries" in r for r in rows):
        panels.append(("queries", "cumulative_queries" if cumulative else "queries"))
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 4.2), squeeze=False)
    for ax, (what, value) in zip(axes[0], panels):
        series = _series(rows, value)
        for i, ((method, alpha), pts) in enumerate(series.items()):
            _errorbar(ax, [p["iteration"] for p in pts], pts, i, len(series), method, label(method, alpha))
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"cumulative oracle {what}" if cumulative else f"oracle {what} in the iteration")
        ax.set_yscale("symlog", linthresh=100)
        ax.set_title(f"{title}: {what}")
        ax.legend(fontsize=8)
    return _save(fig, path)


def plot_depth_sweep(
    rows: Sequence[dict],
    path,
    oracle: tuple[float, float] | None = None,
    title: str = "Tree depth vs test reward after 5 iterations (Fig. 3)",
) -> Path:
    """Final-iteration test reward against the trees' ``max_depth``, per method."""
    last = {}
    for r in rows:
        key = (r["method"], r.get("alpha"), r["max_depth"], r["seed"])
        if key not in last or r["iteration"] > last[key]["iteration"]:
            last[key] = r
    agg = aggregate(last.values(), ["method", "alpha", "max_depth"], "test_reward_mean")
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    keys = sorted({(a["method"], a["alpha"]) for a in agg}, key=lambda k: k[0] != "dagger")
    for i, key in enumerate(keys):
        pts = sorted((a for a in agg if (a["method"], a["alpha"]) == key), key=lambda a: a["max_depth"])
        _errorbar(ax, [p["max_depth"] for p in pts], pts, i, len(keys), key[0], label(*key))
    _oracle(ax, oracle)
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


def plot_intervention_ratio(rows: Sequence[dict], path, title: str) -> Path:
    """Oracle intervention ratio |S*|/T of the assisted test runs per iteration, per method.

    Error bars: the std over test runs (averaged over seeds when there are several)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    methods = sorted({r["method"] for r in rows}, key=lambda m: (m != "dagger", m))
    for i, method in enumerate(methods):
        sel = [r for r in rows if r["method"] == method]
        mean = aggregate(sel, ["iteration"], "intervention_ratio_mean")
        std = {a["iteration"]: a["mean"] for a in aggregate(sel, ["iteration"], "intervention_ratio_std")}
        mean.sort(key=lambda a: a["iteration"])
        pts = [{"mean": a["mean"], "std": std[a["iteration"]]} for a in mean]
        _errorbar(ax, [a["iteration"] for a in mean], pts, i, len(methods), method, label(method, 0.0))
    ax.set_xlabel("iteration")
    ax.set_ylabel("oracle intervention ratio |S*| / T (test runs)")
    ax.set_ylim(bottom=0)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_image_grid(images: Sequence, titles: Sequence[str], path, ncols: int = 1, title: str = "") -> Path:
    """Images (H x W x 3 uint8) in a grid with a title each."""
    n = len(images)
    nrows = (n + ncols - 1) // ncols
    h, w = images[0].shape[:2]
    fig, axes = plt.subplots(nrows, ncols, figsize=(ncols * 6.0, nrows * 6.0 * h / w + 0.6), squeeze=False)
    for ax in axes.reshape(-1):
        ax.axis("off")
    for ax, img, t in zip(axes.reshape(-1), images, titles):
        ax.imshow(img)
        ax.set_title(t, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def plot_label_curves(
    curves_by_learner: dict,
    path,
    title: str,
    oracle: float | None = None,
    ylabel: str = "test return",
    higher_is_better: bool = True,
    xlabel: str = "cumulative oracle labels (answers trained on)",
) -> Path:
    """Test metric vs cumulative oracle labels (or queries: ``xlabel``), one panel per learner, one line per
    method (mean over seeds, band: std over seeds). ``curves_by_learner``: learner -> ``label_efficiency.curves(...)``."""

    n = len(curves_by_learner)
    fig, axes = plt.subplots(1, n, figsize=(6.0 * n, 4.2), squeeze=False)
    styles = {
        "mmdil": ("C3", "-", "o"),
        "mmdil_paper": ("C1", "--", "s"),
        "hgdagger": ("C2", "-.", "^"),
        "dagger": ("C0", "-", "D"),
        "bc": ("C7", ":", "v"),
    }
    for ax, (learner, curves) in zip(axes[0], curves_by_learner.items()):
        for m, (x, y, s) in curves.items():
            c, ls, mk = styles.get(m, (None, ":" if MethodName.parse(m).rate == "0.05" else "-", "."))
            ax.plot(x, y, color=c, linestyle=ls, marker=mk, markersize=4, label=method_label(m))
            lo = [a - b for a, b in zip(y, s)]
            hi = [a + b for a, b in zip(y, s)]
            ax.fill_between(x, lo, hi, color=c, alpha=0.15, linewidth=0)
        if oracle is not None:
            ax.axhline(
                oracle, color="k", linewidth=1, linestyle=":", label="oracle" if higher_is_better else "oracle (0)"
            )
        ax.set_xscale("symlog", linthresh=100)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}, {learner}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return _save(fig, path)
