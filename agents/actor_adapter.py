"""The exported actor (numpy forward pass, no torch) as a UAV policy, with weight hot-swapping."""

from __future__ import annotations

import logging

import numpy as np

from configs.errors import ConfigError
from configs.run import RunConfig
from learner.np_actor import NumpyActor

log = logging.getLogger(__name__)


class ActorAdapter:
    """``learner.np_actor.NumpyActor`` behind the UAV policy protocol of ``agents.uav``."""

    def __init__(self, cfg: RunConfig, weights: str | None) -> None:
        if not weights:
            raise ConfigError("policy 'actor' needs --weights FILE.npz (from `hamrl train`)")
        self.actor = NumpyActor.load(weights)
        actor = self.actor
        if actor.n_uavs != cfg.env.n_uavs or actor.n_groups != cfg.env.n_groups:
            raise ConfigError(
                f"actor {weights!r} was trained for {actor.n_uavs} UAVs in "
                f"{actor.n_groups} groups; this run has {cfg.env.n_uavs} in {cfg.env.n_groups}"
            )
        if actor.value_features:
            raise ConfigError(
                f"actor {weights!r} reads the actions' values (train.value_features), which a"
                " UAV process does not compute; evaluate it with hamrl eval --checkpoint"
            )
        self.version = 0

    @property
    def uses_messages(self) -> bool:
        """Whether the leaders send group messages (not in the no-message ablation)."""
        return self.actor.algo != "hamrl_nomsg"

    @property
    def bits(self) -> int:
        """Bits the message is sent at: the trained quantisation, raw float32 otherwise."""
        return self.actor.bits if self.actor.quantise else 32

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
