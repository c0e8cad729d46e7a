"""The bandwidth experiment's points (no messages, then each d_msg x bits x inter-group budget),
a shipped actor's run through the process swarm at one of them, and the picture."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bus.quant import payload_bytes
from configs.run import RunConfig, replace
from learner.runtime.message_budget import MSG_OVERHEAD_BYTES


def points(cfg: RunConfig, budgets: list[float], bits: list[int], dmsg: list[int]) -> list[dict]:
    """Every ablation point: (label, budget section changes, nominal bytes/step per leader)."""
    out: list[dict[str, Any]] = [
        {"label": "none", "budget": {"no_messages": True}, "bytes_per_step": 0.0}
    ]
    for d in dmsg:
        for b in bits:
            base = {
                "d_msg": d,
                "bits": b,
                "min_bits": min(cfg.budget.min_bits, b),
                "no_messages": False,
            }
            full = int(payload_bytes(d, b)) + MSG_OVERHEAD_BYTES
            for rate in budgets:
                per_step = full if rate == 0 else min(full, rate * cfg.budget.step_s)
                label = f"d{d}-b{b}-" + ("unlimited" if rate == 0 else f"{rate:g}Bps")
                out.append(
                    {
                        "label": label,
                        "budget": {**base, "inter_bytes_per_s": rate},
                        "bytes_per_step": float(per_step),
                        "d_msg": d,
                        "bits": b,
                        "rate": rate,
                    }
                )
    return out


def run_swarm_point(cfg: RunConfig, actor: Path, run_dir: Path) -> dict[str, float]:
    """A shipped actor (``models/<name>``) through the process swarm at ``cfg`` (its budget one
    point's), no learner, into ``run_dir``: the mean reward and completion of its
    ``swarm.episodes`` episodes."""
    from agents.run_swarm import run_swarm

    c = replace(cfg, swarm={"learn": False})
    weights = str(actor / "actor.npz")
    summary = run_swarm(c, run_dir, policy="actor", weights=weights, record=False)
    return {"reward": summary["mean_reward"], "completion_rate": summary["mean_completion_rate"]}


def series(label: str) -> str:
    """The line a point is drawn on: its message width and bits (``d8-b4``), or ``none``."""
    return "none" if label == "none" else label.rsplit("-", 1)[0]


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Reward and completion against the bytes per step, one line per message width and bits
    (the mean over seeds, their std as bars), no messages as a dashed line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    df = pd.DataFrame(rows)
    g = df.groupby(["label", "bytes_per_step"], as_index=False)[["reward", "completion_rate"]]
    stats = g.agg(["mean", "std"]).reset_index()
    stats.columns = ["_".join(c).strip("_") for c in stats.columns]
    stats["series"] = [series(lab) for lab in stats["label"]]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for a, metric in zip(ax, ["reward", "completion_rate"], strict=True):
        for name, part in stats.groupby("series", sort=False):
            if name == "none":
                a.axhline(part[f"{metric}_mean"].iloc[0], color="gray", linestyle="--",
                          label="no messages")  # fmt: skip
                continue
            part = part.sort_values("bytes_per_step")
            d, b = name.split("-")
            a.errorbar(
                part["bytes_per_step"], part[f"{metric}_mean"],
                yerr=part[f"{metric}_std"].fillna(0), marker="o", capsize=3,
                label=f"{d[1:]} values, {b[1:]} bits",
            )  # fmt: skip
        a.set(xlabel="inter-group bytes per step per leader", ylabel=metric.replace("_", " "))
        if (stats["bytes_per_step"] > 0).any():
            a.set_xscale("log")
    ax[0].legend(fontsize=7)
    fig.suptitle("bandwidth ablation: the budget's bytes per step, by message bits")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
