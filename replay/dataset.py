"""Offline training data: transitions (obs, mask, action, reward, next_obs, next_mask, done) from
the ``step`` records of one or more recordings, one at a time or in numpy batches."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from bus import codec, keys, messages
from replay.errors import ReplayError
from replay.reader import McapLog

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, slots=True)
class Transitions:
    """A batch of B joint transitions; one row per step of the swarm (all N agents at once)."""

    obs: np.ndarray  # float32 [B, N, D]
    mask: np.ndarray  # bool [B, N, N + 1]
    action: np.ndarray  # int64 [B, N]
    reward: np.ndarray  # float64 [B] team reward
    next_obs: np.ndarray  # float32 [B, N, D] (the same obs where done)
    next_mask: np.ndarray  # bool [B, N, N + 1]
    done: np.ndarray  # bool [B]
    msg: np.ndarray  # float32 [B, M, d_msg] group messages as delivered
    msg_age: np.ndarray  # int64 [B, M]
    next_msg: np.ndarray  # float32 [B, M, d_msg] messages as delivered at the next step
    next_msg_age: np.ndarray  # int64 [B, M]

    def __len__(self) -> int:
        return int(self.reward.shape[0])


@dataclasses.dataclass
class DatasetCounts:
    """What reading the step records found."""

    steps: int = 0
    transitions: int = 0
    episodes: int = 0
    undecodable: int = 0
    """Step records the codec rejected (skipped)."""
    broken: int = 0
    """Steps without their successor (a gap in t, or a file that ends mid-episode): dropped."""
    lost_chunks: int = 0
    lost_messages: int = 0
    """Chunks and messages (every topic) the files are known to have lost to damage."""


def step_records(
    paths: Sequence[str | Path], counts: DatasetCounts | None = None
) -> Iterator[messages.Step]:
    """Every decodable ``step`` record of ``paths`` in file order."""
    counts = counts if counts is not None else DatasetCounts()
    if not paths:
        raise ReplayError("no recordings given: pass at least one MCAP file")
    for path in paths:
        log_file = McapLog(path)
        for m in log_file.messages(topics=keys.is_step):
            try:
                step = codec.decode(m.data, key=m.topic)
            except Exception as exc:  # a bad record is skipped and counted, never fatal
                counts.undecodable += 1
                log.debug("skipping step record: %s", exc)
                continue
            assert isinstance(step, messages.Step)
            counts.steps += 1
            yield step
        if log_file.damage is not None:
            loss = log_file.loss
            counts.lost_chunks += loss.chunks
            counts.lost_messages += loss.messages
            log.warning("%s: %s (used every intact record)", path, loss.short())


def _pairs(
    steps: Iterable[messages.Step], counts: DatasetCounts
) -> Iterator[tuple[messages.Step, messages.Step]]:
    """(step, its successor) pairs within an episode; a done step pairs with itself."""
    previous: messages.Step | None = None
    for step in steps:
        if previous is not None and not previous.done:
            same = step.run == previous.run and step.episode == previous.episode
            if same and step.t == previous.t + 1:
                yield previous, step
            else:
                counts.broken += 1
        if step.done:
            counts.episodes += 1
            yield step, step
            previous = None
        else:
            previous = step
    if previous is not None:
        counts.broken += 1


def _stack(pairs: list[tuple[messages.Step, messages.Step]]) -> Transitions:
    cur = [a for a, _ in pairs]
    nxt = [b for _, b in pairs]
    return Transitions(
        obs=np.stack([s.obs for s in cur]).astype(np.float32, copy=False),
        mask=np.stack([s.mask for s in cur]),
        action=np.stack([s.action for s in cur]).astype(np.int64, copy=False),
        reward=np.array([s.reward for s in cur], dtype=np.float64),
        next_obs=np.stack([s.obs for s in nxt]).astype(np.float32, copy=False),
        next_mask=np.stack([s.mask for s in nxt]),
        done=np.array([s.done for s in cur], dtype=bool),
        msg=np.stack([s.msg for s in cur]).astype(np.float32, copy=False),
        msg_age=np.stack([s.msg_age for s in cur]).astype(np.int64, copy=False),
        next_msg=np.stack([s.msg for s in nxt]).astype(np.float32, copy=False),
        next_msg_age=np.stack([s.msg_age for s in nxt]).astype(np.int64, copy=False),
    )


def batches(
    paths: Sequence[str | Path], batch_size: int = 256, counts: DatasetCounts | None = None
) -> Iterator[Transitions]:
    """Transitions in file order, ``batch_size`` at a time (the last batch may be smaller).

    Shapes must agree across the files; a file of another swarm size is a ``ReplayError``.
    """
    if batch_size < 1:
        raise ReplayError(f"batch_size={batch_size} is not allowed: expected >= 1")
    counts = counts if counts is not None else DatasetCounts()
    buf: list[tuple[messages.Step, messages.Step]] = []
    shape: tuple[tuple[int, ...], tuple[int, ...]] | None = None
    for a, b in _pairs(step_records(paths, counts), counts):
        this = (a.obs.shape, a.msg.shape)
        if shape is None:
            shape = this
        elif this != shape or b.obs.shape != shape[0]:
            raise ReplayError(
                f"step records disagree in shape: obs {list(a.obs.shape)}, msg {list(a.msg.shape)} "
                f"after obs {list(shape[0])}, msg {list(shape[1])}; use recordings of one config"
            )
        buf.append((a, b))
        counts.transitions += 1
        if len(buf) == batch_size:
            yield _stack(buf)
            buf = []
    if buf:
        yield _stack(buf)


def load(paths: Sequence[str | Path], counts: DatasetCounts | None = None) -> Transitions:
    """All transitions of ``paths`` as one batch (raises ``ReplayError`` when there are none)."""
    parts = list(batches(paths, 4096, counts))
    if not parts:
        raise ReplayError(f"no step records in {', '.join(map(str, paths))}")
    fields = dataclasses.fields(Transitions)
    return Transitions(
        **{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields}
    )
