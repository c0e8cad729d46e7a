"""Reference policies side by side on the batch simulator: per-policy evaluation with the bounds,
``compare`` (every policy on the same seeds, CSV and PNG) and the ratio tables that
``hamrl sim`` and ``bench/calibration_table.py`` print."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from configs.run import POLICY_NAMES, RunConfig


def evaluate(cfg: RunConfig, policy: str, episodes: int, seed: int, batch: int | None,
             progress: bool, time_limit: float | None = None) -> pd.DataFrame:  # fmt: skip
    """Per-episode metrics of ``policy`` on seeds ``seed .. seed + episodes - 1``.

    ``df.attrs["planner"]`` holds the planner's counters (plans, time-limit hits) where it has
    them, ``df.attrs["seconds"]`` the wall time.
    """
    from sim.evaluate import run_episodes
    from sim.policies import make_policy
    from sim.policies.planner_reward import RewardPlanner

    pol = make_policy(policy, seed)
    if isinstance(pol, RewardPlanner) and time_limit is not None:
        pol.time_limit_s = time_limit
    start = time.monotonic_ns()
    df = run_episodes(cfg.env, cfg.risk, pol, episodes, seed, batch=batch, progress=progress)
    df.attrs["seconds"] = (time.monotonic_ns() - start) / 1e9
    if isinstance(pol, RewardPlanner):
        df.attrs["planner"] = pol.stats()
    return df


def bound_figures(reward: pd.Series, bound: pd.DataFrame) -> dict[str, float]:
    """Mean bounds of the same episodes and the policy's ratio (and gap) to the tightest one."""
    tight, fluid = float(bound["reward"].mean()), float(bound["reward_fluid"].mean())
    mean = float(reward.mean())
    return {"bound_reward": tight, "bound_fluid_reward": fluid,
            "reward_over_bound": mean / tight if tight else float("nan"),
            "gap_to_bound": (tight - mean) / abs(tight) if tight else float("nan"),
            "bound_lp_solved": float(bound["lp_solved"].mean())}  # fmt: skip


def paired(ours: pd.DataFrame, theirs: pd.DataFrame, metric: str = "reward") -> dict[str, float]:
    """``ours`` against ``theirs`` on the same episodes (both one row per seed): their mean, the
    mean paired difference with its 95% half-interval (Student t), the ratio of the means and
    the episodes won (ties count half)."""
    import numpy as np

    from sim.evaluate import t975

    a = ours.set_index("seed")[metric]
    b = theirs.set_index("seed")[metric].reindex(a.index)
    if b.isna().any():
        raise ValueError("paired figures need the same episodes (seeds) on both sides")
    d = (a - b).to_numpy(dtype=float)
    n = len(d)
    half = t975(n) * float(d.std(ddof=1)) / np.sqrt(n) if n > 1 else float("nan")
    mean_b = float(b.mean())
    return {metric: mean_b, "diff": float(d.mean()), "diff_ci95": half,
            "ratio": float(a.mean()) / mean_b if mean_b else float("nan"),
            "wins": float((d > 0).sum() + 0.5 * (d == 0).sum()), "episodes": float(n)}  # fmt: skip


Summaries = dict[str, dict[str, dict[str, float]]]


def compare(cfg: RunConfig, episodes: int, seed: int, out: Path, batch: int | None = None,
            progress: bool = True, time_limit: float | None = None,
            names: Sequence[str] = POLICY_NAMES) -> tuple[Summaries, Path, Path]:  # fmt: skip
    """The policies ``names`` (every reference policy) and the bounds on the same seeds; returns
    summaries, CSV, PNG.

    ``bound`` is the tightest bound (LP), ``bound_fluid`` the loosest; ``seconds`` per policy.
    """
    from sim.evaluate import summarise
    from sim.policies.bound import bound_episodes

    frames = []
    summaries: Summaries = {}
    iterator: Sequence[str] = names
    if progress:
        from tqdm import tqdm

        iterator = tqdm(names, desc="policies", unit="policy", leave=False)
    for name in iterator:
        df = evaluate(cfg, name, episodes, seed, batch, progress=False, time_limit=time_limit)
        frames.append(df.assign(policy=name))
        summaries[name] = summarise(df)
        summaries[name]["seconds"] = {"mean": df.attrs["seconds"] / episodes}
    bound = bound_episodes(cfg.env, cfg.risk, episodes, seed)
    fluid = bound.assign(reward=bound["reward_fluid"])
    frames.append(bound.drop(columns=["reward_fluid", "lp_solved"]).assign(policy="bound"))
    frames.append(fluid.drop(columns=["reward_fluid", "lp_solved"]).assign(policy="bound_fluid"))
    summaries["bound"] = summarise(bound)
    summaries["bound_fluid"] = summarise(fluid)
    out.mkdir(parents=True, exist_ok=True)
    csv = out / "compare.csv"
    pd.concat(frames, ignore_index=True).to_csv(csv, index=False)
    png = out / "compare.png"
    plot_compare(summaries, png, f"{cfg.env.n_uavs} UAVs, {cfg.env.n_groups} groups, "
                 f"{cfg.env.n_tasks} tasks, {episodes} episodes")  # fmt: skip
    return summaries, csv, png


def plot_compare(summaries: dict[str, dict[str, dict[str, float]]], png: Path, title: str) -> None:
    """Bar chart of completion rate and reward with 95% intervals, one bar per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summaries)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, metric, label in zip(
        axes, ("completion_rate", "reward"), ("task completion rate", "team reward"), strict=True
    ):
        means = [summaries[n][metric]["mean"] for n in names]
        half = [(summaries[n][metric]["ci95_high"] - summaries[n][metric]["ci95_low"]) / 2
                for n in names]  # fmt: skip
        colours = ["tab:gray" if n.startswith("bound") else "tab:blue" for n in names]
        ax.bar(names, means, yerr=half, capsize=4, color=colours)
        ax.set_title(label)
        ax.tick_params(axis="x", rotation=30)
        ax.axhline(0.0, color="black", linewidth=0.6)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def ratios(summaries: Summaries, name: str) -> dict[str, float]:
    """Mean reward of ``name`` over the planner's and over the (tightest) bound's."""
    mean = summaries[name]["reward"]["mean"]
    out = {}
    for ref in ("planner", "bound"):
        if ref in summaries:
            den = summaries[ref]["reward"]["mean"]
            out[f"reward_over_{ref}"] = mean / den if den else float("nan")
    return out


def ratio_table(summaries: Summaries) -> str:
    """One line per reference: mean reward, ratios to the planner and the bound, s / episode."""
    lines = [f"{'policy':<16}{'reward':>10}{'/ planner':>11}{'/ bound':>9}{'s / ep.':>9}"]
    for name in summaries:
        r = ratios(summaries, name)
        sec = summaries[name].get("seconds", {}).get("mean", float("nan"))
        lines.append(f"{name:<16}{summaries[name]['reward']['mean']:>10.1f}"
                     f"{r.get('reward_over_planner', float('nan')):>11.3f}"
                     f"{r.get('reward_over_bound', float('nan')):>9.3f}{sec:>9.2f}")  # fmt: skip
    return "\n".join(lines)
