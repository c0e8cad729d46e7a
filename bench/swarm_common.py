"""What the swarm benchmarks share: the scaled config, a warmed-up running swarm, and the CSV that
runs append their rows to.

Imported by the scripts beside it (``python bench/<script>.py`` puts this folder on the path).
"""

from __future__ import annotations

import contextlib
import csv
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from agents.launch import Launcher
from configs.run import RunConfig, load_config

ROOT = Path(__file__).resolve().parent.parent


def scaled_config(n_uavs: int, extra: Sequence[str] = ()) -> RunConfig:
    """configs/ci.toml scaled to ``n_uavs`` UAVs in groups of 5 (at least 2 groups), 8 tasks per
    UAV, no learner; ``extra`` are further ``SECTION.FIELD=VALUE`` overrides."""
    return load_config(
        ROOT / "configs" / "ci.toml",
        [f"env.n_uavs={n_uavs}", f"env.n_groups={max(2, n_uavs // 5)}",
         f"env.n_tasks={8 * n_uavs}", "swarm.learn=false", *extra],
    )  # fmt: skip


@contextlib.contextmanager
def warm_swarm(
    cfg: RunConfig,
    sample: int,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
    policy: str = "nntm",
    weights: str | None = None,
) -> Iterator[tuple[threading.Thread, list[int], Path]]:
    """A running lock-step swarm (NNTM, or ``policy`` with ``weights``; no recorder) past its
    first episode: yields the thread running the launcher, the pids of the first ``sample``
    live UAV processes and a scratch folder; ``on_episode`` gets every episode's row."""
    warm = threading.Event()

    def episode(row: dict[str, Any]) -> None:
        if on_episode is not None:
            on_episode(row)
        warm.set()

    with tempfile.TemporaryDirectory(prefix="swarm-bench-") as tmp:
        launcher = Launcher(cfg, Path(tmp), policy=policy, weights=weights, record=False,
                            on_episode=episode)  # fmt: skip
        runner = threading.Thread(target=launcher.run, daemon=True)
        runner.start()
        if not warm.wait(timeout=300):
            raise SystemExit("the swarm did not finish its first episode within 300 s")
        pids = [
            c.proc.pid
            for name, c in sorted(launcher.children.items())
            if name.startswith("uav-") and c.proc is not None and c.alive()
        ][:sample]
        yield runner, pids, Path(tmp)


@contextlib.contextmanager
def appending_csv(path: Path, fields: Sequence[str]) -> Iterator[Callable[[dict[str, Any]], None]]:
    """Appends rows to the CSV ``path`` (its folder made, the header written only when the file is
    new): yields the function writing one row, flushed so that a run cut short keeps its rows."""
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists()
    with path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        if new:
            writer.writeheader()

        def write(row: dict[str, Any]) -> None:
            writer.writerow(row)
            f.flush()

        yield write
