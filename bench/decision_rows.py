"""What the decision benchmarks share: a shipped actor's config, rows of its own episodes, and the
batched code's decision on one row (the reference the one-row path is timed against).

Imported by the scripts beside it (``python bench/<script>.py`` puts this folder on the path),
and by ``tests/uav_decisions.py`` for the fixture of the same episodes' actions.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from agents.actor_adapter import ActorAdapter
from configs.errors import ConfigError
from configs.run import RunConfig, load_config
from learner.runtime.actor import NumpyActor
from learner.runtime.policy import CONFIG_FILE, NumpyPolicy, load_shipped
from sim.env import BatchEnv

SEED = 3_000_000  # episodes outside the training, validation and test seeds


@dataclasses.dataclass(frozen=True)
class AgentRow:
    """One agent's inputs at one step, as a UAV process passes them to ``ActorAdapter.act``."""

    row: np.ndarray  # [D] float32
    uav: int
    msgs: np.ndarray  # [M, d] the messages as received
    ages: np.ndarray  # [M] int64 steps since the held message arrived, -1: none yet
    mask: np.ndarray  # [N + 1] bool


def checkpoint_config(checkpoint: str | Path, extra: list[str] | None = None) -> RunConfig:
    """The run config of a model folder (``models/NAME``), its messages as wide as its actor's
    (``budget.d_msg``); ``extra`` are further ``SECTION.FIELD=VALUE`` overrides."""
    shipped = load_shipped(checkpoint)
    actor = shipped.actor
    if not isinstance(actor, NumpyActor):
        raise ConfigError(f"--checkpoint {checkpoint}: a {actor.algo} actor does not run in a UAV")
    width = f"budget.d_msg={actor.msg_dim}"
    return load_config(shipped.path / CONFIG_FILE, [width, *(extra or [])])


def actor_file(checkpoint: str | Path) -> str:
    """The ``actor.npz`` a UAV process loads from a model folder (or the ``.npz`` itself)."""
    path = Path(checkpoint)
    return str(path if path.suffix == ".npz" else path / "actor.npz")


@dataclasses.dataclass(frozen=True)
class EpisodeStep:
    """One lock step of ``B`` episodes: each agent's inputs as a UAV holds them, and the actions
    the batched actor chose."""

    flat: np.ndarray  # [B, N, D] float32 rows
    mask: np.ndarray  # [B, N, N + 1] bool
    msgs: np.ndarray  # [B, M, d] the messages as received
    ages: np.ndarray  # [B, M] int64 steps since the held message arrived, -1: none yet
    vfeat: np.ndarray | None  # [B, N, N + 1] the values the actor read (None: reads none)
    actions: np.ndarray  # [B, N] int64

    def digest(self) -> str:
        """A short digest of the step's rows and masks (what the simulator gave)."""
        h = hashlib.sha256(np.ascontiguousarray(self.flat).tobytes())
        h.update(np.ascontiguousarray(self.mask).tobytes())
        return h.hexdigest()[:16]


def episode_steps(checkpoint: str | Path, episodes: int, seed: int = SEED) -> Iterator[EpisodeStep]:
    """Every step of ``episodes`` episodes the actor plays from ``seed`` (``NumpyPolicy``: the
    batched actor, the messages under the budget)."""
    actor = load_shipped(checkpoint).actor
    assert isinstance(actor, NumpyActor)
    cfg = checkpoint_config(checkpoint)
    env = BatchEnv(cfg.env, cfg.risk, batch=episodes, auto_reset=False)
    policy = NumpyPolicy(actor, cfg.budget)
    obs = env.reset(np.arange(seed, seed + episodes))
    done = np.zeros(episodes, bool)
    while not done.all():
        flat, mask, msgs, avail, ages, vfeat = policy.inputs(env, obs)
        actions = np.asarray(actor.act(flat, mask, msgs, avail, ages, vfeat), np.int64)
        held = np.where(avail[:, 0], ages[:, 0], -1).astype(np.int64)
        yield EpisodeStep(flat, mask, msgs[:, 0], held, vfeat, actions)
        obs, _, done, _ = env.step(actions)


def episode_rows(checkpoint: str | Path, episodes: int, seed: int = SEED) -> Iterator[AgentRow]:
    """Every agent's row at every step of ``episodes`` episodes the actor plays from ``seed``
    (``episode_steps``, agent by agent)."""
    for step in episode_steps(checkpoint, episodes, seed):
        for b, i in np.ndindex(*step.mask.shape[:2]):
            yield AgentRow(step.flat[b, i], i, step.msgs[b], step.ages[b], step.mask[b, i])


class BatchedDecision(ActorAdapter):
    """``ActorAdapter`` deciding with the batched code on a one-row batch (``LocalValues.rows``,
    ``NumpyActor.leader_message`` and ``act``): the decision before the one-row path."""

    def message(self, row: np.ndarray) -> np.ndarray:
        raw, _ = self.actor.leader_message(row)
        return np.asarray(raw, np.float32)

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        avail = ages >= 0
        vfeat = None
        if self.values is not None:
            rep = self.values.reports
            vfeat = self.values.rows(
                row[None], np.array([uav]), mask[None],
                msgs=msgs[None] if rep else None, avail=avail[None] if rep else None,
            )[0]  # fmt: skip
        return int(self.actor.act(row, mask, msgs, avail, np.maximum(ages, 0), vfeat))
