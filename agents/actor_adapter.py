"""The exported actor (numpy forward pass, no torch) as a UAV policy, with weight hot-swapping.

A UAV decides on one row per step: the actor runs as ``learner.runtime.row_actor.RowActor`` and
the values it reads as ``sim.values.row_values.RowValues``, both with the floats (and so the
actions) of the batched ``NumpyActor`` and ``LocalValues`` that ``hamrl eval`` runs; the values'
risk forecast is read from ``sim.values.forecast_store`` (fitted once, not in every UAV).
"""

from __future__ import annotations

import logging

import numpy as np

from configs.errors import ConfigError
from configs.run import RunConfig
from learner.runtime.actor import NumpyActor
from learner.runtime.row_actor import RowActor
from sim.values.forecast_store import stored_forecast
from sim.values.local_values import LocalValues
from sim.values.row_values import RowValues
from sim.values.value_sends import SHIFT

log = logging.getLogger(__name__)


class ActorAdapter:
    """``learner.runtime.actor.NumpyActor`` behind the UAV policy protocol of ``agents.uav``."""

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
        if actor.algo != "hamrl_nomsg" and actor.msg_dim != cfg.budget.d_msg:
            raise ConfigError(
                f"actor {weights!r} sends group messages of {actor.msg_dim} values; this run's"
                f" budget.d_msg is {cfg.budget.d_msg} (the UAVs would cut or pad them): run"
                f" with --set budget.d_msg={actor.msg_dim}"
            )
        if actor.value_features and not actor.value_local:
            raise ConfigError(
                f"actor {weights!r} reads the dp_sends_all rule's values (train.value_features,"
                ' train.value_source = "rule"), which a UAV process does not compute; evaluate'
                ' it with hamrl eval --checkpoint (value_source = "local" runs here)'
            )
        self.cfg = cfg
        self.values: LocalValues | None = None  # the actions' values from the row, if it reads them
        self.row_values: RowValues | None = None  # ``values`` on one row, as ``act`` reads them
        self._values_for(actor)
        self.row_actor = RowActor(actor)
        self.version = 0

    def _values_for(self, actor: NumpyActor) -> None:
        """The local values (``sim.values.local_values``) an actor with ``train.value_source =
        "local"`` reads, encoded as it was trained."""
        if not actor.value_features:
            self.values = self.row_values = None
        else:
            v = self.values
            want = (actor.value_clip, actor.value_log, actor.value_neutral, actor.value_reports)
            if v is None or (v.clip, v.log, v.neutral, v.reports) != want:
                env, risk = self.cfg.env, self.cfg.risk
                forecast = stored_forecast(risk, env.risk_history, env.horizon, SHIFT)
                self.values = LocalValues(
                    env, risk, clip=actor.value_clip, log=actor.value_log,
                    neutral=actor.value_neutral, reports=actor.value_reports, forecast=forecast,
                )  # fmt: skip
                self.row_values = RowValues(self.values)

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
        raw, _ = self.row_actor.message(row)
        return np.asarray(raw, np.float32)

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        legal = np.flatnonzero(mask)
        if legal.size == 1:  # the greedy decoding's choice whatever the logits: no forward pass
            return int(legal[0])
        avail = ages >= 0
        vfeat = None
        if self.row_values is not None:  # once per step, from the messages as received
            vfeat = self.row_values(row, uav, mask, msgs, avail)
        return self.row_actor.act(row, mask, msgs, avail, np.maximum(ages, 0), vfeat)

    def logits(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> np.ndarray:
        """The logits ``[N+1]`` that ``act`` decodes (illegal actions at ``ILLEGAL_LOGIT``): a
        sampling UAV draws from their softmax (``swarm.behaviour``)."""
        avail = ages >= 0
        vfeat = None
        if self.row_values is not None:
            vfeat = self.row_values(row, uav, mask, msgs, avail)
        logits, _ = self.row_actor.logits(row, mask, msgs, avail, np.maximum(ages, 0), vfeat)
        return logits

    def load(self, arrays: dict[str, np.ndarray], version: int) -> None:
        actor = NumpyActor(arrays)
        if actor.value_features and not actor.value_local:
            raise ValueError("they read the dp_sends_all rule's values, not computed here")
        self._values_for(actor)
        self.actor = actor
        self.row_actor = RowActor(actor)
        self.version = version
        log.info("loaded actor weights version %d", version)
