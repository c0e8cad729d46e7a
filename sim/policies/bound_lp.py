"""The LP upper bound of ``../shared/spec/MODEL.md``: divisible work and known risk, paying what can
be bounded below.

One linear programme per episode (``scipy.optimize.linprog``, HiGHS) over every (UAV i, step t):

- ``e_it`` work executed, ``fa_it`` / ``fe_it`` work sent within / out of i's group, ``da_it`` /
  ``de_it`` work received from the group pool / the inter-group pool (it arrives at the end of
  step t), ``L_it`` work held at the start of step t (``L_i0 = H_i0``).
- One action per step: ``e_it / s_i + (fa_it + fe_it) / h_max <= 1``. A real execution has
  ``x = 1`` and does ``w <= s_i``; a migration sends one head, ``<= h_max`` (the largest task).
- Work held: ``e_it + fa_it + fe_it <= L_it`` and ``L_i,t+1 = L_it - e - fa - fe + da + de``.
- Unloading rate: in t steps UAV i touches at most t of its own tasks, and the tasks it touches
  are a prefix of its tasks sorted by workload (the head is the smallest remaining one), so
  ``L_it >= H_i0 - S_i(t)`` with ``S_i(t)`` the sum of its t smallest initial workloads.
- Costs: execution pays ``s_i v_t (1 + kappa ov)`` per step, so per unit of work at least
  ``v_t (1 + kappa ov_it)`` with ``ov_it`` the overload of that lower bound on ``L_it``. A
  migration pays ``l_ij`` for at most ``h_max`` units: per unit at least the cheapest intra-group
  (or inter-group) cost from i divided by ``h_max``. Receivers are pooled (per group, and one
  inter-group pool whose deliveries into group g come from other groups) so the LP stays small.

Every real policy maps to a feasible point of this LP with at least its reward (its executions
and migrations, at their real costs, which are at least the LP's), so the LP optimum bounds it.
The fluid bound (``sim.policies.bound.upper_bound``) drops every constraint but the capacity slots.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from sim.env import BatchEnv
from sim.equations import execution_cost, overload, queue_loads
from sim.errors import SimError

_PARTS = 6  # e, fa, fe, da, de, L (L also has a column for t = T)


def _episode_lp(
    env: BatchEnv, b: int
) -> tuple[np.ndarray, sp.csr_matrix, np.ndarray, sp.csr_matrix, np.ndarray, np.ndarray]:
    """(c, A_ub, b_ub, A_eq, b_eq, bounds) of episode ``b``: minimise ``c @ z``."""
    st, c = env.state, env.cfg
    assert st is not None
    N, T, M, g = env.N, env.T, env.M, env.group_of
    speed = st.speed[b]
    own = st.owner[b]
    work = st.remaining[b]
    live = own >= 0
    load0 = queue_loads(own[live], work[live], N)  # H_i0 (Eq. 2)
    h_max = float(work.max()) if live.any() else 1.0
    # S_i(t): sum of the t smallest initial workloads of i, for t = 0..T
    order = np.lexsort((work, np.where(live, own, N)))
    ow, wk = own[order], work[order]
    keep = ow >= 0
    ow, wk = ow[keep], wk[keep]
    rank = np.arange(len(ow)) - np.searchsorted(ow, ow, side="left")
    prefix = np.zeros((N, T + 1))
    inside = rank < T
    np.add.at(prefix, (ow[inside], rank[inside] + 1), wk[inside])
    prefix = np.cumsum(prefix, axis=1)
    low = np.maximum(load0[:, None] - prefix, 0.0)  # [N, T + 1] lower bound on L_it
    over = overload(low[:, :T], c.h_cap)
    risk = st.risk[b][:, env.L - 1 : env.L - 1 + T][g]  # [N, T]
    cost = st.cost[b]
    same = g[:, None] == g[None, :]
    np.fill_diagonal(same, False)
    other = g[:, None] != g[None, :]
    intra = np.where(same, cost, np.inf).min(axis=1)  # [N] cheapest intra-group migration
    inter = np.where(other, cost, np.inf).min(axis=1)

    nt = N * T
    idx = np.arange(nt).reshape(N, T)
    e, fa, fe, da, de = (idx + k * nt for k in range(5))
    lcol = 5 * nt + np.arange(N * (T + 1)).reshape(N, T + 1)
    n_var = 5 * nt + N * (T + 1)
    obj = np.zeros(n_var)
    # eta less the Eq. 4 cost per unit of work (speed 1), at the overload of L_it's lower bound
    obj[e.ravel()] = -(c.eta - execution_cost(1.0, risk, over, c.kappa)).ravel()
    obj[fa.ravel()] = np.repeat(np.where(np.isfinite(intra), intra, 0.0) / h_max, T)
    obj[fe.ravel()] = np.repeat(np.where(np.isfinite(inter), inter, 0.0) / h_max, T)

    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []

    def add(r: np.ndarray, col: np.ndarray, v: np.ndarray | float) -> None:
        r, col = np.broadcast_arrays(r, col)
        rows.append(r.ravel())
        cols.append(col.ravel())
        vals.append(np.broadcast_to(v, r.shape).ravel().astype(float))

    # inequalities: one action per step (nt rows), work held (nt rows), inter pool per group
    r1 = idx
    add(r1, e, 1.0 / speed[:, None])
    add(r1, fa, 1.0 / h_max)
    add(r1, fe, 1.0 / h_max)
    r2 = idx + nt
    for part in (e, fa, fe):
        add(r2, part, 1.0)
    add(r2, lcol[:, :T], -1.0)
    r3 = 2 * nt + g[:, None] * T + np.arange(T)[None, :]  # [N, T] row of (group of i, t)
    add(r3, de, 1.0)
    for m in range(M):
        # deliveries into group m come from senders outside it
        add(2 * nt + m * T + np.arange(T)[None, :], fe[g != m], -1.0)
    n_ub = 2 * nt + M * T
    a_ub = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_ub, n_var)
    )
    b_ub = np.r_[np.ones(nt), np.zeros(nt + M * T)]

    rows, cols, vals = [], [], []
    # equalities: load dynamics (nt rows), intra pool per (group, t), inter pool per t
    add(idx, lcol[:, 1:], 1.0)
    add(idx, lcol[:, :T], -1.0)
    for part in (e, fa, fe):
        add(idx, part, 1.0)
    add(idx, da, -1.0)
    add(idx, de, -1.0)
    add(r3 - 2 * nt + nt, fa, 1.0)
    add(r3 - 2 * nt + nt, da, -1.0)
    r_inter = nt + M * T + np.broadcast_to(np.arange(T), (N, T))
    add(r_inter, fe, 1.0)
    add(r_inter, de, -1.0)
    n_eq = nt + M * T + T
    a_eq = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_eq, n_var)
    )
    b_eq = np.zeros(n_eq)

    lower = np.zeros(n_var)
    upper = np.full(n_var, np.inf)
    lower[lcol.ravel()] = low.ravel()
    lower[lcol[:, 0]] = upper[lcol[:, 0]] = load0
    for part, ok in ((fa, np.isfinite(intra)), (fe, np.isfinite(inter))):
        upper[part[~ok].ravel()] = 0.0  # no mate (or no other group) to send to
    upper[e.ravel()] = np.where(obj[e.ravel()] < 0, np.inf, 0.0)  # never execute at a loss
    return obj, a_ub, b_ub, a_eq, b_eq, np.stack([lower, upper], axis=1)


def lp_bound(env: BatchEnv, time_limit_s: float = 60.0) -> np.ndarray:
    """[B] the LP upper bound on the team reward of each episode as just reset.

    NaN for an episode whose LP did not reach optimality within ``time_limit_s`` (an unfinished
    LP bounds nothing); ``sim.policies.bound.tight_upper_bound`` then falls back to the fluid bound.
    """
    if env.state is None:
        raise SimError("lp_bound() before reset(): call env.reset(seed) first")
    out = np.zeros(env.B)
    for b in range(env.B):
        obj, a_ub, b_ub, a_eq, b_eq, bounds = _episode_lp(env, b)
        res = linprog(obj, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds,
                      method="highs-ipm", options={"time_limit": time_limit_s})  # fmt: skip
        if res.status == 1:  # iteration or time limit
            out[b] = np.nan
            continue
        if res.status != 0:
            raise SimError(f"LP bound of episode seed {int(env.state.seed[b])}: {res.message}")
        out[b] = -float(res.fun)
    return out
