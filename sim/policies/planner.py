"""The completion-first greedy planner (`planner_greedy`): assignment re-balancing, risk-timed runs.

It sees every queue and the whole future risk window (``env.state``) but it ranks completion
first, not the reward (``planner``, ``sim.policies.planner_reward``, maximises the reward). Each
step:

1. **Steps needed.** UAV i needs ``n_i = sum_k ceil(h_k / s_i)`` execution steps to finish its
   queue (one head per step, so a small head wastes capacity); it has ``T - t`` steps left.
2. **Re-balance by assignment.** A saturated UAV (``n_i > T - t``) that hands its head ``h`` to
   another UAV spends one step instead of ``ceil(h / s_i)``, freeing ``ceil(h / s_i) - 1`` steps
   of speed ``s_i`` for its backlog; a receiver j can take it if it has ``ceil(h / s_j)`` spare
   steps after its own queue. The value of the pair is ``eta * s_i * (ceil(h / s_i) - 1) -
   l_ij``; ``scipy.optimize.linear_sum_assignment`` picks the best one-to-one pairs per episode
   (positive values only).
3. **Risk-timed execution.** Everyone else executes when the step pays (``v_t < eta``) or when
   ``v_t`` is among the ``n_i`` lowest risks of its region's remaining steps, i.e. the work that
   must be done anyway is done at the calmest steps the future holds.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from sim.env import BatchEnv
from sim.obs import Observation, execute_actions


def steps_needed(env: BatchEnv) -> np.ndarray:
    """[B, N] execution steps each UAV needs to finish its queue alone."""
    st = env.state
    assert st is not None
    live = st.owner >= 0
    b = np.broadcast_to(np.arange(env.B)[:, None], st.owner.shape)
    speed = st.speed[b, np.where(live, st.owner, 0)]
    steps = np.where(live, np.ceil(st.remaining / speed), 0.0)
    seg = (b * env.N + np.where(live, st.owner, 0)).ravel()
    return np.bincount(seg, weights=steps.ravel(), minlength=env.B * env.N).reshape(env.B, env.N)


def calm_rank(env: BatchEnv) -> np.ndarray:
    """[B, N] how many of the remaining steps of i's region are calmer than now (ties: earlier)."""
    st = env.state
    assert st is not None
    t = np.minimum(st.t, env.T - 1)
    cols = env.L - 1 + np.arange(env.T)  # column of each step
    future = st.risk[:, :, cols]  # [B, M, T]
    step = np.arange(env.T)[None, None, :]
    now = np.take_along_axis(future, t[:, None, None].repeat(env.M, 1), 2)  # [B, M, 1]
    ahead = step >= t[:, None, None]
    calmer = ahead & ((future < now) | ((future == now) & (step < t[:, None, None])))
    return calmer.sum(axis=2)[:, env.group_of]  # [B, N]


def _future_mean(env: BatchEnv) -> np.ndarray:
    """[B, N] mean risk of each UAV's region over the remaining steps."""
    st = env.state
    assert st is not None
    cols = env.L - 1 + np.arange(env.T)
    ahead = np.arange(env.T)[None, :] >= np.minimum(st.t, env.T - 1)[:, None]  # [B, T]
    future = st.risk[:, :, cols]  # [B, M, T]
    mean = (future * ahead[:, None, :]).sum(2) / np.maximum(ahead.sum(1), 1)[:, None]
    return mean[:, env.group_of]


class Planner:
    """Centralised planner (full information); a ``Policy``."""

    def __init__(self, min_value: float = 0.0) -> None:
        self.min_value = min_value

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        st, dv, c = env.state, env.derived, env.cfg
        assert st is not None and dv is not None
        left = (env.T - st.t)[:, None]  # [B, 1]
        need = steps_needed(env)
        execute = execute_actions(env, obs)
        pays = dv.risk_now < c.eta
        actions = np.where(pays | (calm_rank(env) < need), execute, 0)
        overloaded = dv.load > c.h_cap
        sender = ((need > left) | overloaded) & (dv.qlen > 0) & st.alive & ~st.done[:, None]
        if not sender.any():
            return actions
        head = dv.head_work
        own_steps = np.ceil(head / st.speed)
        saturated = need > left
        saved = np.where(saturated, c.eta * st.speed * (own_steps - 1.0), 0.0)  # freed steps
        # the sender's overload factor drops on its remaining executions: kappa * v * s * dH / H_cap
        mean_risk = _future_mean(env)  # [B, N]
        runs = np.minimum(need, left)
        shed = np.minimum(head, np.maximum(dv.load - c.h_cap, 0.0)) / c.h_cap
        saved += c.kappa * mean_risk * st.speed * runs * shed
        spare = left - 1 - need  # [B, N] steps a receiver has after its own queue
        # steps the receiver j needs for sender i's head: ceil(h_i / s_j)
        theirs = np.ceil(head[:, :, None] / st.speed[:, None, :])  # [B, N(i), N(j)]
        over_j = np.maximum(dv.load, c.h_cap)[:, None, :]
        gained = (np.maximum(dv.load[:, None, :] + head[:, :, None], c.h_cap) - over_j) / c.h_cap
        runs_j = np.minimum(need[:, None, :] + theirs, left[:, :, None])
        penalty = c.kappa * (mean_risk * st.speed)[:, None, :] * runs_j * gained
        feasible = (
            sender[:, :, None]
            & (theirs <= spare[:, None, :])
            & st.alive[:, None, :]
            & (dv.qlen[:, None, :] < c.q_max)
            & ~np.eye(env.N, dtype=bool)[None]
        )
        value = np.where(feasible, saved[:, :, None] - st.cost - penalty, -np.inf)
        for b in np.flatnonzero(sender.any(axis=1) & feasible.any(axis=(1, 2))):
            rows = np.flatnonzero(feasible[b].any(axis=1))
            cols = np.flatnonzero(feasible[b].any(axis=0))
            sub = value[b][np.ix_(rows, cols)]
            gain = np.where(np.isfinite(sub), sub, -1e9)
            r, k = linear_sum_assignment(gain, maximize=True)
            take = gain[r, k] > self.min_value
            actions[b, rows[r[take]]] = cols[k[take]] + 1
        return actions
