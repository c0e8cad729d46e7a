"""The calibration table of docs/model.md: every reference policy and the bound per setting."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from agents.config import load_config
from agents.sim_cli import compare

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
EPISODES = 32
SETTINGS = [[f"env.n_tasks={w}"] for w in (200, 400, 500)] + [
    [f"env.n_groups={m}", f"env.n_uavs={5 * m}", "env.n_tasks=400"] for m in range(8, 17)
]
SHOWN = ("planner", "nntm", "risk_threshold", "always_execute", "random", "bound")


def main(episodes: int = EPISODES) -> int:
    header = "| setting | " + " | ".join(SHOWN) + " | command |"
    print(header)
    print("|" + "---|" * (len(SHOWN) + 2))
    for overrides in SETTINGS:
        cfg = load_config(PAPER, overrides)
        with tempfile.TemporaryDirectory() as out:
            summaries, _, _ = compare(cfg, episodes, 0, Path(out), progress=False)
        cells = []
        for name in SHOWN:
            c, r = summaries[name]["completion_rate"]["mean"], summaries[name]["reward"]["mean"]
            cells.append(f"{c:.3f} / {r:.0f}")
        sets = " ".join(f"--set {o}" for o in overrides)
        command = f"`hamrl sim compare --config configs/paper.toml {sets} --episodes {episodes}`"
        setting = f"M={cfg.env.n_groups} N={cfg.env.n_uavs} W={cfg.env.n_tasks}"
        print(f"| {setting} | " + " | ".join(cells) + f" | {command} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]) if len(sys.argv) > 1 else EPISODES))
