"""The experiments' pictures: sweeps (completion and cost against the swept value), learning
curves with the reference lines, and bars per method."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.experiments.core import REFERENCES


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sweep(
    table: Sequence[dict[str, Any]],
    xlabel: str,
    x_of: Callable[[str], float],
    path: Path,
    title: str,
) -> None:
    """Completion rate and total cost against the swept variable, one line per method."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    methods = list(dict.fromkeys(r["method"] for r in table))
    colours = {meth: f"C{i}" for i, meth in enumerate(methods)}  # same colour in both panels
    for a, m in zip(ax, ("completion_rate", "total_cost"), strict=True):
        for meth in methods:
            rs = [r for r in table if r["method"] == meth and math.isfinite(r[f"{m}_mean"])]
            if not rs:
                continue
            x = [x_of(r["point"]) for r in rs]
            style = "--" if meth in REFERENCES else "-"
            a.errorbar(
                x,
                [r[f"{m}_mean"] for r in rs],
                yerr=[r[f"{m}_std"] for r in rs],
                marker="o",
                capsize=3,
                linestyle=style,
                label=meth,
                color=colours[meth],
            )
        a.set(xlabel=xlabel, ylabel=m.replace("_", " "))
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_curves(
    curves: dict[str, list[tuple[list[float], list[float]]]],
    refs: dict[str, dict[str, float]],
    path: Path,
    title: str,
) -> None:
    """Mean eval reward against env steps per learner (band = min..max over seeds) + ref lines."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for algo, runs in curves.items():
        n = min(len(r[1]) for r in runs)
        x = np.array(runs[0][0][:n])
        y = np.array([r[1][:n] for r in runs])
        ax.plot(x, y.mean(axis=0), marker="o", label=algo)
        ax.fill_between(x, y.min(axis=0), y.max(axis=0), alpha=0.2)
    styles = (
        ":", (0, (1, 3)), (0, (5, 2, 1, 2)), (0, (2, 2)), (0, (4, 1, 1, 1)), (0, (3, 1)), "--", "-."
    )  # fmt: skip
    for name, style in zip(REFERENCES, styles, strict=True):
        ax.axhline(refs[name]["reward"], color="k", linestyle=style, linewidth=1, label=name)
    ax.set(xlabel="environment steps", ylabel="evaluation reward")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_bars(table: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """Reward and completion per method as bars with the seed std."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    names = [t["method"] for t in table]
    for a, m in zip(ax, ("reward", "completion_rate"), strict=True):
        a.bar(
            names, [t[f"{m}_mean"] for t in table], yerr=[t[f"{m}_std"] for t in table], capsize=3
        )
        a.set(ylabel=m.replace("_", " "))
        a.tick_params(axis="x", rotation=30, labelsize=7)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
