"""Replay equivalence: re-simulate recorded actions from the recorded seed and config, compare.

Each episode of the recording is replayed in a fresh one-episode ``BatchEnv`` built from the
``hamrl.config`` metadata and reset with the step records' ``seed``; the recorded actions are
applied in order and the simulator's reward, done flag, action mask and (at the end) episode
metrics must equal the recorded ones exactly. Observations are compared too and reported;
``strict_obs`` makes an observation difference a failure.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bus import messages
from configs.errors import ConfigError
from configs.run import RunConfig, config_from_data
from replay.dataset import DatasetCounts, step_records
from replay.errors import ReplayError
from replay.process import CONFIG_META
from replay.reader import McapLog
from sim.env import BatchEnv

MAX_REPORTED = 20


@dataclasses.dataclass
class VerifyReport:
    """Outcome of ``verify``: counts and the first mismatches, each naming episode, step, field."""

    file: str
    episodes: int = 0
    steps: int = 0
    unverifiable_episodes: int = 0
    """Episodes not read whole (a step missing, or no step at all, in a cut or damaged
    recording): not compared."""
    unreadable: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    """Each of them: run, episode, the steps read and why it cannot be compared."""
    mismatches: list[str] = dataclasses.field(default_factory=list)
    mismatch_count: int = 0
    obs_mismatch_steps: int = 0
    strict_obs: bool = False
    counts: dict[str, int] = dataclasses.field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True when every compared episode reproduced exactly (and at least one was compared)."""
        obs_bad = self.strict_obs and self.obs_mismatch_steps > 0
        return self.episodes > 0 and self.mismatch_count == 0 and not obs_bad

    def note(self, text: str) -> None:
        """Count one mismatch, keeping the first few texts."""
        self.mismatch_count += 1
        if len(self.mismatches) < MAX_REPORTED:
            self.mismatches.append(text)

    def not_whole(self, run: str, episode: int, steps: list[int], done: bool) -> None:
        """Name an episode that cannot be compared, with the steps that were read of it."""
        self.unverifiable_episodes += 1
        if not steps:
            why = "no step read"
        else:
            why = f"t {_ranges(steps)} read" + ("" if done else ", no end")
        self.unreadable.append(
            {"run": run, "episode": episode, "steps_read": len(steps), "why": why}
        )

    def line(self) -> str:
        """One line for the CLI."""
        state = "OK" if self.ok else "FAILED"
        extra = f"; first: {self.mismatches[0]}" if self.mismatches else ""
        named = ""
        if self.unreadable:
            shown = ", ".join(
                f"{u['run']}/{u['episode']} ({u['why']})" for u in self.unreadable[:8]
            )
            more = len(self.unreadable) - 8
            named = f": {shown}" + (f", +{more} more" if more > 0 else "")
        return (
            f"verify {state}: {self.episodes} episodes, {self.steps} steps re-simulated, "
            f"{self.mismatch_count} mismatches, {self.obs_mismatch_steps} steps with other "
            f"observations, {self.unverifiable_episodes} episode"
            f"{'' if self.unverifiable_episodes == 1 else 's'} not read whole{named}{extra}"
        )


def _ranges(ts: list[int]) -> str:
    """``0-9, 27-39`` for the step numbers read."""
    out: list[str] = []
    start = prev = ts[0]
    for t in [*ts[1:], None]:
        if t is not None and t == prev + 1:
            prev = t
            continue
        out.append(f"{start}-{prev}" if prev != start else f"{start}")
        if t is not None:
            start = prev = t
    return ", ".join(out)


def recorded_config(path: str | Path) -> RunConfig:
    """The run configuration stored in a recording's ``hamrl.config`` metadata."""
    meta = McapLog(path).metadata_dict(CONFIG_META)
    if meta is None:
        raise ReplayError(f"{str(path)!r} has no {CONFIG_META} metadata: cannot re-simulate it")
    try:
        data = {name: json.loads(text) for name, text in meta.items()}
        return config_from_data(data)  # a config stored by an older version reads too
    except (ValueError, ConfigError) as exc:
        raise ReplayError(f"{str(path)!r}: recorded config is not usable: {exc}") from None


def _episodes(steps: Iterator[messages.Step]) -> Iterator[list[messages.Step]]:
    current: list[messages.Step] = []
    for step in steps:
        if current and (step.run, step.episode) != (current[0].run, current[0].episode):
            yield current
            current = []
        current.append(step)
        if step.done:
            yield current
            current = []
    if current:
        yield current


def _compare_metrics(
    report: VerifyReport, where: str, recorded: dict[str, float], final: dict[str, Any]
) -> None:
    for name, value in recorded.items():
        if name not in final:
            report.note(
                f"{where}: metric {name!r} is recorded but the simulator has no such metric"
            )
            continue
        sim_value = float(np.asarray(final[name])[0])
        if sim_value != value:
            report.note(f"{where}: metric {name} recorded {value!r}, re-simulated {sim_value!r}")


def verify(
    paths: Sequence[str | Path], *, cfg: RunConfig | None = None, strict_obs: bool = False
) -> VerifyReport:
    """Re-simulate every episode of ``paths`` read whole (config from the first file unless
    given); name the ones that are not (``VerifyReport.unreadable``)."""
    if not paths:
        raise ReplayError("no recordings given: pass at least one MCAP file")
    cfg = cfg or recorded_config(paths[0])
    report = VerifyReport(file=", ".join(map(str, paths)), strict_obs=strict_obs)
    counts = DatasetCounts()
    seen: dict[str, set[int]] = {}
    for episode in _episodes(step_records(paths, counts)):
        first = episode[0]
        seen.setdefault(first.run, set()).add(first.episode)
        whole = all(s.t == i for i, s in enumerate(episode)) and episode[-1].done
        if not whole:
            ts = sorted({s.t for s in episode})
            report.not_whole(first.run, first.episode, ts, episode[-1].done)
            continue
        env = BatchEnv(cfg.env, cfg.risk, batch=1)
        obs = env.reset(first.seed)
        report.episodes += 1
        for step in episode:
            where = f"episode {step.episode} t={step.t}"
            report.steps += 1
            if step.action.shape != (env.N,):
                report.note(f"{where}: {step.action.shape[0]} actions for {env.N} UAVs")
                break
            if not np.array_equal(env.action_mask()[0], step.mask):
                report.note(f"{where}: action mask differs from the re-simulated one")
            if obs.flat[0].shape != step.obs.shape or not np.array_equal(
                obs.flat[0].astype(np.float32), step.obs
            ):
                report.obs_mismatch_steps += 1
            obs, reward, done, info = env.step(step.action.astype(np.int64)[None])
            if float(reward[0]) != step.reward:
                report.note(
                    f"{where}: reward recorded {step.reward!r}, re-simulated {float(reward[0])!r}"
                )
            if bool(done[0]) != step.done:
                report.note(f"{where}: done recorded {step.done}, re-simulated {bool(done[0])}")
                break
            if step.done and step.metrics:
                _compare_metrics(report, where, step.metrics, info.get("final", {}))
    for run, numbers in seen.items():
        # a run numbers its episodes from 0: a number below the last one read with no step
        # record at all was lost whole
        for number in sorted(set(range(max(numbers) + 1)) - numbers):
            report.not_whole(run, number, [], False)
    report.unreadable.sort(key=lambda u: (u["run"], u["episode"]))
    report.counts = dataclasses.asdict(counts)
    return report
