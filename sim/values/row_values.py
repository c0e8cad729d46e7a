"""``LocalValues.rows`` for one agent's row, as a UAV process computes it once per step.

``sim.values.local_values.LocalValues`` values a batch of rows in three single-UAV DPs (the
senders' queues, the sends to the mates, the sends to other groups' members), each a Python loop
over the remaining steps, and pays its batching (``np.unique`` over distinct risks, index
broadcasts) on every call. A UAV values one row: ``RowValues`` runs one DP over the sender's
queue (with and without its head) and every receiver the mask allows (without and with the
head), and reads the agent's static parts (its mate slots, the other groups' members) from
tables built once.

The floats are ``LocalValues.rows``' own: every DP row's arithmetic is elementwise, the same
operations in the same order, and a row's value does not depend on the rows beside it
(``tests/test_uav_decision.py`` compares the two bit for bit).
"""

from __future__ import annotations

import numpy as np

from sim.equations import execution_cost, overload
from sim.obs import GroupField, MateField, OwnField
from sim.values.local_values import DECIMALS, REPORTED, LocalValues, message_reports
from sim.values.queue_dp import add_task, execution_works
from sim.values.value_sends import encode_value


def _clean(x: np.ndarray) -> np.ndarray:
    return np.round(x, DECIMALS)


def shared_risk_values(works: np.ndarray, load: np.ndarray, speed: np.ndarray, risk: np.ndarray,
                       eta: float, kappa: float, h_cap: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """``sim.values.queue_dp.queue_values`` of V queues that share one risk row ``risk`` [S],
    with its floats, reduced to what a sender reads: (each queue's best value from now [V],
    from the next step [V], the gain of executing now over waiting [V], -inf: none)."""
    V, S = works.shape[0], risk.shape[0]
    w = execution_works(works, speed, S)  # [V, S]
    has = w > 0
    K = int(has.sum(1).max()) if V else 0  # executions of the longest queue: beyond, none earn
    if K == 0:
        return np.zeros(V), np.zeros(V), np.full(V, -np.inf)
    w, has = w[:, :K], has[:, :K]  # the first K executions' loads are the full rows' own
    before = load[:, None] - (np.cumsum(w, axis=1) - w)
    factor = execution_cost(speed[:, None], 1.0, overload(before, h_cap), kappa)
    gain = np.ascontiguousarray(np.where(has, eta * w, -np.inf).T)  # [K, V]
    factor = np.ascontiguousarray(np.where(has, factor, 1.0).T)
    value = np.zeros((K + 1, V))  # best value from step t with k executions done
    buf = np.empty((K, V))
    mul, sub, add, top = np.multiply, np.subtract, np.add, np.maximum
    every = (factor, gain, buf, value[1:], value[:K])  # the steps that reach all K executions
    for t in range(S - 1, 0, -1):
        if t + 1 >= K:
            f, g, b, after, here = every
        else:  # by step t at most t executions are done
            n = t + 1
            f, g, b, after, here = factor[:n], gain[:n], buf[:n], value[1 : n + 1], value[:n]
        mul(f, risk[t], out=b)
        sub(g, b, out=b)
        add(b, after, out=b)
        top(here, b, out=here)
    later = value[0].copy()
    now = (gain[0] - factor[0] * risk[0]) + value[1]
    return np.maximum(value[0], now), later, now - value[0]


class RowValues:
    """``LocalValues.rows`` of one row (``row``: the agent's flat row [D], its id, its action
    mask [N + 1], with ``reports`` the messages [M, d] it received and whether each has
    arrived [M]): the same float32 values [N + 1]."""

    def __init__(self, values: LocalValues) -> None:
        self.values = values
        c, lay = values.cfg, values.layout
        self.cfg = c
        K, G, M = lay.queue_obs, lay.max_group, lay.n_groups
        sizes, start = lay.sizes, 0
        self.cols: dict[str, slice] = {}
        for name, width in sizes.items():
            self.cols[name] = slice(start, start + width)
            start += width
        self.G, self.M, self.K = G, M, K
        self.own_time = lay.own_col(OwnField.TIME)
        self.own_speed = lay.own_col(OwnField.SPEED)
        self.own_load = lay.own_col(OwnField.LOAD)
        self.own_qlen = lay.own_col(OwnField.QUEUE_LENGTH)
        self.members = values.members  # [M, G], -1: padding
        self.member_safe = np.maximum(values.members, 0)
        self.member_real = values.members >= 0
        self.slot_safe = np.maximum(values.mate_ids, 0)  # [N, G] a mate slot's UAV
        self.group_of = values.group_of
        # another group's member, per agent's group: [M, M] whether group m is another one
        self.other_group = ~np.eye(M, dtype=bool)
        # ``neutral``: the columns of another group's members, per agent
        self.neutral_cols = values.group_of[:, None] != values.group_of[None, :]
        # every candidate receiver of an agent: its G mate slots, then the M x G members; the
        # least a reported load or queue length is read as (another group's: 0)
        self.floor = np.concatenate([np.full(G, -np.inf), np.zeros(M * G)])
        self.member_group = np.repeat(np.arange(M), G)

    def __call__(self, row: np.ndarray, uav: int, mask: np.ndarray,
                 msgs: np.ndarray | None = None, avail: np.ndarray | None = None
                 ) -> np.ndarray:  # fmt: skip
        v = self.values
        score, gain, can_execute = self.choices(row, uav, mask, msgs, avail)
        # ``sim.values.value_sends.advantages`` of one row: standby min(-gain, 0), execute
        # min(gain, 0) (0 and -clip where it cannot execute), each send its net value
        c = v.clip
        execute = bool(can_execute) and bool(np.isfinite(gain))
        g = gain if execute else np.float64(0.0)
        out = np.empty(score.shape[0] + 1)
        out[0] = np.minimum(-g, 0.0)
        out[1:] = np.where(np.isfinite(score), score, -c)
        out[uav + 1] = np.minimum(g, 0.0) if execute else -c
        out = encode_value(out, c, v.log).astype(np.float32)
        if v.neutral:
            out[1:][self.neutral_cols[uav]] = 0.0
        return out

    def choices(self, row: np.ndarray, uav: int, mask: np.ndarray, msgs: np.ndarray | None,
                avail: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """``LocalValues.choices`` of one row: (each send's net value [N], -inf where none; the
        DP's gain from executing now; whether execution is legal)."""
        c, cols, K = self.cfg, self.cols, self.K
        x = np.asarray(row, dtype=np.float64)
        own = x[cols["own"]]
        T, N = c.horizon, c.n_uavs
        t = int(np.rint(own[self.own_time] * T))
        steps = max(T - t, 2)
        pred = self.values.forecast.predict(x[None, cols["risk"]])[0]  # [T + 1]
        if steps == T - t <= T:  # every step of the DP in the episode: the forecast's first
            risk = pred[:steps]
        else:  # the last step (or past it): inf where the episode is over
            k = np.arange(steps)
            risk = np.where(k < T - t, pred[np.minimum(k, T)], np.inf)
        # the sender's queue: the K it sees, then equal shares of the rest
        speed = np.rint(own[self.own_speed : self.own_speed + 1] * c.speed_max)
        load = _clean(own[self.own_load : self.own_load + 1] * c.h_cap)
        qlen = int(np.rint(own[self.own_qlen] * c.q_max))
        seen = _clean(own[:K] * c.workload_max)
        seen = np.where(np.arange(K) < qlen, seen, 0.0)
        n_rest = max(qlen - K, 0)
        share = np.maximum(load - seen.sum(), 0.0) / max(n_rest, 1) if n_rest > 0 else 0.0
        width = steps + 1
        q = np.zeros(max(width, K))
        q[:K] = seen
        if n_rest > 0:
            q[K:qlen] = share
        q = np.sort(np.where(q > 0, q, np.inf))
        q = np.where(np.isfinite(q), q, 0.0)[:width]
        head = q[0]
        legal = np.asarray(mask, dtype=bool)
        can_execute = legal[uav + 1]
        send = legal[1:]
        # the receivers: the mates on their reports, other groups' members on their leaders'
        recv, r_speed, r_load, r_len, r_cost = self._receivers(x, uav, send, head > 0, msgs, avail)
        # one DP: the own queue, the queue without its head, each receiver's queue (the
        # queue taken as that many equal tasks, ``LocalValues._net``) without and with the head
        size = max(np.ceil(head), 1.0)
        nb = len(recv)
        each = np.where(r_len > 0, r_load / np.maximum(r_len, 1), 0.0)
        approx = np.where(np.arange(width)[None, :] < r_len[:, None], each[:, None], 0.0)
        plus = add_task(approx, np.full(nb, size), width)
        rest = np.concatenate([q[1:], [0.0]])
        works = np.concatenate([q[None], rest[None], approx, plus])
        loads = np.concatenate([load, load - head, r_load + 0.0, r_load + size])
        speeds = np.concatenate([speed, speed, r_speed, r_speed])
        now, later, execute_gain = shared_risk_values(
            works, loads, speeds, risk, c.eta, c.kappa, c.h_cap
        )
        lose = later[1] - now[0]  # without the head, a step on
        v0 = now[2:]
        score = np.full(N, -np.inf)
        score[recv] = lose + (v0[nb:] - v0[:nb]) - r_cost
        return score, execute_gain[0], can_execute

    def _receivers(self, x: np.ndarray, uav: int, send: np.ndarray, has_head: bool,
                   msgs: np.ndarray | None, avail: np.ndarray | None
                   ) -> tuple[np.ndarray, ...]:  # fmt: skip
        """(UAV, speed, load, queue length, migration cost) of every candidate receiver: the
        mates on their rows (``LocalValues.choices``), then, with ``reports``, other groups'
        members on their leaders' reports (``LocalValues._other_sends``)."""
        c, cols, G = self.cfg, self.cols, self.G
        if not has_head:
            empty = np.zeros(0)
            return np.zeros(0, np.int64), empty, empty, empty, empty
        mates = x[cols["mates"]].reshape(G, -1)
        safe = self.slot_safe[uav]
        ok = (
            (x[cols["mate_mask"]] > 0.5)
            & (mates[:, MateField.ALIVE] > 0.5)
            & (mates[:, MateField.IS_SELF] < 0.5)
            & send[safe]
        )
        fields, ids, cost = mates[:, list(REPORTED)], safe, mates[:, MateField.INTRA_COST]
        if self.values.reports:
            if msgs is None or avail is None:
                raise ValueError("these values read the leaders' reports: pass msgs and avail")
            rep = np.asarray(message_reports(np.asarray(msgs), G), dtype=np.float64)
            other = np.asarray(avail, dtype=bool) & self.other_group[self.group_of[uav]]
            ok_other = self.member_real & other[:, None] & send[self.member_safe]
            groups = x[cols["groups"]].reshape(self.M, -1)
            ok = np.concatenate([ok, ok_other.reshape(-1)])
            fields = np.concatenate([fields, rep.reshape(-1, len(REPORTED))])
            ids = np.concatenate([ids, self.member_safe.reshape(-1)])
            cost = np.concatenate([cost, groups[self.member_group, GroupField.COST]])
        at = np.flatnonzero(ok)
        f, floor = fields[at], self.floor[at]
        speed = np.maximum(np.rint(f[:, 0] * c.speed_max), 1.0)
        load = np.maximum(_clean(f[:, 1] * c.h_cap), floor)
        qlen = np.maximum(np.rint(f[:, 2] * c.q_max), floor)
        return ids[at], speed, load, qlen, cost[at]
