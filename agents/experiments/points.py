"""A sweep's points run as ``learner.cluster`` tasks: every finished point's rows appended to the
run log (``OUT/runs_so_far.csv``) the moment it finishes, and a resumed sweep (``--resume``)
running only the points the log does not hold, found by config hash and seed.

A point's function returns ``(rows, files)``: its result rows (each with a ``seed``) and the CSV
files it made (path under ``OUT`` -> rows), which this process writes, so a point run on another
node of a cluster leaves its files here. The log's rows carry the point's ``config_hash``; the
sweep's rows come back in the tasks' order whatever order the points finished in, so a sweep on
Ray, in this process or resumed gives the same tables.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from configs.errors import ConfigError
from learner.cluster import Failure, Task, run

LOG = "runs_so_far.csv"  # every finished point's rows, appended as each one finishes
HASH = "config_hash"
Rows = list[dict[str, Any]]
PointResult = tuple[Rows, dict[str, Rows]]  # a point function's rows and its CSV files


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What a sweep ran: its rows in task order, its failures, how many points ran and were
    reused from the log."""

    rows: Rows
    failures: list[Failure]
    ran: int
    resumed: int

    def summary(self) -> dict[str, Any]:
        """The counts and failures for the sweep's JSON line."""
        return {"points_run": self.ran, "points_resumed": self.resumed,
                "failed": [f.row() for f in self.failures]}  # fmt: skip


def _value(text: str) -> Any:
    """A CSV cell as it was written: an int, a float (``nan`` included) or the text."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def read_log(path: Path) -> dict[tuple[str, int], Rows]:
    """The rows of a run log by point key (config hash, seed); the values as written (Python's
    float text round-trips, so a reused row is the row the point returned)."""
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            header = reader.fieldnames or []
            rows = list(reader)
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ConfigError(f"{path}: unreadable run log ({e}); delete it or drop --resume") from e
    if HASH not in header or "seed" not in header:
        raise ConfigError(
            f"{path}: no {HASH} and seed columns (not a run log of this version); delete it or"
            " drop --resume"
        )
    out: dict[tuple[str, int], Rows] = {}
    for row in rows:
        values = {k: _value(v) for k, v in row.items()}
        values[HASH] = row[HASH]  # a hash of digits only stays text
        out.setdefault((row[HASH], int(row["seed"])), []).append(values)
    return out


def append_rows(path: Path, rows: Rows) -> None:
    """Append ``rows`` to the CSV ``path`` (its header from the first rows written)."""
    if not rows:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.is_file() or path.stat().st_size == 0
    if new:
        fields = list(rows[0])
    else:
        with path.open(newline="", encoding="utf-8") as fh:
            fields = next(csv.reader(fh))
    with path.open("a", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        if new:
            writer.writeheader()
        writer.writerows(rows)


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """All rows with the union of their keys as header."""
    fields: list[str] = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)


def run_sweep(
    tasks: Sequence[Task],
    out: Path,
    resume: bool = False,
    address: str | None = None,
    score: Callable[[PointResult], tuple[str, float] | None] = lambda result: None,
) -> Outcome:
    """Run the points not in the log (all of them without ``resume``: the log starts anew),
    append each one's rows as it finishes and write its files; every point's rows, in order."""
    log = out / LOG
    earlier = read_log(log) if resume and log.is_file() else {}
    wanted = {t.key for t in tasks}
    found: dict[tuple[str, int], Rows] = {k: v for k, v in earlier.items() if k in wanted}
    kept = log.with_name(log.name + ".kept")
    kept.unlink(missing_ok=True)
    for rows in found.values():  # the log keeps only what is reused
        append_rows(kept, rows)
    if kept.is_file():
        kept.replace(log)  # at once: a sweep cut off here still has its log
    else:
        log.unlink(missing_ok=True)
    todo = [t for t in tasks if t.key not in found]
    if resume:
        print(f"resumed: {len(found)} finished points kept, {len(todo)} to run", flush=True)

    def done(task: Task, result: PointResult) -> None:
        rows, files = result
        for row in rows:
            if row.get("seed") != task.seed:
                raise ValueError(f"point {task.label}: a row of seed {row.get('seed')}")
            row[HASH] = task.config_hash
        append_rows(log, rows)  # at once: a sweep cut off keeps every point it finished
        for name, file_rows in files.items():
            write_csv(out / name, file_rows)
        found[task.key] = rows

    failures = run(todo, done, address, out.name, score)
    ordered = [row for t in tasks for row in found.get(t.key, [])]
    return Outcome(ordered, failures, len(todo) - len(failures), len(tasks) - len(todo))
