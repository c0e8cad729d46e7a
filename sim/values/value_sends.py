"""``dp_sends``: migrations chosen by their value to the two queues, executions timed by the DP.

A message rule (local information plus what a leader could announce), built to test whether the
planner's way of choosing migrations, by the exact gain in the two queues' DP values, carries over
to what an agent knows (docs/model.md, "Reference policies"):

- every UAV values its own queue by the single-UAV DP (``sim.values.queue_dp``) on its region's risk
  forecast (``sim.values.forecast``), and the loss of sending its head now: the queue without the
  head,
  one step later, against the queue as it is;
- it values a receiver's gain from that head on the receiver's reported speed, load and queue
  length (the queue taken as that many equal tasks): a group mate from the mates' reports,
  another group's offered member (``sim.policies.group_offers``: the member with the most room,
  which its leader announces with its speed, load and queue length);
- it sends to the receiver with the best gain net of the migration cost, where that is above
  ``margin``; otherwise it executes where its own DP executes now (as ``horizon_dp``).

The senders do not see each other's choices, so several may send to one receiver in a step.

``dp_sends_all`` is the same rule with two changes chosen on the validation seeds:
every member of another group is a candidate receiver, valued on its report (each leader
announces its members' speed, load and queue length, not only its offer), and the forecast is
cautious, raised by ``SHIFT`` of its error's standard deviation at each horizon
(``sim.values.forecast.RiskForecast``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sim.env import BatchEnv
from sim.obs import Observation
from sim.values.forecast import ForecastCache
from sim.values.queue_dp import add_task, queue_table, queue_values, uav_risk

MARGIN = 0.75
"""Least net gain a send must bring (chosen among 0 / 0.25 / 0.5 / 0.75 / 1 / 2 on the validation
seeds 1,000,000.. of configs/paper.toml: 2487.6 / 2546.3 / 2576.0 / 2577.5 / 2562.4 / 2532.4)."""


SHIFT = 0.25
"""``dp_sends_all``'s forecast shift, in standard deviations of the forecast's error (chosen among
0 / 0.15 / 0.25 / 0.35 on 64 validation episodes of configs/paper.toml with every member offered:
2726.4 / 2751.9 / 2755.2 / 2748.7; ``dp_sends`` itself: 2702.5 there)."""


FEATURE_CLIP = 10.0
"""``ValueSends.features`` clips every value to +-this many reward units by default
(``train.value_clip``; a non-candidate action gets ``-clip``)."""


def encode_value(x: np.ndarray | float, clip: float, log: bool) -> np.ndarray:
    """A value in reward units as an actor reads it: clipped to ``+-clip``, then with ``log``
    ``sign(x) log(1 + |x|)`` (``train.value_log``: monotone, so every argmax and every threshold
    of the values carries over, the threshold encoded too, while large sends stay apart)."""
    x = np.clip(x, -clip, clip)
    return np.sign(x) * np.log1p(np.abs(x)) if log else x


def advantages(score: np.ndarray, gain: np.ndarray, can_execute: np.ndarray, ids: np.ndarray,
               clip: float, log: bool, raw: bool = False) -> np.ndarray:  # fmt: skip
    """``[..., N + 1]`` every action's advantage over keeping the queue (``ValueSends.features``)
    from the net value of each send ``score`` [..., N] (-inf: none), the DP's gain from executing
    now ``gain`` [...], whether execution is legal [...] and each row's agent ``ids`` [...];
    encoded by ``encode_value`` (``raw``: float64, -inf where there is none)."""
    c = np.inf if raw else clip
    exe = can_execute & np.isfinite(gain)
    g = np.where(exe, gain, 0.0)
    out = np.empty((*gain.shape, score.shape[-1] + 1))
    out[..., 0] = np.minimum(-g, 0.0)
    out[..., 1:] = np.where(np.isfinite(score), score, -c)
    own = np.where(exe, np.minimum(g, 0.0), -c)
    np.put_along_axis(out, (np.asarray(ids) + 1)[..., None], own[..., None], axis=-1)
    return out if raw else encode_value(out, c, log).astype(np.float32)


def rule_actions(score: np.ndarray, gain: np.ndarray, can_execute: np.ndarray, ids: np.ndarray,
                 margin: float) -> np.ndarray:  # fmt: skip
    """The rule's actions [...] from ``advantages``' inputs: the best send where it beats
    ``margin``, else execute where the DP executes now (``gain > 0``), else stand by."""
    idle = np.where(can_execute & (gain > 0), np.asarray(ids) + 1, 0)
    best = score.argmax(axis=-1)
    send = np.take_along_axis(score, best[..., None], -1)[..., 0] > margin
    return np.where(send, best + 1, idle).astype(np.int64)


class ValueSends:
    """The ``dp_sends`` rule (a ``Policy``); ``offers(env, room)`` is
    ``sim.policies.group_offers`` and ``room(env)`` ``sim.policies.horizon_room`` (passed in:
    ``sim.policies`` makes this rule). ``every_member``: every member of another group is a
    candidate receiver, not only its group's offer; ``shift``: the forecast's caution."""

    def __init__(
        self,
        offers: Callable[[BatchEnv, np.ndarray], np.ndarray],
        room: Callable[[BatchEnv], np.ndarray],
        margin: float = MARGIN,
        every_member: bool = False,
        shift: float = 0.0,
        clip: float = FEATURE_CLIP,
        log: bool = False,
    ) -> None:
        self.offers, self.room, self.margin = offers, room, margin
        self.every_member = every_member
        self.clip, self.log = clip, log  # features' encoding (``encode_value``)
        self.forecast = ForecastCache(shift)

    def _values(self, env: BatchEnv, q: np.ndarray, load: np.ndarray, speed: np.ndarray,
                risk: np.ndarray) -> np.ndarray:  # fmt: skip
        c = env.cfg
        return queue_values(q, load, speed, risk, c.eta, c.kappa, c.h_cap).value_from

    def __call__(self, env: BatchEnv, obs: Observation) -> np.ndarray:
        return self._actions(*self._choices(env, obs))

    def _actions(self, score: np.ndarray, gain: np.ndarray, can_execute: np.ndarray
                 ) -> np.ndarray:  # fmt: skip
        """The rule's actions from ``_choices`` (``rule_actions``)."""
        ids = np.broadcast_to(np.arange(gain.shape[1]), gain.shape)
        return rule_actions(score, gain, can_execute, ids, self.margin)

    def targets(self, env: BatchEnv, obs: Observation, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """(the rule's actions [B, N], soft targets [B, N, N + 1]) for cloning at temperature
        ``tau`` (reward units; ``train.bc_soft``). The targets keep the rule's two decisions and
        soften each by its value: a send with probability ``sigmoid((best - margin) / tau)``, to
        receiver j with ``softmax_j(score_j / tau)``; otherwise execute with ``sigmoid(gain /
        tau)`` (``gain``: the DP's value of executing now over waiting), else stand by. As
        ``tau -> 0`` they are the rule's own actions."""
        from scipy.special import expit, softmax

        score, gain, can_execute = self._choices(env, obs)
        B, N = env.B, env.N
        best = score.max(axis=2)
        has = np.isfinite(best)
        p_send = np.where(has, expit((np.where(has, best, 0.0) - self.margin) / tau), 0.0)
        finite = np.isfinite(score)
        w = softmax(np.where(finite, score / tau, -1e30), axis=2) * finite
        exe = can_execute & np.isfinite(gain)
        p_exec = np.where(exe, expit(np.where(exe, gain, 0.0) / tau), 0.0) * (1 - p_send)
        probs = np.zeros((B, N, N + 1))
        probs[:, :, 1:] = p_send[:, :, None] * w
        i = np.arange(N)
        probs[:, i, i + 1] += p_exec
        probs[:, :, 0] += 1 - p_send - p_exec
        return self._actions(score, gain, can_execute), probs

    def features(self, env: BatchEnv, obs: Observation, raw: bool = False) -> np.ndarray:
        """``[B, N, N + 1]`` float32 advantage of every action over the agent's best way to keep
        its queue, in reward units: the inputs of an actor with ``train.value_features``. With
        ``gain`` the DP's value of executing now over waiting (``QueueValues.execute_gain``):
        standby ``min(-gain, 0)``, execute ``min(gain, 0)`` (the better of the two is 0), a
        migration the net value of the send (``_choices``' score: the receiver's gain, less the
        sender's loss and the cost). The rule is the argmax of these, the sends less ``margin``.
        Standby is 0 where execution is not legal or there is nothing to execute; an action
        without a value (no head task, not a candidate, illegal) gets ``-clip``; every value is
        encoded by ``encode_value`` (clipped to ``+-clip``, with ``log`` on a log scale).
        ``raw``: the float64 values, -inf where there is none (``bench/rule_search.py``: a clip
        ties the large sends)."""
        score, gain, can_execute = self._choices(env, obs)
        ids = np.broadcast_to(np.arange(env.N), gain.shape)
        return advantages(score, gain, can_execute, ids, self.clip, self.log, raw)

    def _choices(self, env: BatchEnv, obs: Observation) -> tuple[np.ndarray, ...]:
        """(net value of each send ``[B, sender, receiver]``, -inf where not a candidate; the
        DP's gain from executing now over waiting ``[B, N]``; whether execution is legal)."""
        st, dv = env.state, env.derived
        assert st is not None and dv is not None
        B, N = env.B, env.N
        window = self.forecast.window(env)
        S = max(env.T - int(st.t.min()), 2)
        risk = uav_risk(env, window, S)  # [B * N, S]
        speed = st.speed.reshape(-1).astype(float)
        # the sender's own queue, exactly: whether its DP executes now, its value now, and its
        # value without the head one step later
        live = st.owner >= 0
        bb = np.broadcast_to(np.arange(B)[:, None], st.owner.shape)[live]
        q, load = queue_table(bb * N + st.owner[live], st.remaining[live], B * N, S + 1)
        c = env.cfg
        own = queue_values(q, load, speed, risk, c.eta, c.kappa, c.h_cap)
        can_execute = obs.action_mask[:, np.arange(N), np.arange(N) + 1]
        keep = own.value_from[:, 0]
        rest = np.concatenate([q[:, 1:], np.zeros((B * N, 1))], axis=1)
        head = q[:, 0]
        lose = self._values(env, rest, load - head, speed, risk)[:, 1] - keep  # [B * N]
        # a receiver's gain from one more task of each size, on its reported speed, load, length
        h_max = max(int(np.ceil(head.max())), 1)
        qlen = dv.qlen.reshape(-1)
        H = dv.load.reshape(-1)
        each = np.where(qlen > 0, H / np.maximum(qlen, 1), 0.0)
        approx = np.where(np.arange(S + 1)[None, :] < qlen[:, None], each[:, None], 0.0)
        base = self._values(env, approx, H, speed, risk)[:, 0]
        sizes = np.arange(1, h_max + 1, dtype=float)
        rows = np.repeat(np.arange(B * N), h_max)
        extra = np.tile(sizes, B * N)
        merged = add_task(approx[rows], extra, S + 1)
        got = self._values(env, merged, H[rows] + extra, speed[rows], risk[rows])[:, 0]
        gain = (got - base[rows]).reshape(B, N, h_max)  # [B, receiver, size]
        # candidates: the group mates, and each other group's offered member (or every member)
        same = env.group_of[:, None] == env.group_of[None, :]
        np.fill_diagonal(same, False)
        offered = np.full((B, N), self.every_member)
        if not self.every_member:
            np.put_along_axis(offered, self.offers(env, self.room(env)), True, axis=1)
        other = env.group_of[:, None] != env.group_of[None, :]
        reach = same[None] | (other[None] & offered[:, None, :])  # [B, sender, receiver]
        ok = reach & obs.action_mask[:, :, 1:] & st.alive[:, None, :]
        size = np.clip(np.ceil(head).astype(np.int64), 1, h_max).reshape(B, N) - 1
        g_ij = np.take_along_axis(gain, np.broadcast_to(size[:, None, :], (B, N, N)), axis=2)
        # g_ij[b, j, i]: receiver j's gain from sender i's head -> transpose to [b, i, j]
        score = lose.reshape(B, N)[:, :, None] + np.swapaxes(g_ij, 1, 2) - st.cost
        score = np.where(ok & (head.reshape(B, N) > 0)[:, :, None], score, -np.inf)
        return score, own.execute_gain.reshape(B, N), can_execute
