"""The exported actor (numpy forward pass, no torch) as a UAV policy, with weight hot-swapping."""

from __future__ import annotations

import logging
from typing import Protocol, cast

import numpy as np

from agents.config import RunConfig
from learner.np_actor import NumpyActor
from sim.config import ConfigError

log = logging.getLogger(__name__)


class _ActorMeta(Protocol):
    """The export metadata ``NumpyActor.__init__`` sets with ``setattr`` (so mypy cannot see it)."""

    n_uavs: int
    n_groups: int
    bits: int
    quantise: bool


def _meta(actor: NumpyActor) -> _ActorMeta:
    """``actor`` typed as the metadata it carries."""
    return cast(_ActorMeta, actor)


class ActorAdapter:
    """``learner.np_actor.NumpyActor`` behind the UAV policy protocol of ``agents.uav``."""

    def __init__(self, cfg: RunConfig, weights: str | None) -> None:
        if not weights:
            raise ConfigError("policy 'actor' needs --weights FILE.npz (from `hamrl train`)")
        self.actor = NumpyActor.load(weights)
        meta = _meta(self.actor)
        if meta.n_uavs != cfg.env.n_uavs or meta.n_groups != cfg.env.n_groups:
            raise ConfigError(
                f"actor {weights!r} was trained for {meta.n_uavs} UAVs in "
                f"{meta.n_groups} groups; this run has {cfg.env.n_uavs} in {cfg.env.n_groups}"
            )
        self.version = 0

    @property
    def uses_messages(self) -> bool:
        """Whether the leaders send group messages (not in the no-message ablation)."""
        return self.actor.algo != "hamrl_nomsg"

    @property
    def bits(self) -> int:
        """Bits the message is sent at: the trained quantisation, raw float32 otherwise."""
        meta = _meta(self.actor)
        return meta.bits if meta.quantise else 32

    def message(self, row: np.ndarray) -> np.ndarray:
        """The leader's raw group message ``[d_msg]`` from its own assembled row."""
        raw, _ = self.actor.leader_message(row)
        return np.asarray(raw, np.float32)

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        avail = ages >= 0
        return int(self.actor.act(row, mask, msgs, avail, np.maximum(ages, 0)))

    def load(self, arrays: dict[str, np.ndarray], version: int) -> None:
        self.actor = NumpyActor(arrays)
        self.version = version
        log.info("loaded actor weights version %d", version)
