"""A shipped actor (``actor.npz``) as a batched simulator policy, numpy only: no torch imported.

The leaders' messages go through the same inter-group budget the trainer and the swarm use
(``learner.runtime.message_budget.MessageChannel``): each step the channel decides which leaders
send (and
at how many bits), the leaders' messages are computed from their own observation rows, and the
agents act greedily on what was delivered (stale messages keep their age). This is what
``hamrl eval --checkpoint models/<name>`` runs, and it equals the torch actor's argmax
(``tests/test_learner_np_policy.py``). A MAPPO or MAAC actor (``learner.runtime.flat.FlatActor``,
chosen by the file's ``meta.algo``) sends no messages and acts on its own observation alone
(``tests/test_learner_np_flat.py``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from configs.bus import BudgetConfig
from configs.errors import ConfigError
from learner.runtime.actor import NumpyActor
from learner.runtime.flat import ALGOS as FLAT_ALGOS
from learner.runtime.flat import FlatActor, algo_of
from learner.runtime.message_budget import MessageChannel, received

if TYPE_CHECKING:
    from sim.env import BatchEnv
    from sim.obs import Observation
    from sim.values.local_values import LocalRule
    from sim.values.value_sends import ValueSends

ACTOR_FILE = "actor.npz"
BEST_ACTOR_FILE = "best_actor.npz"  # a run folder's validation-selected actor (learner.train)
CONFIG_FILE = "config.toml"
TRAIN_FILE = "train.json"


def variant_budget_config(
    budget: BudgetConfig, budgeted: bool, messages: bool, raw_dim: int
) -> BudgetConfig:
    """The budget a hybrid variant runs under (one rule for the trainer and the numpy policy):
    unbudgeted (HAMA) messages are raw ``raw_dim`` floats, always delivered; a variant without
    messages sends none; HAMRL is budgeted and quantised at ``budget.bits``."""
    if not budgeted:
        return BudgetConfig(bits=32, min_bits=1, d_msg=raw_dim)
    if not messages:
        return dataclasses.replace(budget, no_messages=True)
    return budget


def actor_budget(actor: NumpyActor, budget: BudgetConfig) -> BudgetConfig:
    """The budget of an exported actor's variant, from its metadata."""
    return variant_budget_config(budget, actor.quantise, actor.algo != "hamrl_nomsg", actor.msg_dim)


def load_actor(path: str | Path) -> NumpyActor | FlatActor:
    """An exported ``.npz`` (no pickles) as the numpy actor of its ``meta.algo``: MAPPO and MAAC
    files as ``FlatActor``, every hybrid (HAMRL, HAMA, ablations) as ``NumpyActor``."""
    with np.load(Path(path), allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return FlatActor(arrays) if algo_of(arrays) in FLAT_ALGOS else NumpyActor(arrays)


class NumpyPolicy:
    """``(env, obs) -> actions [B, N]`` of a ``NumpyActor``, messages under the budget, or of a
    ``FlatActor`` (MAPPO, MAAC), which sends none."""

    def __init__(self, actor: NumpyActor | FlatActor, budget: BudgetConfig) -> None:
        self.actor = actor
        if isinstance(actor, FlatActor):
            self.budget = dataclasses.replace(budget, no_messages=True)
        else:
            self.budget = actor_budget(actor, budget)
        self._channel: tuple[int, MessageChannel] | None = None
        self._value_rule: ValueSends | LocalRule | None = None  # the values the actor reads
        if actor.value_features:
            from sim.policies import value_rule

            self._value_rule = value_rule(
                actor.value_clip,
                actor.value_log,
                actor.value_local,
                actor.value_neutral,
                isinstance(actor, NumpyActor) and actor.value_reports,
            )

    def check(self, n_uavs: int, n_groups: int, sizes: tuple[int, ...]) -> None:
        """A one-line error when the actor was trained for another swarm shape."""
        a = self.actor
        mine = (a.n_uavs, a.n_groups, tuple(int(s) for s in a.sizes))
        if mine != (n_uavs, n_groups, tuple(sizes)):
            raise ConfigError(
                f"actor was trained for {a.n_uavs} UAVs in {a.n_groups} groups of sizes "
                f"{list(mine[2])}; this config has {n_uavs} UAVs in {n_groups} groups of sizes "
                f"{list(sizes)}"
            )

    def channel(self, env: BatchEnv) -> MessageChannel:
        actor = self.actor
        assert isinstance(actor, NumpyActor), "a flat actor (MAPPO, MAAC) sends no messages"
        if self._channel is None or self._channel[0] != id(env):
            ch = MessageChannel(self.budget, env.B, env.M, actor.msg_dim)
            self._channel = (id(env), ch)
        return self._channel[1]

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        actor = self.actor
        if isinstance(actor, FlatActor):
            rule = self._value_rule
            vfeat = None if rule is None else rule.features(env, obs)
            return np.asarray(actor.act(obs.flat, obs.action_mask, vfeat=vfeat), dtype=np.int64)
        return np.asarray(actor.act(*self.inputs(env, obs)), dtype=np.int64)

    def inputs(self, env: BatchEnv, obs: Observation) -> tuple[Any, ...]:
        """``NumpyActor.act`` / ``logits``' arguments at ``obs`` (observations, masks, the
        messages as received, their availability and ages, the actions' values); it advances
        the message channel by one step, as acting does."""
        actor = self.actor
        assert isinstance(actor, NumpyActor) and env.state is not None
        ch = self.channel(env)
        has_leader = obs.leader >= 0
        ch.begin_step(env.state.t == 0, has_leader)
        snap = ch.snapshot()
        flat = obs.flat
        rows = np.arange(env.B)[:, None]
        leader_obs = flat[rows, np.maximum(obs.leader, 0)]  # [B, M, D]
        _, sent = actor.leader_message(leader_obs, snap["bits"])
        msgs, avail, ages = received(sent, snap | {"delivered": snap["delivered"] & has_leader})
        ch.receive(sent)
        vfeat = None
        rule = self._value_rule
        if rule is not None and getattr(rule, "reports", False):  # from the messages received
            vfeat = cast("LocalRule", rule).features(env, obs, msgs=msgs, avail=avail)
        elif rule is not None:
            vfeat = rule.features(env, obs)
        return flat, obs.action_mask, msgs[:, None], avail[:, None], ages[:, None], vfeat


@dataclasses.dataclass(frozen=True)
class ShippedActor:
    """A model folder (``models/<name>/``): the actor, its run config and its training record."""

    path: Path
    actor: NumpyActor | FlatActor
    config_text: str
    train: dict[str, Any]


def load_shipped(path: str | Path) -> ShippedActor:
    """Read ``actor.npz``, ``config.toml`` and ``train.json`` (optional) of a model folder; of
    a training run's folder its validation-selected ``best_actor.npz`` where it has one; of a
    ``.npz`` path that file (and its folder's config)."""
    folder = Path(path)
    if folder.is_file() and folder.suffix == ".npz":
        folder, npz = folder.parent, folder
    else:
        best = folder / BEST_ACTOR_FILE
        npz = best if best.is_file() else folder / ACTOR_FILE
    cfg = folder / CONFIG_FILE
    for need in (npz, cfg):
        if not need.is_file():
            raise ConfigError(f"{folder} is not a model folder: {need.name} is missing")
    meta = folder / TRAIN_FILE
    train = json.loads(meta.read_text(encoding="utf-8")) if meta.is_file() else {}
    return ShippedActor(folder, load_actor(npz), cfg.read_text(encoding="utf-8"), train)
