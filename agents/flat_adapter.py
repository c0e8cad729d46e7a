"""A shipped MAPPO or MAAC actor as a UAV policy: its own row and mask in, an action out.

The flat actors (``learner.runtime.flat.FlatActor``) send no group messages, so a UAV running
one only reports to its mates and acts; the learner does not train them online (``hamrl launch``
runs them with ``--no-learn``).
"""

from __future__ import annotations

import logging

import numpy as np

from configs.errors import ConfigError
from configs.run import RunConfig
from learner.runtime.flat import FORMAT, FlatActor

log = logging.getLogger(__name__)


def is_flat(weights: str | None) -> bool:
    """Whether the exported actor ``weights`` (.npz) is a flat one (MAPPO, MAAC)."""
    if not weights:
        return False
    with np.load(weights, allow_pickle=False) as data:
        return "meta.format" in data.files and int(data["meta.format"]) == FORMAT


class FlatAdapter:
    """``FlatActor`` behind the UAV policy protocol of ``agents.uav`` (no messages)."""

    uses_messages = False
    bits = 32

    def __init__(self, cfg: RunConfig, weights: str) -> None:
        with np.load(weights, allow_pickle=False) as data:
            self.actor = FlatActor({k: data[k] for k in data.files})
        actor = self.actor
        if actor.n_uavs != cfg.env.n_uavs or actor.n_groups != cfg.env.n_groups:
            raise ConfigError(
                f"actor {weights!r} was trained for {actor.n_uavs} UAVs in "
                f"{actor.n_groups} groups; this run has {cfg.env.n_uavs} in {cfg.env.n_groups}"
            )
        if actor.value_features:
            raise ConfigError(
                f"actor {weights!r} ({actor.algo}) reads the actions' values, which a UAV process"
                " computes for the hybrid actors only; evaluate it with hamrl eval --checkpoint"
            )
        self.version = 0

    def message(self, row: np.ndarray) -> np.ndarray:
        return np.zeros(0, np.float32)

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        return int(self.actor.act(row[None], mask[None], np.array([uav]))[0])

    def load(self, arrays: dict[str, np.ndarray], version: int) -> None:
        self.actor = FlatActor(arrays)
        self.version = version
        log.info("loaded flat actor weights version %d", version)
