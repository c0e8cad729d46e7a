"""Tables and pictures of a sweep from its run log (``OUT/runs_so_far.csv``), finished or not.

A long sweep (``bench/fig3_6_sweeps.sh``, ``hamrl experiment groups|tasks ... --resume``) writes
each point's rows to its run log as the point finishes; its ``WHAT.csv`` and ``WHAT.png`` appear
only when the whole sweep is done. This reads the log as it stands: per point and method the mean
and sample std over the seeds finished (``n``), each learner's ratio to NNTM and to the planner
at its point, markdown tables of reward, completion rate and total cost (points as columns), a
CSV and the sweep's PNG (completion and cost against the swept variable).

    .venv/bin/python bench/sweep_tables.py docs/img/sweep-groups-130k
    .venv/bin/python bench/sweep_tables.py docs/img/sweep-tasks-130k \
        --methods hamrl,actor:paper-hamrl-values,nntm,dp_sends,planner,bound
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from typing import Any  # noqa: E402

from agents.experiments import core, plots  # noqa: E402
from agents.experiments.points import LOG, read_log, write_csv  # noqa: E402

METRICS = (("reward", "Reward"), ("completion_rate", "Completion rate"),
           ("total_cost", "Total cost"))  # fmt: skip
LEARNERS = ("hamrl", "hama", "maac", "mappo")
XLABELS = {"g": "groups of 5 UAVs (400 tasks)", "t": "tasks (10 groups of 5 UAVs)",
           "e": "the operator's eta"}  # fmt: skip


def _x(point: str) -> float:
    """The swept value of a point label (``g10`` -> 10, ``t300`` -> 300)."""
    digits = "".join(ch for ch in point if ch.isdigit() or ch == ".")
    return float(digits) if digits else math.nan


def _cell(row: dict[str, Any] | None, metric: str) -> str:
    if row is None:
        return ""
    mean, std = row[f"{metric}_mean"], row[f"{metric}_std"]
    if not math.isfinite(mean):
        return ""
    text = f"{mean:.4g}"
    if row["n"] > 1:
        text += f" ±{std:.3g}"
    return text + (f" (n={row['n']})" if row["method"] in LEARNERS else "")


def _over_nntm(at: dict[tuple[str, str], dict[str, Any]], points: list[str], method: str,
               label: str) -> str:  # fmt: skip
    """A markdown row of ``method``'s mean reward over NNTM's at each point ("" where either is
    missing or NNTM's is not positive)."""
    cells = []
    for p in points:
        r, base = at.get((p, method)), at.get((p, "nntm"))
        ok = r is not None and base is not None and base["reward_mean"] > 0
        cells.append(f"{r['reward_mean'] / base['reward_mean']:.3f}" if ok else "")  # type: ignore[index]
    return f"| {label} | " + " | ".join(cells) + " |"


def tables(table: list[dict[str, Any]], methods: list[str]) -> str:
    """Markdown: one table per metric, a row per method, a column per point; then each learner's
    reward over NNTM's at its point."""
    points = sorted(dict.fromkeys(r["point"] for r in table), key=_x)
    at = {(r["point"], r["method"]): r for r in table}
    head = "| method | " + " | ".join(points) + " |\n|---|" + "---:|" * len(points)
    out = []
    for metric, title in METRICS:
        lines = [f"{title}:", "", head]
        for m in methods:
            lines.append(f"| {m} | " + " | ".join(_cell(at.get((p, m)), metric) for p in points)
                         + " |")  # fmt: skip
        out.append("\n".join(lines))
    ratios = [head]
    for m in methods:
        if m not in core.REFERENCES:
            ratios.append(_over_nntm(at, points, m, f"{m} x NNTM"))
    out.append("Reward over NNTM's:\n\n" + "\n".join(ratios))
    return "\n\n".join(out)


def compact(table: list[dict[str, Any]], methods: list[str]) -> str:
    """Markdown: one table, a cell ``reward / completion`` per method and point (``±std (n=k)``
    on the learners), then each learner's reward over NNTM's."""
    points = sorted(dict.fromkeys(r["point"] for r in table), key=_x)
    at = {(r["point"], r["method"]): r for r in table}
    lines = ["| method | " + " | ".join(points) + " |", "|---|" + "---:|" * len(points)]
    for m in methods:
        cells = []
        for p in points:
            r = at.get((p, m))
            if r is None:
                cells.append("")
                continue
            cell = f"{r['reward_mean']:.4g} / {r['completion_rate_mean']:.3f}"
            if m in LEARNERS:
                spread = f" ±{r['reward_std']:.3g}" if r["n"] > 1 else ""
                cell += f"{spread} (n={r['n']})"
            cells.append(cell)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += [_over_nntm(at, points, m, f"{m} x NNTM (reward)") for m in methods if m in LEARNERS]
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("out", type=Path, help="the sweep's OUT folder (holds runs_so_far.csv)")
    p.add_argument(
        "--methods", default=None, help="methods in table order, comma-separated (default: all)"
    )
    p.add_argument("--name", default=None, help="file stem of the CSV/PNG (default: the folder's)")
    p.add_argument(
        "--compact", action="store_true", help="one table of reward / completion cells instead"
    )
    args = p.parse_args()
    log = args.out / LOG
    if not log.is_file():
        raise SystemExit(f"{log}: no run log (is {args.out} a sweep's --out folder?)")
    rows = [r for rs in read_log(log).values() for r in rs]
    if not rows:
        raise SystemExit(f"{log}: no finished point yet")
    order = {m: i for i, m in enumerate(dict.fromkeys(r["method"] for r in rows))}
    rows.sort(key=lambda r: (_x(str(r["point"])), order[r["method"]], r["seed"]))
    table = core.add_ratios(core.aggregate(rows))
    known = list(order)
    methods = known if args.methods is None else [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in known]
    if unknown:
        raise SystemExit(
            f"--methods: {', '.join(unknown)} not in the log; it has {', '.join(known)}"
        )
    stem = args.name or args.out.name
    csv_path, png = args.out / f"{stem}.csv", args.out / f"{stem}.png"
    write_csv(csv_path, table)
    seeds = sorted({int(r["seed"]) for r in rows if r["method"] in LEARNERS})
    steps = sorted({int(r["env_steps"]) for r in rows if r["method"] in LEARNERS})
    title = f"{stem}: learners' seeds {seeds}, env steps {steps}; {len(rows)} rows"
    xlabel = XLABELS.get(str(rows[0]["point"])[:1], "swept value")
    plots.plot_sweep([r for r in table if r["method"] in methods], xlabel, _x, png, title)
    print(compact(table, methods) if args.compact else tables(table, methods))
    print(json.dumps({"bench": "sweep_tables", "log": str(log), "rows": len(rows),
                      "points": len({r["point"] for r in rows}), "csv": str(csv_path),
                      "png": str(png)}))  # fmt: skip


if __name__ == "__main__":
    main()
