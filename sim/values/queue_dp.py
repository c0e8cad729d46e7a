"""Exact single-UAV scheduling by dynamic programming: when to execute a known queue, known risk.

A UAV alone works through its queue in a fixed order (the head is the smallest remaining task and
stays the head while it is executed), so the k-th execution does a known work ``w_k`` from a known
load, and the only choice is which steps to spend on executions. The reward of the k-th execution
at step t is ``eta w_k - s v_t (1 + kappa ov_k)`` (``sim.equations.agent_reward``); a backward DP
over (step, executions done) gives the best value of the queue from every start step, vectorised
over many queues at once: only the states a schedule can reach (by step t at most t executions,
and no more than the longest queue holds), laid out execution-first so that each step's update
runs over contiguous memory (about 3x faster than the full square on row-major arrays, the same
floats: ``bench/value_speed.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from sim.equations import execution_cost, execution_work, overload, queue_loads

if TYPE_CHECKING:
    from sim.env import BatchEnv


class QueueValues(NamedTuple):
    """DP results for V queues over the remaining ``S`` steps."""

    value_from: np.ndarray  # [V, S + 1] best reward of the whole queue started at step t0 + k
    execute_now: np.ndarray  # [V] whether the best schedule from t0 executes at t0
    execute_gain: np.ndarray  # [V] best value executing at t0 minus best value waiting (-inf: none)


def execution_works(works: np.ndarray, speed: np.ndarray, steps: int) -> np.ndarray:
    """[V, steps] work of each successive execution of the queues ``works`` [V, Q].

    ``works`` holds each queue's remaining workloads in ascending order, padded with 0 at the
    end; an execution does ``min(s, remaining head)``; 0 once the queue (or ``steps``) runs out.
    """
    V = works.shape[0]
    h = works[:, :steps]
    if h.shape[1] == 0:
        return np.zeros((V, steps))
    s = speed[:, None]
    n = np.ceil(h / s)  # executions per task (0 for padding)
    cum = np.cumsum(n, axis=1)
    start = cum - n
    Q = h.shape[1]
    # [V, steps] task of execution k: how many tasks end at or before k, by a count of the end
    # steps (O(V (Q + steps)); fmin sends a nan of speed 0 past the last step, as <= would)
    end = np.fmin(cum, steps).astype(np.int64) + (np.arange(V) * (steps + 1))[:, None]
    ends = np.bincount(end.ravel(), minlength=V * (steps + 1)).reshape(V, steps + 1)
    task = np.minimum(np.cumsum(ends[:, :steps], axis=1), Q - 1)
    k = np.arange(steps, dtype=float)
    valid = k[None, :] < cum[:, -1:]
    rows = np.arange(V)[:, None]
    head = h[rows, task]
    done_before = start[rows, task]
    w = execution_work(s, head - s * (k[None, :] - done_before))
    return np.where(valid, w, 0.0)


def queue_values(
    works: np.ndarray,
    load: np.ndarray,
    speed: np.ndarray,
    risk: np.ndarray,
    eta: float,
    kappa: float,
    h_cap: float,
) -> QueueValues:
    """Best single-UAV schedules of V queues over the steps whose risks are ``risk`` [V, S].

    ``works`` [V, Q] ascending remaining workloads (0 padded), ``load`` [V] each queue's total
    (tasks beyond the first S count for the overload), ``speed`` [V].
    """
    V, S = risk.shape
    w = execution_works(works, speed, S)  # [V, S]
    before = load[:, None] - (np.cumsum(w, axis=1) - w)
    # [V, K] Eq. 4's cost per unit risk of execution k (E is linear in v)
    factor = execution_cost(speed[:, None], 1.0, overload(before, h_cap), kappa)
    has = w > 0
    K = int(has.sum(1).max()) if V else 0  # executions of the longest queue: beyond, none earn
    # [K, V], execution k first so that each step's slices are contiguous; the reward of
    # execution k at step t (the agent's own part of Eq. 11) is gain_k - factor_k v_t, -inf
    # where the queue has no k-th execution (factor 1 there: no 0 x inf)
    gain = np.ascontiguousarray(np.where(has, eta * w, -np.inf)[:, :K].T)
    factor = np.ascontiguousarray(np.where(has, factor, 1.0)[:, :K].T)
    risk_t = np.ascontiguousarray(risk.T)  # [S, V]
    value = np.zeros((K + 1, V))  # best value from step t with k executions done
    value_from = np.zeros((S + 1, V))  # after the last step: nothing more to earn
    execute_gain = np.full(V, -np.inf)
    buf = np.empty((K, V))
    for t in range(S - 1, -1, -1):
        n = min(t + 1, K)  # by step t at most t executions are done
        if n > 0:
            take = buf[:n]
            np.multiply(factor[:n], risk_t[t], out=take)
            np.subtract(gain[:n], take, out=take)
            take += value[1 : n + 1]
            if t == 0:
                execute_gain = take[0] - value[0]
            np.maximum(value[:n], take, out=value[:n])
        value_from[t] = value[0]
    return QueueValues(np.ascontiguousarray(value_from.T), execute_gain > 0, execute_gain)


def queue_table(
    row: np.ndarray, work: np.ndarray, rows: int, width: int
) -> tuple[np.ndarray, np.ndarray]:
    """[rows, width] ascending workloads of each row's queue (0 padded) and [rows] total loads."""
    order = np.lexsort((work, row))
    row, wk = row[order], work[order]
    rank = np.arange(len(row)) - np.searchsorted(row, row, side="left")
    out = np.zeros((rows, width))
    keep = rank < width
    out[row[keep], rank[keep]] = wk[keep]
    return out, queue_loads(row, wk, rows)


def uav_risk(env: BatchEnv, window: np.ndarray, steps: int) -> np.ndarray:
    """[B * N, steps] the risk of each UAV's region at the next ``steps`` steps from now, read
    from ``window`` [B, M, L + T]; ``inf`` past step T (no execution there pays)."""
    st = env.state
    assert st is not None
    B, N = env.B, env.N
    t0 = np.minimum(st.t, env.T - 1)
    cols = env.L - 1 + t0[:, None] + np.arange(steps)[None, :]  # [B, S]
    cols = np.minimum(cols, env.L - 1 + env.T - 1)
    gr = window[np.arange(B)[:, None, None], env.group_of[None, :, None], cols[:, None, :]]
    left = (env.T - t0)[:, None, None] > np.arange(steps)[None, None, :]
    return np.where(left, gr, np.inf).reshape(B * N, steps)


def add_task(q: np.ndarray, extra: np.ndarray, width: int) -> np.ndarray:
    """[V, width] each ascending queue ``q`` [V, Q] (0 padded) with one more task of workload
    ``extra`` [V], still ascending and 0 padded, cut to ``width``."""
    merged = np.concatenate([np.where(q > 0, q, np.inf), extra[:, None]], axis=1)
    merged = np.sort(merged, axis=1)[:, :width]
    return np.where(np.isfinite(merged), merged, 0.0)
