"""The calibration tables of docs/model.md: references and bounds per setting, and per eta.

``python bench/calibration_table.py [episodes]`` prints both Markdown tables and the targets at
the paper setting, and writes every per-episode row to ``results/calibration.csv``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import pandas as pd

from agents.comparison import Summaries, compare
from configs.run import POLICY_NAMES, RESEARCH_POLICY_NAMES, load_config

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
CSV = ROOT / "results" / "calibration.csv"
EPISODES = 32
SEED = 1_000_000
SETTINGS = [[f"env.n_tasks={w}"] for w in (200, 400, 500)] + [
    [f"env.n_groups={m}", f"env.n_uavs={5 * m}", "env.n_tasks=400"] for m in range(8, 17) if m != 10
]
ETAS = (0.5, 1.0, 2.0)
ALL = (*POLICY_NAMES, *RESEARCH_POLICY_NAMES)  # every rule, so that "bound >= all" means all
SHOWN = ("planner", "planner_greedy", "nntm_pays", "exec_if_pays", "nntm", "risk_threshold",
         "bound", "bound_fluid")  # fmt: skip
ETA_SHOWN = ("planner", "planner_greedy", "nntm_pays", "exec_if_pays", "nntm", "always_execute",
             "bound", "bound_fluid")  # fmt: skip


def run(overrides: list[str], episodes: int) -> tuple[Summaries, pd.DataFrame]:
    cfg = load_config(PAPER, overrides)
    with tempfile.TemporaryDirectory() as out:
        summaries, csv, _ = compare(cfg, episodes, SEED, Path(out), progress=False, names=ALL)
        rows = pd.read_csv(csv).assign(setting=" ".join(overrides) or "paper")
    return summaries, rows


def cell(summaries: Summaries, name: str) -> str:
    c, r = summaries[name]["completion_rate"]["mean"], summaries[name]["reward"]["mean"]
    return f"{c:.3f} / {r:.0f}"


def bound_holds(rows: pd.DataFrame) -> bool:
    """Whether the (tightest) bound is >= every policy's reward on every seed."""
    wide = rows.pivot_table(index="seed", columns="policy", values="reward")
    policies = [p for p in wide.columns if not p.startswith("bound")]
    return bool((wide[policies].le(wide["bound"] + 1e-6, axis=0)).all().all())


def ratio(summaries: Summaries, a: str, b: str) -> float:
    return summaries[a]["reward"]["mean"] / summaries[b]["reward"]["mean"]


def main(episodes: int = EPISODES) -> int:
    frames = []
    cols = " | ".join(SHOWN)
    print(f"| setting | {cols} | planner / bound | planner / nntm | bound >= all | s / ep. |")
    print("|" + "---|" * (len(SHOWN) + 5))
    paper: Summaries | None = None
    for overrides in SETTINGS:
        summaries, rows = run(overrides, episodes)
        frames.append(rows)
        cfg = load_config(PAPER, overrides)
        if overrides == ["env.n_tasks=400"]:
            paper = summaries
        setting = f"M={cfg.env.n_groups} N={cfg.env.n_uavs} W={cfg.env.n_tasks}"
        cells = " | ".join(cell(summaries, n) for n in SHOWN)
        print(f"| {setting} | {cells} | {ratio(summaries, 'planner', 'bound'):.3f} | "
              f"{ratio(summaries, 'planner', 'nntm'):.2f} | "
              f"{'yes' if bound_holds(rows) else 'NO'} | "
              f"{summaries['planner']['seconds']['mean']:.2f} |", flush=True)  # fmt: skip
    print()
    print(f"| eta | {' | '.join(ETA_SHOWN)} | planner / bound | bound >= all |")
    print("|" + "---|" * (len(ETA_SHOWN) + 3))
    for eta in ETAS:
        if eta == 1.0 and paper is not None:
            summaries, rows = paper, frames[1]
        else:
            summaries, rows = run([f"env.eta={eta}"], episodes)
            frames.append(rows)
        cells = " | ".join(cell(summaries, n) for n in ETA_SHOWN)
        print(f"| {eta} | {cells} | {ratio(summaries, 'planner', 'bound'):.3f} | "
              f"{'yes' if bound_holds(rows) else 'NO'} |", flush=True)  # fmt: skip
    CSV.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(frames, ignore_index=True).to_csv(CSV, index=False)
    if paper is not None:
        print()
        print(f"paper setting, eta 1.0, {episodes} episodes (seeds {SEED}..): planner / nntm "
              f"{ratio(paper, 'planner', 'nntm'):.2f} (target >= 1.3), planner / bound "
              f"{ratio(paper, 'planner', 'bound'):.3f} (target >= 0.8), planner "
              f"{paper['planner']['seconds']['mean']:.2f} s per episode")  # fmt: skip
    print(f"per-episode CSV: {CSV}")
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else EPISODES))
