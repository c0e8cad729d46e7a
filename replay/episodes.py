"""A recording as a dataset of episodes of steps, for offline learning (like Minari or RLDS).

Each ``Episode`` holds one stretch of consecutive steps of one swarm episode, read from the
world's ``step`` records: per step the observations, masks and actions of all N agents, the
behaviour's log-probability of each action, its exploration flag and weights version, the team
reward and each agent's own part of it with the hand-off credit, and the group messages as
delivered with their age. ``Dataset.load`` reads one or more recordings, with what each says of
its behaviour (``hamrl.behaviour``) and config (``hamrl.config``), and counts every step it
cannot use and why (``StepCounts``): nothing is dropped silently.

A schema-1 recording reads too: its acts carry no probabilities (``version`` is
``bus.messages.NOT_RECORDED`` everywhere) and its steps no per-agent rewards (``rewards`` and
``handoff`` are NaN); ``Episode.behaviour_known`` and ``Episode.per_agent`` say so, and a method
that needs them refuses in one line.

    >>> data = Dataset.load(["runs/demo/traffic.mcap"])          # doctest: +SKIP
    >>> len(data), data.counts.used, data.episodes[0].action.shape  # doctest: +SKIP
    (32, 1280, (40, 12))
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bus import codec, keys, messages
from replay.errors import ReplayError
from replay.reader import McapLog

BEHAVIOUR_META = "hamrl.behaviour"  # replay.process writes it (launch passes it to the recorder)
CONFIG_META = "hamrl.config"


@dataclasses.dataclass(frozen=True)
class Episode:
    """T consecutive steps of one swarm episode (T x N agents); arrays indexed by step first."""

    run: str
    episode: int
    seed: int
    t0: int  # the first step's t (0 unless the recording lost the episode's start)
    obs: np.ndarray  # float32 [T, N, D]
    mask: np.ndarray  # bool [T, N, N + 1]
    action: np.ndarray  # int64 [T, N]
    logp: np.ndarray  # float32 [T, N] the behaviour's log-probability of the action
    explore: np.ndarray  # bool [T, N] an exploration draw (swarm.epsilon)
    version: np.ndarray  # int64 [T, N] weights version; NOT_RECORDED: no known probability
    reward: np.ndarray  # float64 [T] the team reward (Eq. 11)
    rewards: np.ndarray  # float32 [T, N] each agent's own part of it (NaN: not recorded)
    handoff: np.ndarray  # float32 [T, N] the hand-off credit (NaN: not recorded)
    msg: np.ndarray  # float32 [T, M, d] the group messages as delivered
    msg_age: np.ndarray  # int64 [T, M] steps since each was sent (-1: none yet)
    terminated: bool  # its last step ends the episode (done)
    truncated: bool  # it stops before the episode's end (a gap or a cut recording)
    file: int  # index of the recording it came from (``Dataset.files``)

    def __len__(self) -> int:
        return int(self.reward.shape[0])

    @property
    def behaviour_known(self) -> bool:
        """Every action has a recorded behaviour probability (the world's standby for a late
        act excepted, which has none)."""
        return bool((self.version != messages.NOT_RECORDED).any())

    @property
    def per_agent(self) -> bool:
        """The per-agent rewards and the hand-off credit were recorded (schema 2)."""
        return not bool(np.isnan(self.rewards).any())


@dataclasses.dataclass
class StepCounts:
    """What reading found: ``read`` step records, ``used`` in episodes, and every other one
    in ``dropped`` by reason."""

    read: int = 0
    used: int = 0
    dropped: dict[str, int] = dataclasses.field(default_factory=dict)
    episodes: int = 0
    terminated: int = 0
    truncated: int = 0
    no_behaviour: int = 0  # agent-steps without a recorded probability (version NOT_RECORDED)

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    @property
    def unaccounted(self) -> int:
        """Records neither used nor counted as dropped (0 unless the reader is wrong)."""
        return self.read - self.used - sum(self.dropped.values())


@dataclasses.dataclass
class Dataset:
    """Episodes of one or more recordings of one swarm shape, with their provenance."""

    episodes: list[Episode]
    counts: StepCounts
    files: list[str]
    sha256: list[str]
    behaviour: list[dict[str, str]]  # per file: hamrl.behaviour ({} where none was recorded)
    config: dict[str, Any] | None  # the first file's recorded config sections (None: none)

    def __len__(self) -> int:
        return len(self.episodes)

    @classmethod
    def load(cls, paths: Sequence[str | Path]) -> Dataset:
        """Read every recording of ``paths`` (``ReplayError`` when none holds a usable step)."""
        if not paths:
            raise ReplayError("no recordings given: pass at least one MCAP file")
        counts = StepCounts()
        episodes: list[Episode] = []
        behaviour, sha, config = [], [], None
        for index, path in enumerate(paths):
            log = McapLog(path)
            behaviour.append(log.metadata_dict(BEHAVIOUR_META) or {})
            sha.append(_sha256(Path(path)))
            if config is None and (meta := log.metadata_dict(CONFIG_META)):
                config = {k: json.loads(v) for k, v in meta.items()}
            episodes += _episodes(log, index, counts)
        if not episodes:
            raise ReplayError(f"no usable step records in {', '.join(map(str, paths))}")
        shapes = {(e.obs.shape[1:], e.msg.shape[1:]) for e in episodes}
        if len(shapes) > 1:
            raise ReplayError(
                f"the recordings hold swarms of different shapes {sorted(shapes)}: use"
                " recordings of one config"
            )
        counts.episodes = len(episodes)
        counts.terminated = sum(e.terminated for e in episodes)
        counts.truncated = sum(e.truncated for e in episodes)
        counts.no_behaviour = int(sum((e.version == messages.NOT_RECORDED).sum() for e in episodes))
        return cls(episodes, counts, [str(p) for p in paths], sha, behaviour, config)

    def steps(self) -> int:
        """Joint steps over all episodes."""
        return sum(len(e) for e in self.episodes)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _episodes(log: McapLog, index: int, counts: StepCounts) -> Iterator[Episode]:
    """The episodes of one recording: maximal runs of consecutive steps of one episode."""
    run: list[messages.Step] = []
    shape: tuple[Any, ...] | None = None
    for m in log.messages(topics=keys.is_step):
        counts.read += 1
        try:
            step = codec.decode(m.data, key=m.topic)
        except Exception:  # a malformed record is counted, never fatal
            counts.drop("undecodable")
            continue
        assert isinstance(step, messages.Step)
        this = (step.obs.shape, step.msg.shape)
        if shape is None:
            shape = this
        elif this != shape:
            counts.drop("other shape")
            continue
        if run and not _follows(run[-1], step):
            if _same_step(run[-1], step):
                counts.drop("duplicate")
                continue
            yield _stack(run, index, terminated=False)
            run = []
        run.append(step)
        if step.done:
            yield _stack(run, index, terminated=True)
            run = []
    if run:
        yield _stack(run, index, terminated=False)
    counts.used = counts.read - sum(counts.dropped.values())


def _follows(prev: messages.Step, step: messages.Step) -> bool:
    return (
        not prev.done
        and step.run == prev.run
        and step.episode == prev.episode
        and step.t == prev.t + 1
    )


def _same_step(prev: messages.Step, step: messages.Step) -> bool:
    return (step.run, step.episode, step.t) == (prev.run, prev.episode, prev.t)


def _per_agent(steps: list[messages.Step], name: str, n: int) -> np.ndarray:
    """``[T, N]`` float32 of a per-agent field, NaN where a record (schema 1) lacks it."""
    out = np.full((len(steps), n), np.nan, np.float32)
    for k, s in enumerate(steps):
        value = getattr(s, name)
        if value.size:
            out[k] = value
    return out


def episode_of(steps: Sequence[messages.Step], *, terminated: bool, file: int = 0) -> Episode:
    """The ``Episode`` of consecutive step records of one swarm episode, as received (the online
    learner assembles them from the bus; ``terminated``: the last one ends the episode)."""
    if not steps:
        raise ReplayError("an episode needs at least one step record")
    return _stack(list(steps), file, terminated=terminated)


def _stack(steps: list[messages.Step], index: int, *, terminated: bool) -> Episode:
    first = steps[0]
    n = first.obs.shape[0]
    version = np.full((len(steps), n), messages.NOT_RECORDED, np.int64)
    logp = np.zeros((len(steps), n), np.float32)
    explore = np.zeros((len(steps), n), np.bool_)
    for k, s in enumerate(steps):
        if s.version.size:
            version[k], logp[k], explore[k] = s.version, s.logp, s.explore
    return Episode(
        run=first.run,
        episode=first.episode,
        seed=first.seed,
        t0=first.t,
        obs=np.stack([s.obs for s in steps]).astype(np.float32, copy=False),
        mask=np.stack([s.mask for s in steps]),
        action=np.stack([s.action for s in steps]).astype(np.int64, copy=False),
        logp=logp,
        explore=explore,
        version=version,
        reward=np.array([s.reward for s in steps], np.float64),
        rewards=_per_agent(steps, "rewards", n),
        handoff=_per_agent(steps, "handoff", n),
        msg=np.stack([s.msg for s in steps]).astype(np.float32, copy=False),
        msg_age=np.stack([s.msg_age for s in steps]).astype(np.int64, copy=False),
        terminated=terminated,
        truncated=not terminated,
        file=index,
    )
