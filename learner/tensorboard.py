"""TensorBoard scalars of a training run, written beside its metrics CSV (``<run>/tensorboard``).

One ``ScalarBoard`` per run: ``iteration(stats)`` adds up what ``Algorithm.iterate()`` (or one
update) returns, and ``evaluation(step, figures)`` writes their means with the evaluation
figures, the updates per second since the last write and the message-budget bytes, at x = the
run's environment steps. Tags: ``loss/*``, ``entropy/*``, ``return/*``, ``train/*``, ``eval/*``
(``episode/*`` for the online learner's swarm episodes), ``perf/updates_per_s``, ``budget/*``.
``tensorboard --logdir <run>/tensorboard`` shows them; the CSV stays the record of the run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

TB_DIR = "tensorboard"
_COUNTERS = ("env_steps", "updates")


def tag(name: str) -> str:
    """The TensorBoard tag of a training statistic: grouped by what it measures."""
    if "loss" in name:
        return f"loss/{name}"
    if "entropy" in name:
        return f"entropy/{name}"
    if name.endswith("reward") or name.endswith("return"):
        return f"return/{name}"
    return f"train/{name}"


def budget_scalars(algorithm: Any) -> dict[str, float]:
    """The inter-group message budget as the algorithm trains under it (bytes), if it has one.

    ``budget/inter_bytes_per_step``: the configured refill of one leader's bucket per step;
    from the training channel (``learner.runtime.message_budget.MessageChannel``) of the last step:
    ``tokens_bytes`` left in the buckets, ``message_bytes`` a message costs at its bits,
    ``sent_bytes`` spent per group and step, ``delivered_fraction`` of the groups that sent.
    """
    out: dict[str, float] = {}
    budget = getattr(algorithm, "budget", None)
    if budget is not None and hasattr(budget, "inter_bytes_per_s"):
        out["budget/inter_bytes_per_step"] = float(budget.inter_bytes_per_s * budget.step_s)
    channel = getattr(algorithm, "_train_channel", None)
    if channel is not None and hasattr(channel, "message_bytes"):
        cost = np.asarray(channel.message_bytes(channel.bits), np.float64)
        delivered = np.asarray(channel.delivered, bool)
        out["budget/tokens_bytes"] = float(np.mean(channel.tokens))
        out["budget/message_bytes"] = float(np.mean(cost))
        out["budget/sent_bytes"] = float(np.mean(np.where(delivered, cost, 0.0)))
        out["budget/delivered_fraction"] = float(np.mean(delivered))
    return out


class ScalarBoard:
    """Scalars of one run into TensorBoard event files in ``folder``; a context manager."""

    def __init__(self, folder: str | Path, purge_step: int | None = None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.folder = Path(folder)
        self.writer = SummaryWriter(log_dir=str(self.folder), purge_step=purge_step)
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}  # iterations that reported each statistic
        self.updates = 0.0
        self.since = time.monotonic_ns()

    def __enter__(self) -> ScalarBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def iteration(self, stats: Mapping[str, float]) -> None:
        """Add one iteration's statistics (their mean over the iterations that reported them is
        written at the next evaluation)."""
        self.updates += float(stats.get("updates", 0.0))
        for name, value in stats.items():
            if name not in _COUNTERS and math.isfinite(value):
                self.sums[name] = self.sums.get(name, 0.0) + float(value)
                self.counts[name] = self.counts.get(name, 0) + 1

    def evaluation(
        self,
        step: int,
        figures: Mapping[str, float],
        algorithm: Any = None,
        group: str = "eval",
        extra: Mapping[str, float] | None = None,
    ) -> None:
        """Write the iterations' means, ``figures`` as ``<group>/<name>``, updates/s, budget."""
        now = time.monotonic_ns()
        values = {tag(k): v / self.counts[k] for k, v in self.sums.items()}
        values |= {f"{group}/{k}": float(v) for k, v in figures.items()}
        values["perf/updates_per_s"] = self.updates / max((now - self.since) / 1e9, 1e-9)
        values |= budget_scalars(algorithm) if algorithm is not None else {}
        values |= dict(extra or {})
        self.scalars(step, values)
        self.sums, self.counts, self.updates, self.since = {}, {}, 0.0, now

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Write ``values`` (tag -> number) at x = ``step``; non-finite values are left out."""
        for name, value in values.items():
            if math.isfinite(value):
                self.writer.add_scalar(name, float(value), step)
        self.writer.flush()

    def close(self) -> None:
        """Flush and close the event file."""
        self.writer.close()


class OnlineBoard(ScalarBoard):
    """The online learner's board: swarm episodes from its step records (``episode/*``)."""

    def __init__(self, folder: str | Path) -> None:
        super().__init__(folder)
        self.episode_return = 0.0

    def step(
        self, step: Any, version: int, transitions: int, extra: Mapping[str, float] | None = None
    ) -> None:
        """One step record (``reward``, ``done``, ``metrics``); at the end of an episode, write its
        return and metrics with the updates' means and ``extra`` (the learner's step counts),
        at x = transitions learnt from."""
        self.episode_return += float(step.reward)
        if step.done:
            figures = {"return": self.episode_return, **step.metrics}
            scalars = {"learner/weights_version": float(version), **(extra or {})}
            self.evaluation(transitions, figures, group="episode", extra=scalars)
            self.episode_return = 0.0
