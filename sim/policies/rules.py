"""The reference rules, batched over episodes and agents: NNTM and its local variants, the
"pays" rules, risk threshold, always-execute, random; and the building blocks the research rules
share (``horizon_room``, ``nntm_horizon_targets``, ``group_offers``)."""

from __future__ import annotations

import numpy as np

from sim.env import BatchEnv
from sim.equations import agent_reward, execution_cost, execution_work, overload
from sim.obs import Observation, execute_actions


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


class RandomLegal:
    """Uniformly random legal actions from a seeded generator."""

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        scores = np.where(obs.action_mask, self.rng.random(obs.action_mask.shape), -1.0)
        return scores.argmax(axis=2).astype(np.int64)
