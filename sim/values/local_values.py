"""``dp_local``: the ``dp_sends`` values computed from an agent's own observation row alone.

``sim.values.value_sends.ValueSends`` (``dp_sends_all``, what ``train.value_features`` reads by
default)
values every action from the sender's exact queue and every member's report, including the
members of other groups, which the paper's observation does not carry (a leader sends a learnt,
compressed message). ``LocalValues`` computes the same advantages from the flat observation row
``sim.obs`` gives an agent, and nothing else, so a UAV process can compute them from the row it
assembles from its mates' reports (``agents.actor_adapter``):

- the sender's own queue: the K smallest remaining workloads the row shows, exactly; the rest of
  its queue (queue length - K tasks) as equal shares of the load the K do not account for;
- its region's risk: the cautious causal forecast (``sim.values.forecast.RiskForecast``, shift
  ``SHIFT``)
  from the row's last L values;
- receivers: its group mates only, valued on their reported speed, load and queue length (the
  queue taken as that many equal tasks, as ``ValueSends`` does), at the row's intra-group cost;
- another group's member has no value: ``-clip``, as every action without one, or with
  ``neutral`` (``train.value_source = "local_neutral"``) 0, so that the actor scores it from the
  leaders' messages alone;
- with ``reports`` (``train.value_source = "reports"``, the rule ``dp_reports``) another group's
  member is valued too, as a mate is, on the report its leader's message closes with
  (``train.report_message``: speed, load, queue length, as the agent received them: quantised,
  or held from an earlier step), at the row's inter-group cost to that group, on the sender's
  own region's forecast (exact where every group sees one risk series, ``risk.group_lag = 0``,
  the paper's setting). A group whose message never arrived has no value. As a rule, without
  messages, the reports are read exactly from the leaders' rows (``exact_reports``).

Where every queue is at most K tasks long, the execute and standby values and the sends to the
mates equal ``ValueSends``' (``tests/test_sim_local_values.py``). As a policy (``dp_local``) it
sends to the best mate where that beats ``MARGIN``, else executes where its DP executes now.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from configs.env import EnvConfig, RiskConfig
from sim.obs import (
    GroupField,
    MateField,
    Observation,
    ObsLayout,
    OwnField,
    member_table,
    static_parts,
)
from sim.values.forecast import RiskForecast, fit_series
from sim.values.queue_dp import add_task, queue_values
from sim.values.value_sends import FEATURE_CLIP, MARGIN, SHIFT, advantages, rule_actions

if TYPE_CHECKING:
    from sim.env import BatchEnv

Maybe = np.ndarray | None

DECIMALS = 4
"""Workloads and loads read from the float32 row are rounded to this many decimals, below any
real difference and above the row's noise: a head of 6 read as 6.0000001 would cost a UAV of
speed 3 a third execution in the DP (``np.ceil(h / s)``)."""


REPORTED = (MateField.SPEED, MateField.LOAD, MateField.QUEUE_LENGTH)
"""The mate-row columns a leader's message closes with, per member (``learner.networks``'
``REPORT_FIELDS``), in this order."""


def _clean(x: np.ndarray) -> np.ndarray:
    return np.round(x, DECIMALS)


def _key(cols: list[np.ndarray]) -> np.ndarray:
    """One int64 per row of the non-negative integer columns ``cols``, equal where they all
    are (mixed radix; ``np.unique`` on it is much faster than on rows). Where the radices
    would overflow int64, the rows' ranks among the distinct rows instead."""
    xs = [np.asarray(col).astype(np.int64) for col in cols]
    radix = [int(x.max(initial=0)) + 1 for x in xs]
    if np.prod([float(r) for r in radix]) >= 2.0**62:
        return np.unique(np.stack(xs, 1), axis=0, return_inverse=True)[1].reshape(-1)
    key = np.zeros(len(xs[0]), np.int64)
    for x, r in zip(xs, radix, strict=True):
        key = key * r + x
    return key


class _Sender(NamedTuple):
    """What the sends of a batch of rows share: each row's risk [R, S] and its distinct-row
    id [R], its head's size (at least 1) [R], its loss from sending the head [R], the DP's
    width, and whether it has a head to send [R]."""

    risk: np.ndarray
    risk_id: np.ndarray
    size: np.ndarray
    lose: np.ndarray
    width: int
    has_head: np.ndarray


def exact_reports(flat: np.ndarray, leader: np.ndarray, layout: ObsLayout
                  ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(reports ``[B, M, G, 3]``, whether each group has a leader ``[B, M]``) from the flat rows
    ``[B, N, D]`` and the leaders ``[B, M]`` (-1: none): each leader's mate rows' reported
    columns, as a message with ``train.report_message`` closes with them unquantised."""
    rows = np.arange(flat.shape[0])[:, None]
    mates = layout.split(flat[rows, np.maximum(leader, 0)])["mates"]  # [B, M, G, F]
    return mates[..., list(REPORTED)], leader >= 0


def message_reports(msgs: np.ndarray, max_group: int) -> np.ndarray:
    """``[..., M, G, 3]`` the members' reports closing each received message ``[..., M, d]``."""
    k = len(REPORTED)
    return np.asarray(msgs)[..., msgs.shape[-1] - max_group * k :].reshape(
        *msgs.shape[:-1], max_group, k
    )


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
        reports: bool = False,
        forecast: RiskForecast | None = None,
    ) -> None:
        self.cfg, self.margin, self.clip, self.log = env, margin, clip, log
        self.neutral = neutral  # another group's member: 0 in ``rows``, not -clip
        self.reports = reports  # another group's member valued on its leader's report
        self.layout = ObsLayout.from_config(env)
        sizes = np.asarray(env.sizes)
        self.group_of = np.repeat(np.arange(len(sizes)), sizes)
        self.mate_ids = static_parts(sizes, self.group_of)[0]
        self.members = member_table(sizes)  # [M, G]
        if forecast is None:  # a fit made before (sim.values.forecast_store), or fitted here
            forecast = RiskForecast(
                fit_series(risk, series), risk.stride, env.risk_history, env.horizon, shift
            )
        self.forecast = forecast

    # ------------------------------------------------------------------ the values
    def choices(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray,
                reports: np.ndarray | None = None, avail: np.ndarray | None = None,
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        """From rows ``flat`` [R, D], their agents ``ids`` [R] and action masks [R, N + 1]: (net
        value of each send [R, N], -inf where not a candidate; the DP's gain from executing now
        over waiting [R]; whether execution is legal [R]). With ``reports`` [R, M, G, 3] (the
        reports each row's agent received, ``message_reports``) and ``avail`` [R, M] (whether a
        message from each group has arrived) other groups' members are candidates too."""
        c, lay = self.cfg, self.layout
        parts = lay.split(np.asarray(flat, dtype=np.float64))
        own, mates, valid = parts["own"], parts["mates"], parts["mate_mask"]
        R, K, N = own.shape[0], lay.queue_obs, c.n_uavs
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
        v = queue_values(
            np.concatenate([q, rest]), np.concatenate([load, load - head]),
            np.concatenate([speed, speed]), np.concatenate([risk, risk]),
            c.eta, c.kappa, c.h_cap,
        )  # fmt: skip
        lose = v.value_from[R:, 1] - v.value_from[:R, 0]  # without the head, a step on
        execute_gain = v.execute_gain[:R]
        sender = _Sender(risk, np.unique(risk, axis=0, return_inverse=True)[1].reshape(-1),
                         np.maximum(np.ceil(head), 1.0), lose, width, head > 0)  # fmt: skip
        # each mate on its report (the receiver's gain from the head, less the intra cost)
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
        r, g = np.nonzero(ok)
        m = mates[r, g]
        score = np.full((R, N), -np.inf)
        score[r, safe[r, g]] = self._net(
            sender, r, np.maximum(np.rint(m[:, MateField.SPEED] * c.speed_max), 1.0),
            _clean(m[:, MateField.LOAD] * c.h_cap), np.rint(m[:, MateField.QUEUE_LENGTH] * c.q_max),
            m[:, MateField.INTRA_COST],
        )  # fmt: skip
        if reports is not None:
            assert avail is not None
            self._other_sends(score, parts, ids, mask, reports, avail, sender)
        can_execute = np.asarray(mask)[np.arange(R), ids + 1]
        return score, execute_gain, can_execute

    def _net(self, sender: _Sender, r: np.ndarray, speed: np.ndarray, load: np.ndarray,
             qlen: np.ndarray, cost: np.ndarray) -> np.ndarray:  # fmt: skip
        """Net value of sending row ``r``'s head to receivers of reported ``speed``, ``load`` and
        ``qlen`` (the queue taken as that many equal tasks) at migration ``cost``: the
        receiver's gain less the sender's loss and the cost. Equal receivers (the same risk,
        report and head size) share one DP: a batch of episodes has few distinct ones."""
        c = self.cfg
        if r.size == 0:
            return np.zeros(0)
        cols = [sender.risk_id[r], speed, np.rint(load * 10**DECIMALS), qlen]
        base_key = _key(cols)
        b_uniq, b_at, b_inv = np.unique(base_key, return_index=True, return_inverse=True)
        g_uniq, g_at, g_inv = np.unique(
            _key([base_key, sender.size[r]]), return_index=True, return_inverse=True
        )
        at = np.concatenate([b_at, g_at])  # an entry of each distinct receiver
        u_speed, u_load, u_len = speed[at], load[at], qlen[at]
        u_size = np.where(np.arange(len(at)) < len(b_uniq), 0.0, sender.size[r][at])
        first = r[at]
        w = sender.width
        each = np.where(u_len > 0, u_load / np.maximum(u_len, 1), 0.0)
        approx = np.where(np.arange(w)[None, :] < u_len[:, None], each[:, None], 0.0)
        got = len(b_uniq) + np.arange(len(g_uniq))
        approx[got] = add_task(approx[got], u_size[got], w)
        v = queue_values(
            approx, u_load + u_size, u_speed, sender.risk[first], c.eta, c.kappa, c.h_cap
        ).value_from[:, 0]
        gain = v[len(b_uniq) + g_inv.reshape(-1)] - v[b_inv.reshape(-1)]
        return sender.lose[r] + gain - cost

    def _other_sends(self, score: np.ndarray, parts: dict[str, np.ndarray], ids: np.ndarray,
                     mask: np.ndarray, reports: np.ndarray, avail: np.ndarray,
                     sender: _Sender) -> None:  # fmt: skip
        """Fill ``score`` [R, N] for other groups' members from their ``reports`` [R, M, G, 3]
        (``_net``, at the row's inter-group cost to the receiver's group)."""
        c = self.cfg
        R = score.shape[0]
        M, G = self.members.shape
        rep = np.asarray(reports, dtype=np.float64)
        member = np.broadcast_to(self.members, (R, M, G))
        safe = np.maximum(member, 0)
        legal = np.take_along_axis(np.asarray(mask)[:, 1:], safe.reshape(R, -1), axis=1)
        other = np.arange(M)[None, :] != self.group_of[ids][:, None]  # [R, M]
        ok = (
            (member >= 0)
            & (np.asarray(avail) & other)[:, :, None]
            & legal.reshape(R, M, G)
            & (sender.has_head)[:, None, None]
        )
        r, m, k = np.nonzero(ok)
        x = rep[r, m, k]
        score[r, member[r, m, k]] = self._net(
            sender, r, np.maximum(np.rint(x[:, 0] * c.speed_max), 1.0),
            np.maximum(_clean(x[:, 1] * c.h_cap), 0.0), np.maximum(np.rint(x[:, 2] * c.q_max), 0.0),
            parts["groups"][r, m, GroupField.COST],
        )  # fmt: skip

    def rows(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray, raw: bool = False,
             msgs: Maybe = None, avail: Maybe = None) -> np.ndarray:  # fmt: skip
        """``[..., N + 1]`` the advantages of ``ValueSends.features`` (``advantages``) from rows
        ``flat`` [..., D], agents ``ids`` [...] and masks [..., N + 1]; with ``reports`` the
        messages each row's agent received ``msgs`` [..., M, d] and whether each has arrived
        ``avail`` [..., M] (``message_reports``)."""
        i = np.reshape(ids, -1)
        rep = self._reports(msgs, avail, np.shape(ids))
        out = advantages(*self._flat_choices(flat, ids, mask, *rep), i, self.clip, self.log, raw)
        if self.neutral:  # another group's member: 0, its logit the learnt one alone
            out[:, 1:][self.group_of[i][:, None] != self.group_of[None, :]] = 0.0
        return out.reshape(*np.shape(ids), -1)

    def _reports(self, msgs: np.ndarray | None, avail: np.ndarray | None, lead: tuple[int, ...]
                 ) -> tuple[np.ndarray | None, np.ndarray | None]:  # fmt: skip
        """(reports [R, M, G, 3], avail [R, M]) from messages [..., M, d] received by rows of
        shape ``lead``; (None, None) without ``reports``."""
        if not self.reports:
            return None, None
        if msgs is None or avail is None:
            raise ValueError("these values read the leaders' reports: pass msgs and avail")
        M, G = self.members.shape
        k = len(REPORTED)
        rep = np.broadcast_to(message_reports(np.asarray(msgs), G), (*lead, M, G, k))
        return rep.reshape(-1, M, G, k), np.broadcast_to(avail, (*lead, M)).reshape(-1, M)

    def _flat_choices(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray,
                      reports: np.ndarray | None = None, avail: np.ndarray | None = None,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
        N = self.cfg.n_uavs
        return self.choices(np.reshape(flat, (-1, self.layout.flat_dim)), np.reshape(ids, -1),
                            np.reshape(mask, (-1, N + 1)), reports, avail)  # fmt: skip

    def _obs_messages(self, obs: Observation, msgs: np.ndarray | None, avail: np.ndarray | None
                      ) -> tuple[np.ndarray | None, np.ndarray | None]:  # fmt: skip
        """Messages [B, 1, M, d] and avail [B, 1, M] every agent of an episode received; without
        ``msgs`` (the rule) the leaders' exact reports."""
        if not self.reports:
            return None, None
        if msgs is None:
            rep, avail = exact_reports(obs.flat, obs.leader, self.layout)
            msgs = rep.reshape(*rep.shape[:2], -1)
        assert avail is not None
        return np.asarray(msgs)[:, None], np.asarray(avail)[:, None]

    def features(self, env: object, obs: Observation, raw: bool = False,
                 msgs: Maybe = None, avail: Maybe = None) -> np.ndarray:  # fmt: skip
        """``[B, N, N + 1]`` every agent's values from its own row (``ValueSends.features``'
        interface; ``env`` is not read); with ``reports`` from the messages ``msgs`` [B, M, d]
        its episode's agents received (``avail`` [B, M]), by default the exact reports."""
        B, N = obs.action_mask.shape[:2]
        ids = np.broadcast_to(np.arange(N), (B, N))
        return self.rows(obs.flat, ids, obs.action_mask, raw, *self._obs_messages(obs, msgs, avail))

    # ------------------------------------------------------------------ the rule
    def act(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """The rule's actions [...] from rows [..., D] (``rule_actions``): the best send beating
        the margin, else execute where the DP executes now, else stand by."""
        return self.act_messages(flat, ids, mask, None, None)

    def act_messages(self, flat: np.ndarray, ids: np.ndarray, mask: np.ndarray,
                     msgs: np.ndarray | None, avail: np.ndarray | None) -> np.ndarray:  # fmt: skip
        """``act`` with the messages the rows' agents received (``rows``)."""
        rep = self._reports(msgs, avail, np.shape(ids))
        acts = rule_actions(*self._flat_choices(flat, ids, mask, *rep), np.reshape(ids, -1),
                            self.margin)  # fmt: skip
        return acts.reshape(np.shape(ids))

    def __call__(self, env: object, obs: Observation) -> np.ndarray:
        B, N = obs.action_mask.shape[:2]
        ids = np.broadcast_to(np.arange(N), (B, N))
        msgs = self._obs_messages(obs, None, None)
        return self.act_messages(obs.flat, ids, obs.action_mask, *msgs)


class LocalRule:
    """``dp_local`` (with ``reports`` ``dp_reports``) as a ``Policy``, and its ``features`` as
    ``ValueSends.features``: a ``LocalValues`` (``clip``, ``log`` its encoding) built for the
    first env it sees, again for an env on another risk series."""

    def __init__(self, clip: float = FEATURE_CLIP, log: bool = False, neutral: bool = False,
                 reports: bool = False) -> None:  # fmt: skip
        self.clip, self.log, self.neutral, self.reports = clip, log, neutral, reports
        self._values: LocalValues | None = None
        self._series: np.ndarray | None = None  # held, so ``is`` cannot match a new array

    def values(self, env: BatchEnv) -> LocalValues:
        if self._values is None or self._series is not env.series:
            self._values = LocalValues(
                env.cfg, env.risk_cfg, clip=self.clip, log=self.log, series=env.series,
                neutral=self.neutral, reports=self.reports,
            )  # fmt: skip
            self._series = env.series
        return self._values

    def features(self, env: BatchEnv, obs: Observation, raw: bool = False,
                 msgs: Maybe = None, avail: Maybe = None) -> np.ndarray:  # fmt: skip
        return self.values(env).features(env, obs, raw, msgs, avail)

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        return self.values(env)(env, obs)
