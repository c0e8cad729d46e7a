"""Exact single-UAV scheduling by dynamic programming: when to execute a known queue, known risk.

A UAV alone works through its queue in a fixed order (the head is the smallest remaining task and
stays the head while it is executed), so the k-th execution does a known work ``w_k`` from a known
load, and the only choice is which steps to spend on executions. The reward of the k-th execution
at step t is ``eta w_k - s v_t (1 + kappa ov_k)``; a backward DP over (step, executions done) gives
the best value of the queue from every start step, vectorised over many queues at once.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from sim.equations import agent_reward, execution_cost, execution_work, overload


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
    k = np.arange(steps, dtype=float)
    task = (cum[:, None, :] <= k[None, :, None]).sum(axis=2)  # [V, steps] task of execution k
    valid = k[None, :] < cum[:, -1:]
    task = np.minimum(task, h.shape[1] - 1)
    head = np.take_along_axis(h, task, 1)
    done_before = np.take_along_axis(start, task, 1)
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
    value = np.zeros((V, S + 1))  # after the last step: nothing more to earn
    value_from = np.zeros((V, S + 1))
    execute_gain = np.full(V, -np.inf)
    has = w > 0
    for t in range(S - 1, -1, -1):
        # [V, K] reward of execution k at step t: the agent's own part of Eq. 11
        reward = np.where(has, agent_reward(eta, w, factor * risk[:, t : t + 1]), -np.inf)
        take = reward + value[:, 1:]
        nxt = value.copy()
        np.maximum(value[:, :S], take, out=nxt[:, :S])
        if t == 0:
            execute_gain = take[:, 0] - value[:, 0]
        value = nxt
        value_from[:, t] = value[:, 0]
    return QueueValues(value_from, execute_gain > 0, execute_gain)
