"""Every offline method on every log: the table of docs/replay.md, "Training from a recording".

Each row is one set of recordings (``--log NAME=FILE[,FILE...]``); each method (``bc``, ``awbc``,
``maddpg``) learns from it by ``hamrl replay train`` with the defaults, and its paired evaluation
on the held-out seeds is one CSV row: the learnt reward, the behaviour's, NNTM's, random's, the
ratio to the behaviour and to NNTM, the normalised score, the wall time. The recordings are made
beforehand (docs/replay.md gives the commands)::

    python bench/offline_table.py --log demo-hamrl=runs/log_demo/traffic.mcap \\
        --log "nntm eps 0.2"=runs/log_nntm02/traffic.mcap --out results/bench/offline_table.csv
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from pathlib import Path

from swarm_common import appending_csv

FIELDS = (
    "log", "method", "learnt", "behaviour", "best_behaviour", "best_behaviour_reward", "nntm",
    "random", "x_behaviour", "x_best", "x_nntm", "score", "wall_s", "steps_used", "note",
)  # fmt: skip


def run(name: str, files: list[str], method: str, out: Path, extra: list[str]) -> dict:
    folder = out.parent / "offline_models" / f"{name.replace(' ', '_')}-{method}"
    cmd = [sys.executable, "-m", "agents.cli", "replay", "train", *files, "--method", method,
           "--out", str(folder), "--json", "--no-progress", *extra]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:  # a method this log's actor cannot take: its one-line reason
        lines = done.stderr.strip().splitlines()
        return {"log": name, "method": method, "note": lines[-1] if lines else "failed"}
    record = json.loads(done.stdout.strip().splitlines()[-1])
    ev = record["evaluation"]
    table = ev["table"]
    best = ev.get("best_behaviour", "")
    best_r = table[best]["reward"] if best else float("nan")
    return {
        "log": name,
        "method": method,
        "learnt": table["learnt"]["reward"],
        "behaviour": ev.get("behaviour_reward", float("nan")),
        "best_behaviour": best,
        "best_behaviour_reward": best_r,
        "nntm": table["nntm"]["reward"],
        "random": table["random"]["reward"],
        "x_behaviour": ev.get("ratio_to_behaviour", float("nan")),
        "x_best": table["learnt"]["reward"] / best_r if best else float("nan"),
        "x_nntm": ev["ratio_to_nntm"],
        "score": ev.get("score", float("nan")),
        "wall_s": record["wall_s"],
        "steps_used": record["steps"]["used"],
        "note": "",
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--log", action="append", required=True, metavar="NAME=FILE[,FILE...]")
    p.add_argument("--methods", default="bc,awbc,maddpg")
    p.add_argument("--out", type=Path, default=Path("results/bench/offline_table.csv"))
    p.add_argument("--set", dest="extra", action="append", default=[], metavar="S.F=V")
    args = p.parse_args(argv)
    extra = [a for s in args.extra for a in ("--set", s)]
    done = set()
    if args.out.is_file():  # resume: the rows already written are kept
        with args.out.open() as fh:
            done = {(r["log"], r["method"]) for r in csv.DictReader(fh)}
    with appending_csv(args.out, FIELDS) as write:
        for item in args.log:
            name, sep, files = item.partition("=")
            if not sep:
                p.error(f"--log {item!r}: expected NAME=FILE[,FILE...]")
            for method in args.methods.split(","):
                if (name, method) in done:
                    continue
                row = run(name, files.split(","), method, args.out, extra)
                write(row)
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
