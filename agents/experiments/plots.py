"""The experiments' pictures: sweeps (completion and cost against the swept value) and bars per
method."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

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
