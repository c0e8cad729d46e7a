"""The research rules and planners: what the experiments, the research recipes' teachers and
the value inputs use beside the reference policies (``sim.policies.POLICIES``). Registered
separately (``RESEARCH_POLICIES``); ``sim.policies.make_policy`` builds either."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from sim.env import BatchEnv
from sim.evaluate import Policy
from sim.obs import Observation, execute_actions
from sim.policies.rules import (
    HORIZON_FRAC,
    group_offers,
    horizon_room,
    nntm_horizon_targets,
)

if TYPE_CHECKING:
    from sim.values.local_values import LocalRule
    from sim.values.value_sends import ValueSends


def standby(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Never act (a floor: zero cost, zero completion)."""
    return np.zeros((env.B, env.N), dtype=np.int64)


def nntm_groups(env: BatchEnv, obs: Observation, frac: float = HORIZON_FRAC) -> np.ndarray:
    """``nntm_horizon`` plus inter-group migrations on the leaders' offers (a message rule).

    A UAV that cannot finish its queue and has no mate with room for its head sends the head
    to the other group whose offered member (``group_offers``) has the most room, if that room
    holds the head; otherwise as ``nntm_horizon``. Beyond its own group it uses only what each
    leader could announce in its group message: which member has the most room, and how much.
    """
    dv = env.derived
    assert dv is not None
    act = nntm_horizon_targets(env, obs, frac)
    room = horizon_room(env, frac)  # [B, N]
    offer = group_offers(env, room)  # [B, M]
    offer_room = np.take_along_axis(room, offer, 1)  # [B, M]
    other = env.group_of[:, None] != np.arange(env.M)[None, :]  # [N, M]
    to_offer = np.broadcast_to((offer + 1)[:, None, :], (env.B, env.N, env.M))
    legal = np.take_along_axis(obs.action_mask, to_offer, 2)  # [B, N, M] sender i -> offer m
    score = np.where(other[None] & legal, offer_room[:, None, :], -np.inf)  # [B, N, M]
    best = score.argmax(axis=2)  # [B, N]
    best_room = np.take_along_axis(score, best[..., None], 2)[..., 0]
    head = dv.head_work
    send = (act == 0) & (room < 0) & (head > 0) & (best_room >= head)
    target = np.take_along_axis(offer, best, 1)  # [B, N]
    act = np.where(send, target + 1, act)
    return np.where(act > 0, act, execute_actions(env, obs))


def _planner_causal(seed: int) -> Policy:
    from sim.policies.planner_reward import RewardPlanner

    return RewardPlanner(causal=True)


def _horizon_dp(seed: int) -> Policy:
    from sim.policies.local_dp import HorizonDP

    return HorizonDP(nntm_horizon_targets)


def _dp_sends(seed: int) -> Policy:
    from sim.values.value_sends import ValueSends

    return ValueSends(group_offers, horizon_room)


def value_rule(
    clip: float | None = None,
    log: bool = False,
    local: bool = False,
    neutral: bool = False,
    reports: bool = False,
) -> ValueSends | LocalRule:
    """The ``dp_sends_all`` rule, whose ``ValueSends.features`` an actor trained with
    ``train.value_features`` reads, encoded with ``clip`` (default ``FEATURE_CLIP``,
    ``train.value_clip``) and ``log`` (a log scale, ``sim.values.value_sends.encode_value``; an
    actor's ``meta.value_log``);
    ``local``: the ``dp_local`` rule instead (``sim.values.local_values``, ``train.value_source``;
    ``neutral``: another group's member valued 0, ``"local_neutral"``; ``reports``: valued on
    its leader's report, ``"reports"``, the ``dp_reports`` rule)."""
    from sim.values.local_values import LocalRule
    from sim.values.value_sends import FEATURE_CLIP, SHIFT, ValueSends

    c = FEATURE_CLIP if clip is None else clip
    if local or reports:
        return LocalRule(c, log, neutral, reports)
    return ValueSends(group_offers, horizon_room, every_member=True, shift=SHIFT, clip=c, log=log)


def _dp_sends_all(seed: int) -> Policy:
    return value_rule()


def _dp_local(seed: int) -> Policy:
    from sim.values.local_values import LocalRule

    return LocalRule()


def _dp_reports(seed: int) -> Policy:
    from sim.values.local_values import LocalRule

    return LocalRule(reports=True)


def _planner_greedy(seed: int) -> Policy:
    from sim.policies.planner import Planner

    return Planner()


RESEARCH_POLICIES: dict[str, Callable[[int], Policy]] = {
    "standby": lambda seed: standby,
    "nntm_groups": lambda seed: nntm_groups,
    "horizon_dp": _horizon_dp,
    "dp_sends": _dp_sends,
    "dp_sends_all": _dp_sends_all,
    "dp_local": _dp_local,
    "dp_reports": _dp_reports,
    "planner_causal": _planner_causal,
    "planner_greedy": _planner_greedy,
}
"""name -> factory(seed) of each research rule (``configs.run.RESEARCH_POLICY_NAMES``, in this
order): the floor, the message rule, the local DP, the value rules (``dp_sends_all``, ``dp_local``
and ``dp_reports`` are the values' rules of ``train.value_source``), the planners without
foresight or completion first."""
