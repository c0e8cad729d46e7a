"""The reward-maximising centralised planner: DP-valued migrations, DP-timed executions.

Full information (every queue, the whole future risk window in ``env.state``); it maximises the
team reward of Eq. 11, the one the learners maximise. Every ``replan_every`` steps, per episode:

1. **Value of a queue.** ``sim.values.queue_dp`` gives the exact best single-UAV reward of any queue
   from any step (executions in head order, at the calmest steps that pay, overload included).
2. **Migrations, greedily by exact marginal value.** A sender hands over its heads one per step
   from now (the head is its smallest task, so its sends come first and it keeps the larger
   tasks); the value of one more send from i to j is ``[V_i(queue minus the head, one step
   later) - V_i(queue)] + [V_j(queue plus the head) - V_j(queue)] - l_ij``. The best positive
   move is applied and the two values updated, until no move gains or the time limit is hit
   (``time_limit_hits`` counts it; the plan found so far is used). A UAV is a sender or a
   receiver in one plan, never both; receivers keep ``q_max`` free.
3. **Executions.** Every step, a UAV with planned sends sends; every other UAV executes exactly
   where the DP over its queue (plus the tasks still on their way to it) executes now.

Its distance to the LP bound (``sim.policies.bound_lp``) is the measure of what this greedy leaves.
"""

from __future__ import annotations

import time

import numpy as np

from sim.env import BatchEnv
from sim.obs import Observation
from sim.values.forecast import ForecastCache
from sim.values.queue_dp import add_task, queue_table, queue_values, uav_risk  # noqa: F401 (re-exported)


def dp_execute(env: BatchEnv, obs: Observation, window: np.ndarray,
               extra_rows: np.ndarray | None = None,
               extra_work: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """[B, N] where executing now is on the best single-UAV schedule (``sim.values.queue_dp``) of
    each
    UAV's queue, plus ``extra_work`` on its way to flat UAV ``extra_rows`` (b * N + i), on the
    risk ``window`` [B, M, L + T] (the true one, or a forecast); legal executions only."""
    st = env.state
    assert st is not None
    B, N = env.B, env.N
    live = st.owner >= 0
    bb = np.broadcast_to(np.arange(B)[:, None], st.owner.shape)[live]
    none_i, none_w = np.zeros(0, dtype=np.int64), np.zeros(0)
    rows = np.r_[bb * N + st.owner[live], none_i if extra_rows is None else extra_rows]
    work = np.r_[st.remaining[live], none_w if extra_work is None else extra_work]
    S = max(env.T - int(st.t.min()), 1)
    q, load = queue_table(rows, work, B * N, S)
    risk = uav_risk(env, window, S)
    c = env.cfg
    res = queue_values(q, load, st.speed.reshape(-1), risk, c.eta, c.kappa, c.h_cap)
    return np.asarray(
        res.execute_now.reshape(B, N) & obs.action_mask[:, np.arange(N), np.arange(N) + 1]
    )


class RewardPlanner:
    """Centralised reward-maximising planner (full information); a ``Policy``.

    ``replan_every``: steps between re-plans of the migrations; ``time_limit_s``: wall time of
    one episode's plan; ``min_gain``: smallest reward gain a migration must bring; ``causal``:
    plan without foresight (``planner_causal``): the risk after the current step is the forecast
    ``sim.values.forecast.RiskForecast`` makes from each region's last L values, re-made every step.
    """

    def __init__(
        self,
        replan_every: int = 2,
        time_limit_s: float = 30.0,
        min_gain: float = 1e-6,
        causal: bool = False,
    ) -> None:
        self.replan_every = replan_every
        self.time_limit_s = time_limit_s
        self.min_gain = min_gain
        self.plans = 0
        self.time_limit_hits = 0
        self.plan_seconds = 0.0
        self.moves = 0
        self._sends: dict[int, list[list[int]]] = {}  # episode row -> per UAV targets, in order
        self._incoming: dict[int, list[list[float]]] = {}  # per UAV workloads on their way
        self.forecast = ForecastCache() if causal else None

    def stats(self) -> dict[str, float]:
        """Counters of the planning so far (for the CLI's JSON)."""
        return {"plans": self.plans, "time_limit_hits": self.time_limit_hits,
                "plan_seconds": self.plan_seconds, "planned_migrations": self.moves}  # fmt: skip

    # ----------------------------------------------------------------------------- helpers
    def _window(self, env: BatchEnv) -> np.ndarray:
        """[B, M, L + T] the risk window the plan is made on: the true one (full information),
        or with its future forecast (``causal``)."""
        assert env.state is not None
        return env.state.risk if self.forecast is None else self.forecast.window(env)

    def _values(self, env: BatchEnv, queues: np.ndarray, load: np.ndarray, speed: np.ndarray,
                risk: np.ndarray) -> np.ndarray:  # fmt: skip
        c = env.cfg
        return queue_values(queues, load, speed, risk, c.eta, c.kappa, c.h_cap).value_from

    # ----------------------------------------------------------------------------- planning
    def _plan(self, env: BatchEnv, b: int, t0: int, window: np.ndarray) -> None:
        """Greedy migrations of episode row ``b`` from step ``t0`` on the risk ``window``
        (``_window``; see the module docstring)."""
        st, c = env.state, env.cfg
        assert st is not None
        start = time.monotonic_ns()
        N, S = env.N, env.T - t0
        live = st.owner[b] >= 0
        own, wk = st.owner[b][live], st.remaining[b][live]
        q, load = queue_table(own, wk, N, S + 1)
        qlen = np.bincount(own, minlength=N)
        speed = st.speed[b]
        risk = window[b][:, env.L - 1 + np.arange(t0, env.T)][env.group_of]  # [N, T - t0]
        h_max = int(wk.max()) if wk.size else 0
        sends: list[list[int]] = [[] for _ in range(N)]
        incoming: list[list[float]] = [[] for _ in range(N)]
        self._sends[b], self._incoming[b] = sends, incoming
        self.plans += 1
        if h_max == 0 or S < 2:
            return
        base = self._values(env, q, load, speed, risk)[:, 0]  # [N] value of each queue now
        n_sent = np.zeros(N, dtype=np.int64)

        def after_send(i: np.ndarray) -> np.ndarray:
            """Value of sender(s) i after one more send: its queue minus the head, a step on."""
            k = n_sent[i] + 1  # heads gone after this send
            src = np.arange(S + 1)[None, :] + k[:, None]
            rest = np.where(src <= S, np.take_along_axis(q[i], np.minimum(src, S), 1), 0.0)
            gone = np.cumsum(q[i], 1)[np.arange(len(i)), np.minimum(k, S + 1) - 1]
            v = self._values(env, rest, load[i] - gone, speed[i], risk[i])
            return np.asarray(v[np.arange(len(i)), np.minimum(k, S)])

        def receive_gain(j: np.ndarray) -> np.ndarray:
            """[len(j), h_max] value gained by receiver(s) j from one more task of each size."""
            sizes = np.arange(1, h_max + 1, dtype=float)
            rows = np.repeat(j, h_max)
            extra = np.tile(sizes, len(j))
            merged = add_task(q[rows], extra, S + 1)
            v = self._values(env, merged, load[rows] + extra, speed[rows], risk[rows])[:, 0]
            return np.asarray(v.reshape(len(j), h_max) - base[j][:, None])

        everyone = np.arange(N)
        send_val = np.where(qlen > 0, after_send(everyone), -np.inf)
        gain_in = receive_gain(everyone)  # [N, h_max]
        cost = st.cost[b]
        room = qlen < c.q_max - 1
        mate = ~np.eye(N, dtype=bool) & st.alive[b][None, :]
        role = np.zeros(N, dtype=np.int8)  # 0 free, 1 sender, 2 receiver
        while True:
            if (time.monotonic_ns() - start) / 1e9 > self.time_limit_s:
                self.time_limit_hits += 1
                break
            k = np.minimum(n_sent, S)
            head = q[everyone, k]
            can_send = (role != 2) & (head > 0) & (n_sent < S - 1) & st.alive[b]
            if not can_send.any():
                break
            d_send = np.where(can_send, send_val - base, -np.inf)  # [N]
            size = np.clip(head.astype(np.int64), 1, h_max) - 1
            can_recv = (role != 1) & room & st.alive[b]
            gain = d_send[:, None] + gain_in[:, size].T - cost  # [N(i), N(j)]
            gain = np.where(mate & can_recv[None, :] & can_send[:, None], gain, -np.inf)
            flat = int(np.argmax(gain))
            i, j = divmod(flat, N)
            if not gain[i, j] > self.min_gain:
                break
            h = float(head[i])
            sends[i].append(j)
            incoming[j].append(h)
            role[i], role[j] = 1, 2
            n_sent[i] += 1
            base[i] = send_val[i]
            send_val[i] = after_send(np.array([i]))[0] if n_sent[i] < S else -np.inf
            # the receiver's queue now holds the task
            row = np.sort(np.r_[q[j][q[j] > 0], h])[: S + 1]
            q[j] = 0.0
            q[j, : len(row)] = row
            load[j] += h
            qlen[j] += 1
            room[j] = qlen[j] < c.q_max - 1
            base[j] += gain_in[j, int(h) - 1]
            gain_in[j] = receive_gain(np.array([j]))[0]
            self.moves += 1
        self.plan_seconds += (time.monotonic_ns() - start) / 1e9

    # ----------------------------------------------------------------------------- acting
    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        st, dv = env.state, env.derived
        assert st is not None and dv is not None
        B, N = env.B, env.N
        window = self._window(env)
        for b in range(B):
            t0 = int(st.t[b])
            if not st.done[b] and (t0 % self.replan_every == 0 or b not in self._sends):
                self._plan(env, b, t0, window)
        # tasks on their way (planned, not yet sent) count in their receivers' queues
        way = [(b * N + j, h) for b, inc in self._incoming.items() if b < B
               for j, works in enumerate(inc) for h in works]  # fmt: skip
        vr = np.asarray([r for r, _ in way], dtype=np.int64)
        vw = np.asarray([h for _, h in way], dtype=float)
        execute = dp_execute(env, obs, window, vr, vw)
        actions = np.where(execute, np.arange(N) + 1, 0)
        for b in range(B):
            sends, incoming = self._sends.get(b), self._incoming.get(b)
            if sends is None or incoming is None or st.done[b]:
                continue
            for i in range(N):
                if sends[i] and dv.qlen[b, i] > 0:
                    j = sends[i].pop(0)
                    h = float(dv.head_work[b, i])
                    if h in incoming[j]:
                        incoming[j].remove(h)
                    actions[b, i] = j + 1
        return actions.astype(np.int64)
