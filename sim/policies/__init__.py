"""Reference policies, batched over episodes and agents: NNTM, risk-threshold, baselines."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from sim.env import BatchEnv
from sim.equations import agent_reward, execution_cost, execution_work, overload
from sim.errors import SimError
from sim.evaluate import Policy
from sim.obs import Observation, execute_actions

if TYPE_CHECKING:
    from sim.values.local_values import LocalRule
    from sim.values.value_sends import ValueSends


def standby(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Never act (a floor: zero cost, zero completion)."""
    return np.zeros((env.B, env.N), dtype=np.int64)


def always_execute(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Execute the head whenever there is one; never migrate."""
    return execute_actions(env, obs)


def risk_threshold(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Execute only while the local risk ``v_t`` is below ``eta`` never migrate."""
    calm = obs.risk[:, :, -1] < env.cfg.eta
    return np.where(calm, execute_actions(env, obs), 0)


def execution_pays(env: BatchEnv) -> np.ndarray:
    """[B, N] where executing the head earns more than it costs this step (local information).

    ``eta * min(s_i, h_head) > s_i * v_t * (1 + kappa * ov_i)``: the step's own reward of
    executing, from the agent's own speed, head, load and regional risk only.
    """
    st, dv, c = env.state, env.derived, env.cfg
    assert st is not None and dv is not None
    work = execution_work(st.speed, dv.head_work)
    cost = execution_cost(st.speed, dv.risk_now, overload(dv.load, c.h_cap), c.kappa)  # Eq. 4
    return np.asarray(agent_reward(c.eta, work, cost) > 0.0)  # its own part of Eq. 11


def exec_if_pays(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Execute only where this step's own reward is positive, else stand by; never migrate."""
    return np.where(execution_pays(env), execute_actions(env, obs), 0)


def nntm_targets(env: BatchEnv, obs: Observation) -> np.ndarray:
    """[B, N] NNTM's migration action (target + 1) for each agent, 0 where NNTM would not migrate.

    ``H_i > H_cap`` migrates the head to the nearest alive group mate with ``H_j < H_cap`` (by
    intra-group migration cost, which grows with distance).
    """
    st, dv, cap = env.state, env.derived, env.cfg.h_cap
    assert st is not None and dv is not None
    same = env.group_of[:, None] == env.group_of[None, :]
    np.fill_diagonal(same, False)
    target_ok = same[None] & (st.alive & (dv.load < cap))[:, None, :]  # [B, N, N]
    cost = np.where(target_ok, st.cost, np.inf)
    nearest = cost.argmin(axis=2)  # [B, N]
    has_target = np.isfinite(np.take_along_axis(cost, nearest[:, :, None], 2)[:, :, 0])
    migrate = (dv.load > cap) & has_target
    migrate &= np.take_along_axis(obs.action_mask, (nearest + 1)[:, :, None], 2)[:, :, 0]
    return np.where(migrate, nearest + 1, 0).astype(np.int64)


def nntm_pays(env: BatchEnv, obs: Observation) -> np.ndarray:
    """NNTM's migrations; otherwise execute only where it pays (``exec_if_pays``)."""
    migrate = nntm_targets(env, obs)
    return np.where(migrate > 0, migrate, exec_if_pays(env, obs))


def nntm(env: BatchEnv, obs: Observation) -> np.ndarray:
    """Nearest-neighbour task migration: an overloaded UAV sends its head to the nearest mate.

    ``H_i > H_cap`` migrates the head to the nearest alive group mate with ``H_j < H_cap`` (by
    intra-group migration cost, which grows with distance); otherwise executes. Risk-unaware.
    """
    migrate = nntm_targets(env, obs)
    return np.where(migrate > 0, migrate, execute_actions(env, obs))


HORIZON_FRAC = 0.8
"""Share of a UAV's capacity to the horizon that ``nntm_horizon`` counts on (chosen among
1.0 / 0.8 / 0.6 on the validation seeds 1,000,000.. of configs/paper.toml; docs/model.md)."""


def horizon_room(env: BatchEnv, frac: float = HORIZON_FRAC) -> np.ndarray:
    """[B, N] spare capacity to the horizon, ``room_i = frac * s_i * (T - t) - H_i``."""
    st, dv = env.state, env.derived
    assert st is not None and dv is not None
    left = (env.T - st.t)[:, None].astype(np.float64)  # [B, 1]
    return np.asarray(frac * st.speed * left - dv.load)


def nntm_horizon_targets(env: BatchEnv, obs: Observation, frac: float = HORIZON_FRAC) -> np.ndarray:
    """[B, N] the horizon-aware NNTM's migration action (target + 1), 0 where it keeps its head.

    A UAV's spare capacity to the horizon is ``room_i = frac * s_i * (T - t) - H_i``. A UAV that
    cannot finish its queue (``room_i < 0``) sends its head to the group mate with the most room,
    if that mate has room for it (``room_j >= h_head``). Local information only: the agent's
    own speed, load and step, and its mates' speed and load (their reports in the swarm).
    """
    st, dv = env.state, env.derived
    assert st is not None and dv is not None
    room = horizon_room(env, frac)  # [B, N]
    same = env.group_of[:, None] == env.group_of[None, :]
    np.fill_diagonal(same, False)
    ok = same[None] & st.alive[:, None, :] & obs.action_mask[:, :, 1:]  # [B, N, N]
    score = np.where(ok, room[:, None, :], -np.inf)
    best = score.argmax(axis=2)  # [B, N]
    best_room = np.take_along_axis(score, best[:, :, None], 2)[:, :, 0]
    head = dv.head_work
    migrate = (room < 0) & (head > 0) & (best_room >= head)
    return np.where(migrate, best + 1, 0).astype(np.int64)


def nntm_horizon(env: BatchEnv, obs: Observation) -> np.ndarray:
    """NNTM with the horizon in view: migrate when the queue cannot be finished by step ``T``
    (to the mate with the most spare capacity), otherwise execute. Risk-unaware."""
    migrate = nntm_horizon_targets(env, obs)
    return np.where(migrate > 0, migrate, execute_actions(env, obs))


def group_offers(env: BatchEnv, room: np.ndarray) -> np.ndarray:
    """[B, M] each group's offer: the UAV (index) of its alive member with the most ``room``
    (``horizon_room``); what a leader computes from its mates' reports and could put in its
    group message, with that room (two numbers)."""
    st = env.state
    assert st is not None
    alive_room = np.where(st.alive, room, -np.inf)  # [B, N]
    member = env.group_of[None, :] == np.arange(env.M)[:, None]  # [M, N]
    per_group = np.where(member[None], alive_room[:, None, :], -np.inf)  # [B, M, N]
    return np.asarray(per_group.argmax(axis=2))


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


class RandomLegal:
    """Uniformly random legal actions from a seeded generator."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        scores = np.where(obs.action_mask, self.rng.random(obs.action_mask.shape), -1.0)
        return scores.argmax(axis=2).astype(np.int64)


def _planner(seed: int) -> Policy:
    from sim.policies.planner_reward import RewardPlanner

    return RewardPlanner()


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
    ``train.value_features`` reads, encoded with ``clip`` (default ``FEATURE_CLIP``) and
    ``log`` (``sim.values.value_sends.encode_value``; ``train.value_clip`` / ``train.value_log``);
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


POLICIES: dict[str, Callable[[int], Policy]] = {
    "nntm": lambda seed: nntm,
    "exec_if_pays": lambda seed: exec_if_pays,
    "nntm_pays": lambda seed: nntm_pays,
    "nntm_horizon": lambda seed: nntm_horizon,
    "nntm_groups": lambda seed: nntm_groups,
    "risk_threshold": lambda seed: risk_threshold,
    "always_execute": lambda seed: always_execute,
    "random": RandomLegal,
    "standby": lambda seed: standby,
    "horizon_dp": _horizon_dp,
    "dp_sends": _dp_sends,
    "dp_sends_all": _dp_sends_all,
    "dp_local": _dp_local,
    "dp_reports": _dp_reports,
    "planner": _planner,
    "planner_causal": _planner_causal,
    "planner_greedy": _planner_greedy,
}
"""name -> factory(seed) of each reference policy (``configs.run.POLICY_NAMES``, in this order);
the planner is centralised."""


def make_policy(name: str, seed: int = 0) -> Policy:
    """The policy called ``name``; an unknown name is a one-line error listing the allowed ones."""
    factory = POLICIES.get(name)
    if factory is None:
        raise SimError(f"unknown policy {name!r}: allowed {', '.join(POLICIES)}")
    return factory(seed)
