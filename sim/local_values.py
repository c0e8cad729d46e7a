"""``dp_local``: the ``dp_sends`` values computed from an agent's own observation row alone.

``sim.value_sends.ValueSends`` (``dp_sends_all``, what ``train.value_features`` reads by default)
values every action from the sender's exact queue and every member's report, including the
members of other groups, which the paper's observation does not carry (a leader sends a learnt,
compressed message). ``LocalValues`` computes the same advantages from the flat observation row
``sim.obs`` gives an agent, and nothing else, so a UAV process can compute them from the row it
assembles from its mates' reports (``agents.actor_adapter``):

- the sender's own queue: the K smallest remaining workloads the row shows, exactly; the rest of
  its queue (queue length - K tasks) as equal shares of the load the K do not account for;
- its region's risk: the cautious causal forecast (``sim.forecast.RiskForecast``, shift ``SHIFT``)
  from the row's last L values;
- receivers: its group mates only, valued on their reported speed, load and queue length (the
  queue taken as that many equal tasks, as ``ValueSends`` does), at the row's intra-group cost;
- another group's member has no value: ``-clip``, as every action without one, or with
  ``neutral`` (``train.value_source = "local_neutral"``) 0, so that the actor scores it from the
  leaders' messages alone.

Where every queue is at most K tasks long, the execute and standby values and the sends to the
mates equal ``ValueSends``' (``tests/test_sim_local_values.py``). As a policy (``dp_local``) it
sends to the best mate where that beats ``MARGIN``, else executes where its DP executes now.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from configs.env import EnvConfig, RiskConfig
from sim.forecast import RiskForecast, fit_series
from sim.obs import MateField, Observation, ObsLayout, OwnField, static_parts
from sim.planner_reward import add_task
from sim.queue_dp import queue_values
from sim.value_sends import FEATURE_CLIP, MARGIN, SHIFT, advantages, rule_actions

if TYPE_CHECKING:
    from sim.env import BatchEnv

DECIMALS = 4
"""Workloads and loads read from the float32 row are rounded to this many decimals, below any
real difference and above the row's noise: a head of 6 read as 6.0000001 would cost a UAV of
speed 3 a third execution in the DP (``np.ceil(h / s)``)."""


def _clean(x: np.ndarray) -> np.ndarray:
    return np.round(x, DECIMALS)


class LocalValues:
    """The actions' values from flat observation rows (module docstring); a ``Policy`` too."""

    def __init__(
        self,
        env: EnvConfig,
        risk: RiskConfig,
        margin: float = MARGIN,
        shift: float = SHIFT,
        clip: float = FEATURE_CLIP,
        log: bool = False,
        series: np.ndarray | None = None,
        neutral: bool = False,
    ) -> None:
        self.cfg, self.margin, self.clip, self.log = env, margin, clip, log
        self.neutral = neutral  # another group's member: 0 in ``rows``, not -clip
        self.layout = ObsLayout.from_config(env)
        sizes = np.asarray(env.sizes)
        self.group_of = np.repeat(np.arange(len(sizes)), sizes)
        self.mate_ids = static_parts(sizes, self.group_of)[0]
        self.forecast = RiskForecast(
            fit_series(risk, series), risk.stride, env.risk_history, env.horizon, shift
        )

    # ------------------------------------------------------------------ the values
    def choices(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """From rows ``flat`` [R, D], their agents ``ids`` [R] and action masks [R, N + 1]: (net
        value of each send [R, N], -inf where not a candidate; the DP's gain from executing now
        over waiting [R]; whether execution is legal [R])."""
        c, lay = self.cfg, self.layout
        parts = lay.split(np.asarray(flat, dtype=np.float64))
        own, mates, valid = parts["own"], parts["mates"], parts["mate_mask"]
        R, K, G, N = own.shape[0], lay.queue_obs, lay.max_group, c.n_uavs
        ids = np.asarray(ids, dtype=np.int64)
        T = c.horizon
        t = np.rint(own[:, lay.own_col(OwnField.TIME)] * T).astype(np.int64)
        steps = max(T - int(t.min()), 2)
        pred = self.forecast.predict(parts["risk"])  # [R, T + 1], k = 0 is v_t
        k = np.arange(steps)
        risk = np.where(k[None, :] < (T - t)[:, None], pred[:, np.minimum(k, T)], np.inf)
        # the sender's queue: the K it sees, then equal shares of the rest
        speed = np.rint(own[:, lay.own_col(OwnField.SPEED)] * c.speed_max)
        load = _clean(own[:, lay.own_col(OwnField.LOAD)] * c.h_cap)
        qlen = np.rint(own[:, lay.own_col(OwnField.QUEUE_LENGTH)] * c.q_max).astype(np.int64)
        seen = _clean(own[:, :K] * c.workload_max)
        seen = np.where(np.arange(K)[None, :] < qlen[:, None], seen, 0.0)
        n_rest = np.maximum(qlen - K, 0)
        share = np.where(
            n_rest > 0, np.maximum(load - seen.sum(1), 0.0) / np.maximum(n_rest, 1), 0.0
        )
        width = steps + 1
        q = np.zeros((R, max(width, K)))
        q[:, :K] = seen
        pos = np.arange(q.shape[1])[None, :]
        q = np.where((pos >= K) & (pos < qlen[:, None]), share[:, None], q)
        q = np.sort(np.where(q > 0, q, np.inf), axis=1)
        q = np.where(np.isfinite(q), q, 0.0)[:, :width]
        head = q[:, 0]
        rest = np.concatenate([q[:, 1:], np.zeros((R, 1))], axis=1)
        # each mate's queue on its report, with and without the sender's head
        m_speed = np.rint(mates[..., MateField.SPEED] * c.speed_max).reshape(-1)
        m_speed = np.maximum(m_speed, 1.0)  # padding rows: any speed, masked below
        m_load = _clean(mates[..., MateField.LOAD] * c.h_cap).reshape(-1)
        m_len = np.rint(mates[..., MateField.QUEUE_LENGTH] * c.q_max).reshape(-1)
        each = np.where(m_len > 0, m_load / np.maximum(m_len, 1), 0.0)
        approx = np.where(np.arange(width)[None, :] < m_len[:, None], each[:, None], 0.0)
        size = np.repeat(np.maximum(np.ceil(head), 1.0), G)
        # one DP over every queue: the sender's, its rest, each mate's, each mate's with the head
        m_risk = np.repeat(risk, G, axis=0)
        v = queue_values(
            np.concatenate([q, rest, approx, add_task(approx, size, width)]),
            np.concatenate([load, load - head, m_load, m_load + size]),
            np.concatenate([speed, speed, m_speed, m_speed]),
            np.concatenate([risk, risk, m_risk, m_risk]),
            c.eta, c.kappa, c.h_cap,
        )  # fmt: skip
        keep, without = v.value_from[:R, 0], v.value_from[R : 2 * R, 1]
        lose = without - keep
        execute_gain = v.execute_gain[:R]
        base, got = v.value_from[2 * R : 2 * R + R * G, 0], v.value_from[2 * R + R * G :, 0]
        gain = (got - base).reshape(R, G)
        slot_ids = self.mate_ids[ids]  # [R, G]
        safe = np.maximum(slot_ids, 0)
        legal = np.take_along_axis(np.asarray(mask)[:, 1:], safe, axis=1)
        ok = (
            valid
            & (mates[..., MateField.ALIVE] > 0.5)
            & (mates[..., MateField.IS_SELF] < 0.5)
            & legal
            & (head > 0)[:, None]
        )
        net = np.where(ok, lose[:, None] + gain - mates[..., MateField.INTRA_COST], -np.inf)
        score = np.full((R, N), -np.inf)
        rows = np.broadcast_to(np.arange(R)[:, None], (R, G))
        score[rows[ok], safe[ok]] = net[ok]
        can_execute = np.asarray(mask)[np.arange(R), ids + 1]
        return score, execute_gain, can_execute

    def rows(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray, raw: bool = False
             ) -> np.ndarray:  # fmt: skip
        """``[..., N + 1]`` the advantages of ``ValueSends.features`` (``advantages``) from rows
        ``flat`` [..., D], agents ``ids`` [...] and masks [..., N + 1]."""
        i = np.reshape(ids, -1)
        out = advantages(*self._flat_choices(flat, ids, mask), i, self.clip, self.log, raw)
        if self.neutral:  # another group's member: 0, its logit the learnt one alone
            out[:, 1:][self.group_of[i][:, None] != self.group_of[None, :]] = 0.0
        return out.reshape(*np.shape(ids), -1)

    def _flat_choices(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        N = self.cfg.n_uavs
        return self.choices(np.reshape(flat, (-1, self.layout.flat_dim)), np.reshape(ids, -1),
                            np.reshape(mask, (-1, N + 1)))  # fmt: skip

    def features(self, env: object, obs: Observation, raw: bool = False) -> np.ndarray:
        """``[B, N, N + 1]`` every agent's values from its own row (``ValueSends.features``'
        interface; ``env`` is not read)."""
        B, N = obs.action_mask.shape[:2]
        ids = np.broadcast_to(np.arange(N), (B, N))
        return self.rows(obs.flat, ids, obs.action_mask, raw)

    # ------------------------------------------------------------------ the rule
    def act(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The rule's actions [...] from rows [..., D] (``rule_actions``): the best send beating
        the margin, else execute where the DP executes now, else stand by."""
        acts = rule_actions(*self._flat_choices(flat, ids, mask), np.reshape(ids, -1), self.margin)
        return acts.reshape(np.shape(ids))

    def __call__(self, env: object, obs: Observation) -> np.ndarray:
        B, N = obs.action_mask.shape[:2]
        return self.act(obs.flat, np.broadcast_to(np.arange(N), (B, N)), obs.action_mask)


class LocalRule:
    """``dp_local`` as a ``Policy``, and its ``features`` as ``ValueSends.features``: a
    ``LocalValues`` (``clip``, ``log`` its encoding) built for the first env it sees, again for
    an env on another risk series."""

    def __init__(self, clip: float = FEATURE_CLIP, log: bool = False, neutral: bool = False
                 ) -> None:  # fmt: skip
        self.clip, self.log, self.neutral = clip, log, neutral
        self._values: LocalValues | None = None
        self._series: np.ndarray | None = None  # held, so ``is`` cannot match a new array

    def values(self, env: BatchEnv) -> LocalValues:
        if self._values is None or self._series is not env.series:
            self._values = LocalValues(
                env.cfg, env.risk_cfg, clip=self.clip, log=self.log, series=env.series,
                neutral=self.neutral,
            )  # fmt: skip
            self._series = env.series
        return self._values

    def features(self, env: BatchEnv, obs: Observation, raw: bool = False) -> np.ndarray:
        return self.values(env).features(env, obs, raw)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        return self.values(env)(env, obs)
