"""Learning curves of finished training runs, seeds pooled, with the references beside them.

``bench/learning_curves.py`` trains its runs itself; this reads runs already trained (a run
folder's ``metrics.csv`` or a copy of it, e.g. ``docs/img/train_*.csv``), groups them by the
label before ``=``, and draws the mean validation curve of each group with its spread over
seeds, the references' rewards on the same validation episodes as dashed lines. Writes
``OUT.csv`` (the curves: label, seed, env_steps, reward), ``OUT_refs.csv`` and ``OUT.png``; prints
a table (the last and the best validation reward of each group, mean over its runs, and the mean
curve at every evaluation step) and one JSON line.

    .venv/bin/python bench/run_curves.py --config configs/paper.toml \\
        --run hamrl=runs/v30,runs/v30s1 --run hama=runs/h30,runs/h30s1 --out docs/img/curves
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from agents.experiments.curves import plot  # noqa: E402
from configs.run import load_config  # noqa: E402

REFERENCES = ("nntm", "nntm_pays", "horizon_dp", "dp_reports", "planner")


def metrics_file(path: Path) -> Path:
    """A run folder's ``metrics.csv``, or the CSV named."""
    file = path / "metrics.csv" if path.is_dir() else path
    if not file.is_file():
        raise SystemExit(f"--run {path}: no metrics.csv there (a run folder or its CSV is allowed)")
    return file


def read_runs(specs: list[str]) -> pd.DataFrame:
    """``label=path,path,..`` -> rows (algo = label, seed = position, env_steps, reward)."""
    frames = []
    for spec in specs:
        label, sep, paths = spec.partition("=")
        if not sep or not label or not paths:
            raise SystemExit(f"--run {spec!r}: expected LABEL=PATH[,PATH..]")
        for seed, path in enumerate(paths.split(",")):
            df = pd.read_csv(metrics_file(Path(path)))
            if not {"env_steps", "eval_reward"} <= set(df.columns):
                raise SystemExit(f"--run {path}: needs the env_steps and eval_reward columns")
            frames.append(
                pd.DataFrame(
                    {
                        "algo": label,
                        "seed": seed,
                        "env_steps": df["env_steps"],
                        "reward": df["eval_reward"],
                    }
                )
            )
    return pd.concat(frames, ignore_index=True)


def reference_lines(config: str, episodes: int, seed: int) -> dict[str, float]:
    """The references' mean rewards on the runs' validation episodes (``core.references``)."""
    from agents.experiments.core import references

    path = Path(config) if Path(config).is_file() else ROOT / config
    table = references(load_config(path), episodes, seed, REFERENCES)
    return {name: row["reward"] for name, row in table.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--run",
        action="append",
        required=True,
        help="LABEL=PATH[,PATH..]: runs (folders or metrics CSVs), one per seed",
    )
    parser.add_argument(
        "--config", default="configs/paper.toml", help="the runs' config, for the references"
    )
    parser.add_argument(
        "--episodes",
        type=int,
        default=16,
        help="validation episodes of the runs' evaluations (train.eval_episodes)",
    )
    parser.add_argument(
        "--seed", type=int, default=1_000_000, help="their first seed (train.eval_seed)"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "results" / "bench" / "run_curves")
    args = parser.parse_args(argv)
    curves = read_runs(args.run)
    lines = reference_lines(args.config, args.episodes, args.seed)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    curves.to_csv(args.out.with_suffix(".csv"), index=False)
    pd.DataFrame([{"policy": k, "reward": v} for k, v in lines.items()]).to_csv(
        args.out.with_name(args.out.name + "_refs.csv"), index=False
    )
    png = args.out.with_suffix(".png")
    seeds = curves.groupby("algo")["seed"].nunique()
    plot(
        curves,
        lines,
        png,
        "validation curves, " + ", ".join(f"{a}: {n} seeds" for a, n in seeds.items()),
    )
    table = {}
    for algo, part in curves.groupby("algo", sort=False):
        runs = part.groupby("seed")["reward"]
        mean = part.groupby("env_steps")["reward"].mean()
        table[algo] = {
            "seeds": int(runs.ngroups),
            "last_mean": float(runs.last().mean()),
            "best_mean": float(runs.max().mean()),
            "curve": {int(k): round(float(v), 1) for k, v in mean.items()},
        }
        print(
            f"{algo:<8} {runs.ngroups} seeds: last {table[algo]['last_mean']:.1f}, best "
            f"{table[algo]['best_mean']:.1f}; mean curve "
            + " / ".join(f"{v:.0f}" for v in mean.to_numpy())
        )
    print("references: " + ", ".join(f"{k} {v:.1f}" for k, v in lines.items()))
    print(json.dumps({"curves": table, "references": lines, "png": str(png)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
