"""What the `dp_sends_all` rule leaves to foresight and to coordination, on paired episodes.

A learner that reads the rule's values (`train.value_features`) can only beat the rule with what
the values do not carry. This script measures two such things by giving the rule them directly:

- **foresight**: the same rule on the true coming risk (`env.state.risk`, the planner's window)
  instead of its cautious forecast from the last L values: what a perfect forecast is worth to it;
- **paired sends**: the senders' choices resolved centrally each step, best send first: a
  receiver takes at most one task, and an agent that receives does not send (nor sends to a
  sender); a sender that loses its receiver takes its next best one above the margin, else its
  own DP action. The rule's senders do not see each other (`sim.values.value_sends`), so several may
  send to one receiver; this is what that costs.

Both are central information (neither runs in the swarm); they bound what a local learner could
add on top of the values.

    python bench/rule_limits.py --episodes 64 --seed 1000000 --out results/bench/rule_limits.csv
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from configs.run import load_config
from sim.env import BatchEnv, Observation
from sim.evaluate import run_episodes
from sim.policies import value_rule
from sim.values.value_sends import ValueSends


class TrueRisk:
    """A ``ForecastCache`` stand-in whose window is the true risk (the future included)."""

    def window(self, env: BatchEnv) -> np.ndarray:
        assert env.state is not None
        return env.state.risk


def with_foresight(rule: ValueSends) -> ValueSends:
    """``rule`` reading the true coming risk instead of its forecast."""
    rule.forecast = TrueRisk()  # type: ignore[assignment]
    return rule


class PairedSends:
    """The rule with its sends resolved centrally (module docstring); ``changed`` counts the
    agents whose action the resolution changed."""

    def __init__(self, rule: ValueSends) -> None:
        self.rule, self.changed = rule, 0

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        score, gain, can = self.rule._choices(env, obs)
        acts = self.rule._actions(score, gain, can)
        B, N = gain.shape
        idle = self.rule._actions(np.full_like(score, -np.inf), gain, can)  # no send: the fallback
        for b in range(B):
            pairs = np.argwhere(score[b] > self.rule.margin)  # [sender, receiver], finite only
            if len(pairs) == 0:
                continue
            order = np.argsort(-score[b][pairs[:, 0], pairs[:, 1]], kind="stable")
            busy = np.zeros(N, bool)  # sends or receives this step
            row = idle[b].copy()
            for i, j in pairs[order]:
                if not busy[i] and not busy[j]:
                    row[i], busy[i], busy[j] = j + 1, True, True
            self.changed += int((row != acts[b]).sum())
            acts[b] = row
        return acts


VARIANTS = ("rule", "foresight", "paired", "paired_foresight")


def make(name: str) -> PairedSends | ValueSends:
    rule = with_foresight(value_rule()) if name.endswith("foresight") else value_rule()
    return PairedSends(rule) if name.startswith("paired") else rule


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="configs/paper.toml")
    p.add_argument("--episodes", type=int, default=64, help="paired episodes")
    p.add_argument("--seed", type=int, default=1_000_000, help="first episode seed (validation)")
    p.add_argument(
        "--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}"
    )
    p.add_argument(
        "--out", default="results/bench/rule_limits.csv", help="CSV, one row per episode"
    )
    a = p.parse_args()
    names = [v for v in a.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad or not names or a.episodes < 2:
        p.error(f"--variants {a.variants!r}: each one of {', '.join(VARIANTS)}; --episodes >= 2")
    cfg = load_config(a.config)
    rows, base = [], None
    for name in ["rule", *[v for v in names if v != "rule"]]:
        t0 = time.time()
        policy = make(name)
        df = run_episodes(cfg.env, cfg.risk, policy, a.episodes, a.seed)
        r = df["reward"].to_numpy()
        base = r if base is None else base
        d = r - base
        half = 1.96 * d.std(ddof=1) / np.sqrt(len(d))
        extra = f", {policy.changed} actions changed" if isinstance(policy, PairedSends) else ""
        print(
            f"{name:17s} {r.mean():8.1f} / {df['completion_rate'].mean():.3f}  against the rule"
            f" {d.mean():+7.1f} ({d.mean() - half:+.1f} .. {d.mean() + half:+.1f}),"
            f" {int((d > 0).sum())} won ({time.time() - t0:.0f} s{extra})",
            flush=True,
        )
        rows.append(df.assign(variant=name))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    pd.concat(rows).to_csv(out, index=False)
    print(f"CSV {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
