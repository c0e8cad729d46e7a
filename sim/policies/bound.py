"""The fluid upper bound of ``../shared/spec/MODEL.md``: free migration, divisible work, no
overload, full knowledge.

Reward: every (UAV i, step t) is a capacity slot of ``s_i`` work units worth ``eta - v_t`` each
(its region's risk). Any policy's reward is at most ``sum (eta - v) * w`` over the work it did,
because execution costs ``s_i * v * (1 + kappa * ov) >= w * v`` and migrations cost >= 0; the
fractional knapsack of the best positive slots until the total workload is used maximises that
sum, so it bounds every policy. Completion: a task needs its whole workload executed, so at most
the k smallest tasks whose sum fits the total capacity ``T * sum_i s_i`` can be completed.

``tight_upper_bound`` is the tightest bound computed here: the LP of ``sim.policies.bound_lp``
(which also
pays migrations, the overload factor and the work each UAV holds), the fluid bound where the LP
did not finish within its time limit.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from configs.env import EnvConfig, RiskConfig
from sim.env import BatchEnv


def _slots(env: BatchEnv) -> tuple[np.ndarray, np.ndarray]:
    """[B, N * T] slot values (eta - v) and capacities s_i, for the episode's T steps."""
    st = env.state
    assert st is not None
    risk = st.risk[:, :, env.L - 1 : env.L - 1 + env.T][:, env.group_of, :]  # [B, N, T]
    value = (env.cfg.eta - risk).reshape(env.B, -1)
    cap = np.broadcast_to(st.speed[:, :, None], risk.shape).reshape(env.B, -1)
    return value, cap


def upper_bound(env: BatchEnv) -> np.ndarray:
    """[B] the largest team reward any policy could get in the episodes as just reset."""
    st = env.state
    assert st is not None
    value, cap = _slots(env)
    order = np.argsort(-value, axis=1, kind="stable")
    value = np.take_along_axis(value, order, 1)
    cap = np.take_along_axis(cap, order, 1)
    cap = np.where(value > 0, cap, 0.0)  # a slot worth <= 0 is better left idle
    total = st.remaining.sum(axis=1, keepdims=True)
    before = np.cumsum(cap, axis=1) - cap
    used = np.clip(total - before, 0.0, cap)
    return np.asarray((used * value).sum(axis=1))


def completion_bound(env: BatchEnv) -> np.ndarray:
    """[B] the largest completion rate: the smallest tasks that fit in the total capacity."""
    st = env.state
    assert st is not None
    capacity = env.T * st.speed.sum(axis=1, keepdims=True)
    fits = np.cumsum(np.sort(st.remaining, axis=1), axis=1) <= capacity
    return np.asarray(fits.sum(axis=1) / env.W)


def tight_upper_bound(env: BatchEnv, time_limit_s: float = 60.0) -> tuple[np.ndarray, np.ndarray]:
    """[B] the tightest reward bound (LP, else fluid) and [B] whether the LP gave it."""
    from sim.policies.bound_lp import lp_bound

    fluid = upper_bound(env)
    lp = lp_bound(env, time_limit_s)
    solved = np.isfinite(lp)
    return np.where(solved, np.minimum(lp, fluid), fluid), solved


def bound_episodes(
    env_cfg: EnvConfig,
    risk_cfg: RiskConfig,
    episodes: int,
    seed: int,
    batch: int = 64,
    tight: bool = True,
) -> pd.DataFrame:
    """Per episode (seeds ``seed ..``): the bounds and ``seed``.

    ``reward`` is the tightest bound (``tight_upper_bound``; the fluid one if not ``tight``),
    ``reward_fluid`` the fluid bound, ``lp_solved`` whether the LP gave ``reward``, and
    ``completion_rate`` the completion bound.
    """
    rows = []
    for start in range(seed, seed + episodes, batch):
        seeds = np.arange(start, min(start + batch, seed + episodes))
        env = BatchEnv(env_cfg, risk_cfg, batch=len(seeds))
        env.reset(seeds)
        fluid, completion = upper_bound(env), completion_bound(env)
        reward, solved = tight_upper_bound(env) if tight else (fluid, np.zeros(len(seeds), bool))
        rows.append(pd.DataFrame({"reward": reward, "reward_fluid": fluid, "lp_solved": solved,
                                  "completion_rate": completion, "seed": seeds}))  # fmt: skip
    return pd.concat(rows, ignore_index=True)
