"""Black-box search (cross-entropy method) over the `dp_sends_all` rule's decision weights.

How much reward lies near the rule? The rule takes the argmax of its actions' values
(`sim.values.value_sends.ValueSends.features`) with its margin off the sends. This script searches
the
family ``logit = slope_type x value + bias_type`` (standby's slope 1 and bias 0 fix the scale; the
rule is slopes 1 and biases 0 / -margin / -margin for execute / intra / inter) on the team
reward of Eq. 11 directly (no credit assignment, no critic), on tuning episodes that are neither
validation nor test, then compares the best with the rule, paired, on the validation seeds.

    python bench/rule_search.py --generations 8 --out results/bench/rule_search.csv
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from configs.run import RunConfig, load_config
from sim.env import BatchEnv, Observation
from sim.evaluate import run_episodes
from sim.policies import value_rule
from sim.values.value_sends import MARGIN

NAMES = ("slope_execute", "slope_intra", "slope_inter", "bias_execute", "bias_intra", "bias_inter")
RULE = np.array([1.0, 1.0, 1.0, 0.0, -MARGIN, -MARGIN])
SPREAD = np.array([0.3, 0.3, 0.3, 0.3, 0.3, 0.3])


class WeightedRule:
    """``argmax_a slope[type_a] f_a + bias[type_a]`` over the legal actions, ``f`` the rule's
    values (`ValueSends.features`), types standby / execute / intra / inter."""

    def __init__(self, theta: np.ndarray) -> None:
        self.slope = np.concatenate([[1.0], theta[:3]])
        self.bias = np.concatenate([[0.0], theta[3:]])
        self.rule = value_rule()

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        f = self.rule.features(env, obs, raw=True)  # [B, N, N+1], unclipped
        N, g = env.N, env.group_of
        kind = np.where(g[None, :] == g[:, None], 2, 3)  # [sender, receiver]
        kind[np.arange(N), np.arange(N)] = 1
        kind = np.concatenate([np.zeros((N, 1), int), kind], axis=1)  # [N, N+1]
        logit = self.slope[kind] * f + self.bias[kind]
        logit = np.where(obs.action_mask, logit, -np.inf)
        return logit.argmax(-1)


def score(cfg: RunConfig, theta: np.ndarray, episodes: int, seed: int) -> np.ndarray:
    df = run_episodes(cfg.env, cfg.risk, WeightedRule(theta), episodes, seed)
    return df["reward"].to_numpy()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="configs/paper.toml")
    p.add_argument("--generations", type=int, default=8, help="CEM generations")
    p.add_argument("--population", type=int, default=12, help="candidates per generation")
    p.add_argument("--elite", type=int, default=4, help="candidates the next mean is taken from")
    p.add_argument("--episodes", type=int, default=16, help="tuning episodes per candidate")
    p.add_argument(
        "--tune-seed", type=int, default=10_000, help="first tuning episode (not val/test)"
    )
    p.add_argument("--val-episodes", type=int, default=64, help="validation episodes (1,000,000..)")
    p.add_argument("--seed", type=int, default=0, help="seed of the search's own draws")
    p.add_argument(
        "--out", default="results/bench/rule_search.csv", help="CSV, one row per candidate"
    )
    a = p.parse_args()
    if (
        min(a.generations, a.population, a.elite, a.episodes, a.val_episodes) < 1
        or a.elite > a.population
    ):
        p.error(
            "--generations, --population, --episodes and --val-episodes must be >= 1,"
            " and --elite between 1 and --population"
        )
    cfg = load_config(a.config)
    rng = np.random.default_rng(a.seed)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    mean, spread = RULE.copy(), SPREAD.copy()
    base = score(cfg, RULE, a.episodes, a.tune_seed)
    t0 = time.time()
    rows = [
        {
            "generation": 0,
            "candidate": 0,
            **dict(zip(NAMES, RULE, strict=True)),
            "tune_reward": base.mean(),
            "over_rule": 0.0,
        }
    ]
    print(f"rule on {a.episodes} tuning episodes: {base.mean():.1f}", flush=True)
    best, best_gain = RULE.copy(), 0.0
    for gen in range(1, a.generations + 1):
        cands = mean + spread * rng.standard_normal((a.population, len(NAMES)))
        cands[0] = mean  # the current mean is always scored
        gains = []
        for c, theta in enumerate(cands):
            gain = float((score(cfg, theta, a.episodes, a.tune_seed) - base).mean())
            gains.append(gain)
            rows.append(
                {
                    "generation": gen,
                    "candidate": c,
                    **dict(zip(NAMES, theta, strict=True)),
                    "tune_reward": base.mean() + gain,
                    "over_rule": gain,
                }
            )
            if gain > best_gain:
                best, best_gain = theta.copy(), gain
        elite = cands[np.argsort(gains)[-a.elite :]]
        mean, spread = elite.mean(0), np.maximum(elite.std(0), 0.02)
        print(
            f"generation {gen}: best {max(gains):+.1f} over the rule, mean's {gains[0]:+.1f}"
            f" ({time.time() - t0:.0f} s)",
            flush=True,
        )
        with out.open("w", newline="", encoding="utf-8") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    val_rule = score(cfg, RULE, a.val_episodes, 1_000_000)
    val_best = score(cfg, best, a.val_episodes, 1_000_000)
    d = val_best - val_rule
    half = 1.96 * d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
    print("best weights: " + ", ".join(f"{n} {v:.3f}" for n, v in zip(NAMES, best, strict=True)))
    print(
        f"validation {a.val_episodes}: rule {val_rule.mean():.1f}, best {val_best.mean():.1f}, "
        f"paired {d.mean():+.1f} ({d.mean() - half:+.1f} .. {d.mean() + half:+.1f}); CSV {out}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
