"""Share finished points between two sweeps' run logs: a point of equal config hash is the same run.

Two sweeps can hold the same setting: the groups sweep's 10 groups and the tasks sweep's 400 tasks
are both the paper's setting, so their trained points have one config hash (the reference rows
do not: the tasks sweep's hash includes its ``--actor`` folders). ``--resume`` skips a point by
(config hash, seed), so a row copied from one log into the other, under the label the target
gives that hash, is a point the target does not run again. A row is copied only where the target
already holds its hash (under another seed) and not its (hash, seed); the rows keep their values.

    .venv/bin/python bench/sweep_share.py docs/img/sweep-groups-130k docs/img/sweep-tasks-130k

Prints one JSON line (rows copied, by point). ``bench/fig3_6_sweeps.sh`` runs it before a sweep,
from the other sweep's folder.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

from agents.experiments.points import LOG, append_rows, read_log  # noqa: E402
from configs.errors import ConfigError  # noqa: E402


def share(source: Path, target: Path) -> dict[str, int]:
    """Append to ``target``'s log the rows of ``source``'s whose hash ``target`` holds under
    another seed, relabelled with ``target``'s point; rows copied per point."""
    src, dst = read_log(source / LOG), read_log(target / LOG)
    label = {h: rows[0]["point"] for (h, _), rows in dst.items()}
    copied: dict[str, int] = {}
    for (h, seed), rows in src.items():
        if h not in label or (h, seed) in dst:
            continue
        point = str(label[h])
        append_rows(target / LOG, [{**r, "point": point} for r in rows])  # r holds its hash
        copied[point] = copied.get(point, 0) + len(rows)
    return copied


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("source", type=Path, help="the sweep folder rows are copied from")
    p.add_argument("target", type=Path, help="the sweep folder whose log they are appended to")
    args = p.parse_args()
    for folder in (args.source, args.target):
        if not (folder / LOG).is_file():
            print(f"sweep_share: {folder} holds no {LOG} (a sweep's --out folder)", file=sys.stderr)
            return 2
    try:
        copied = share(args.source, args.target)
    except (ConfigError, ValueError) as e:  # ValueError: the logs' columns differ
        print(f"sweep_share: {e}", file=sys.stderr)
        return 2
    print(json.dumps({"source": str(args.source), "target": str(args.target), "copied": copied}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
