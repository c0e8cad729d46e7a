"""A UAV process (no torch): reports to its group, leads it when fastest, and acts each step.

Per step: on its observation from the world it broadcasts its report (its world-sent row) to the
group under the intra-group budget, assembles the group view from the mates' reports (missing
ones masked), and, when it is the group's leader (Eq. 12, computed locally from the reports and
liveliness), computes the group message and sends it through the inter-group budget (a skipped
message is announced by an empty one so receivers keep the last and count its age). Then it acts
on its own view and the latest message of every group. New weights are hot-swapped after their
HMAC and version are checked.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from collections.abc import Set as AbstractSet
from typing import Any, Protocol

import numpy as np

from agents.behaviour import EpsilonGreedy
from agents.local_policy import LOCAL_POLICIES, LocalPolicy
from agents.runtime import settle_gc
from agents.swarm_core import RowCodec
from bus import keys, messages
from bus.errors import AuthError
from bus.node import ALIVE, Node
from bus.security import WeightsGuard, hmac_key_from_env
from configs.run import RunConfig, uav_samples
from sim.obs import OwnField

log = logging.getLogger(__name__)


class UavPolicy(Protocol):
    """What a UAV process runs: optional group messages, then an action."""

    @property
    def uses_messages(self) -> bool:
        """Whether leaders send group messages."""
        ...

    @property
    def bits(self) -> int:
        """Bits a group message is sent at."""
        ...

    def message(self, row: np.ndarray) -> np.ndarray:
        """The leader's raw group message ``[d_msg]`` from its own assembled row."""
        ...

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        """The action of ``uav`` from its row, the latest messages ``[M, d]`` and their ages."""
        ...

    def load(self, arrays: dict[str, np.ndarray], version: int) -> None:
        """Swap in new weights."""
        ...


class LocalAdapter:
    """A heuristic of ``agents.local_policy`` as a UAV policy (no messages, no weights)."""

    uses_messages = False
    bits = 32

    def __init__(self, local: LocalPolicy) -> None:
        self.local = local
        self.one = getattr(local, "one", None)  # the rule on one row, where it has one

    def message(self, row: np.ndarray) -> np.ndarray:
        return np.zeros(0, np.float32)

    def act(
        self, row: np.ndarray, uav: int, msgs: np.ndarray, ages: np.ndarray, mask: np.ndarray
    ) -> int:
        if self.one is not None:
            return int(self.one(row, uav))
        return int(self.local(row[None], np.array([uav]))[0])

    def load(self, arrays: dict[str, np.ndarray], version: int) -> None:
        log.info("heuristic policy ignores weights version %d", version)


def make_uav_policy(cfg: RunConfig, policy: str, weights: str | None) -> UavPolicy:
    """A heuristic by name, or the exported actor (``weights`` = .npz from ``hamrl train``)."""
    if policy in LOCAL_POLICIES:
        return LocalAdapter(LOCAL_POLICIES[policy](cfg.env))
    from agents.actor_adapter import ActorAdapter  # numpy only
    from agents.flat_adapter import FlatAdapter, is_flat

    if weights and is_flat(weights):
        return FlatAdapter(cfg, weights)
    return ActorAdapter(cfg, weights)


def unpack_many(msgs: list[messages.GroupMsg]) -> np.ndarray:
    """``bus.quant.unpack_codes`` of group messages of one width and bits: their codes [k, n]
    (uint64) in one unpacking."""
    k, n, bits = len(msgs), msgs[0].n, msgs[0].bits
    data = np.frombuffer(b"".join(m.codes for m in msgs), dtype=np.uint8).reshape(k, -1)
    if bits == 32:
        return data.view("<u4").astype(np.uint64)
    if bits in _WHOLE_BYTES:  # MSB-first packing of byte-wide codes: big-endian words
        return data.view(_WHOLE_BYTES[bits]).astype(np.uint64)
    flags = np.unpackbits(data, axis=1)[:, : n * bits].reshape(k, n, bits)
    weights = np.left_shift(np.uint64(1), np.arange(bits - 1, -1, -1, dtype=np.uint64))
    return (flags.astype(np.uint64) * weights).sum(axis=2, dtype=np.uint64)


_WHOLE_BYTES: dict[int, Any] = {8: np.uint8, 16: ">u2"}  # codes that fill whole bytes


def dequantise_many(msgs: list[messages.GroupMsg]) -> np.ndarray:
    """``GroupMsg.values`` of messages of one width and bits, row by row: ``[k, n]`` float32,
    the floats of ``bus.quant.dequantise`` (the same operations in float64, once for all)."""
    bits = msgs[0].bits
    if bits == 32:  # raw float32 words
        k = len(msgs)
        return np.frombuffer(b"".join(m.codes for m in msgs), dtype="<f4").reshape(k, -1)
    lo = np.array([m.lo for m in msgs], np.float32).astype(np.float64)[:, None]
    hi = np.array([m.hi for m in msgs], np.float32).astype(np.float64)[:, None]
    scale = (hi - lo) / float((1 << min(bits, 31)) - 1)
    return (lo + unpack_many(msgs).astype(np.float64) * scale).astype(np.float32)


class Uav:
    """One UAV's protocol state; ``run`` is the process's loop."""

    def __init__(self, cfg: RunConfig, node: Node, uav: int, policy: UavPolicy) -> None:
        self.cfg, self.node, self.uav, self.policy = cfg, node, uav, policy
        self.run_id = cfg.bus.run
        self.rows = RowCodec(cfg.env)
        self.group = int(self.rows.group_of[uav])
        self.members = self.rows.members(self.group)
        self.M = cfg.env.n_groups
        assert node.budget is not None, "a UAV's node carries the bandwidth budget"
        self.budget = node.budget
        self.present: set[int] = set()
        # derived from ``present`` on each liveliness change (not per inbox item): the mates and
        # the other groups whose messages a step waits for
        self.mates_present: frozenset[int] = frozenset()
        self.groups_present: frozenset[int] = frozenset()
        self.member_set = frozenset(int(m) for m in self.members)
        self.member_list = [int(m) for m in self.members]  # ascending: ties go to the first
        own_col = self.rows.layout.own_col
        self.leader_cols = (own_col(OwnField.SPEED), own_col(OwnField.ALIVE))
        self.reports: dict[tuple[int, int], dict[int, np.ndarray]] = {}
        self.msgs = np.zeros((self.M, cfg.budget.d_msg), np.float32)
        self.msg_t = np.full(self.M, -1, np.int64)
        # the latest message of each group handled since ``msgs`` was last brought up to date:
        # a step dequantises them in one call (``_receive``)
        self.pending: dict[int, messages.GroupMsg] = {}
        self.msg_seen: dict[tuple[int, int], set[int]] = {}
        self.current: messages.Obs | None = None
        self.episode = -1
        self.steps_taken = 0
        self.weights_version = -1
        self.explorer = EpsilonGreedy(cfg.swarm.epsilon, [cfg.swarm.seed, uav, 0x5EED])
        # swarm.behaviour: an actor with logits (ActorAdapter.logits) draws from their softmax
        self.sampler: Callable[..., np.ndarray] | None = getattr(policy, "logits", None)
        if not uav_samples(cfg):
            self.sampler = None
        key = hmac_key_from_env(cfg.bus.hmac_key_env)  # set: only weights signed with it load
        self.guard = WeightsGuard(key) if key is not None else None
        self.stop = False
        self.counters = {
            "reports_skipped": 0,
            "msgs_skipped": 0,
            "weights_rejected": 0,
            "missed_reports": 0,
            "missed_msgs": 0,
            "reports_malformed": 0,
        }
        self.row_width = self.rows.layout.flat_dim
        # this UAV's own keys, built once
        r = self.run_id
        self.report_key = keys.report(r, self.group, uav)
        self.act_key = keys.act(r, uav)
        self.msg_key = keys.group_msg(r, self.group)

    # ------------------------------------------------------------------ inbox
    def handle(self, tag: str, key: str, payload: Any) -> None:
        if tag == ALIVE:
            parsed = keys.parse(key)
            if parsed.role == "uav" and parsed.id is not None and parsed.id.isdigit():
                (self.present.add if payload else self.present.discard)(int(parsed.id))
                self._presence_changed()
            return
        msg = self.node.decode(key, payload)
        if msg is None:
            return
        if isinstance(msg, messages.Obs) and msg.uav == self.uav:
            self._enter_episode(msg.episode)
            self.current = msg
        elif isinstance(msg, messages.Report) and msg.group == self.group:
            if msg.state.shape[0] != self.row_width:  # not a row of this run's layout
                self.counters["reports_malformed"] += 1
                log.warning("uav %d: dropped a report of %d values from uav %d, expected %d",
                            self.uav, msg.state.shape[0], msg.uav, self.row_width)  # fmt: skip
                return
            self.reports.setdefault((msg.episode, msg.t), {})[msg.uav] = msg.state
        elif isinstance(msg, messages.GroupMsg) and msg.episode >= self.episode:
            self._enter_episode(msg.episode)
            self.msg_seen.setdefault((msg.episode, msg.t), set()).add(msg.group)
            if msg.n > 0:
                self.pending[msg.group] = msg
                self.msg_t[msg.group] = msg.t
        elif isinstance(msg, messages.Weights):
            self._weights(msg)
        elif isinstance(msg, messages.Ctl) and msg.command == "stop":
            self.stop = True

    def _enter_episode(self, episode: int) -> None:
        """Forget the messages of earlier episodes (ages restart with each episode)."""
        if episode > self.episode:
            self.episode = episode
            self.msgs[:] = 0.0
            self.msg_t[:] = -1
            self.pending.clear()

    def _receive(self) -> None:
        """Write the pending group messages into ``msgs``: one unpacking and one dequantisation
        for all that share a width and bits (``GroupMsg.values``' floats, row by row)."""
        if not self.pending:
            return
        alike: dict[tuple[int, int], list[messages.GroupMsg]] = {}
        for m in self.pending.values():
            alike.setdefault((m.n, m.bits), []).append(m)
        self.pending.clear()
        d = self.msgs.shape[1]
        for (n, _), got in alike.items():
            values = dequantise_many(got)
            groups = [m.group for m in got]
            if n < d:
                self.msgs[groups] = 0.0
            self.msgs[groups, : min(n, d)] = values[:, :d]

    def _weights(self, msg: messages.Weights) -> None:
        ok, why = msg.version > self.weights_version, "not newer than the loaded version"
        if ok and self.guard is not None:
            try:
                self.guard.check(msg)
            except AuthError as exc:
                ok, why = False, str(exc)
        if not ok:
            self.counters["weights_rejected"] += 1
            log.warning("uav %d: rejected weights version %d: %s", self.uav, msg.version, why)
            return
        try:
            self.policy.load(msg.arrays, msg.version)
        except (KeyError, ValueError) as exc:  # weights this policy cannot run: keep the old
            self.counters["weights_rejected"] += 1
            log.warning("uav %d: rejected weights version %d: %s", self.uav, msg.version, exc)
            return
        self.weights_version = msg.version

    def _wait(self, deadline: float, tag: str, need: Callable[[], int]) -> bool:
        """Handle inbox items until ``need()``, the number of items tagged ``tag`` still awaited,
        is 0 (True) or the deadline passes (False); the node wakes this process once for them."""
        while (left := need()) > 0:
            if self.stop:
                return False
            item = self.node.next(deadline - time.monotonic(), tag=tag, count=left)
            if item is None:
                return need() == 0
            self.handle(*item)
        return True

    # ------------------------------------------------------------------ one step
    def step(self, obs: messages.Obs) -> None:
        phase = self.cfg.swarm.phase_deadline_ms / 1000.0
        ep, t = obs.episode, obs.t
        if self.steps_taken and self.cfg.budget.clock == "step":
            self.budget.step()  # the per-step view: one lock step's worth of bytes
        self.steps_taken += 1
        report = messages.Report(uav=self.uav, group=self.group, episode=ep, t=t, state=obs.obs)
        got = self.reports.setdefault((ep, t), {})
        got[self.uav] = obs.obs
        if not self.node.publish(self.report_key, report):
            self.counters["reports_skipped"] += 1  # the intra-group budget skipped it
        missing_mates = lambda: len(self.mates_present - got.keys())  # noqa: E731 - re-read per item
        if not self._wait(time.monotonic() + phase, "report", missing_mates):
            self.counters["missed_reports"] += 1
        row = self.rows.assemble(self.uav, obs.obs, got)
        if self.policy.uses_messages:
            self._lead(ep, t, got, row)  # its own group's row only: no message of it arrives
            seen = self.msg_seen.setdefault((ep, t), set())
            missing_groups = lambda: len(self.groups_present - seen)  # noqa: E731 - re-read per item
            if not self._wait(time.monotonic() + phase, "msg", missing_groups):
                self.counters["missed_msgs"] += 1
            self._receive()
        ages = np.where(self.msg_t >= 0, t - self.msg_t, -1)
        if self.sampler is not None:  # the behaviour probability of a draw from the softmax
            logits = self.sampler(row, self.uav, self.msgs, ages, obs.mask)
            choice = self.explorer.sample(logits, obs.mask)
        else:
            action = self.policy.act(row, self.uav, self.msgs, ages, obs.mask)
            if not (0 <= action < obs.mask.size and obs.mask[action]):
                action = 0
            choice = self.explorer.choose(int(action), obs.mask)
        act = messages.Act(
            uav=self.uav, episode=ep, t=t, action=choice.action, logp=choice.logp,
            explore=choice.explore, version=max(self.weights_version, 0),
        )  # fmt: skip
        self.node.publish(self.act_key, act)
        for old in [k for k in self.reports if k < (ep, t - 1)]:
            del self.reports[old]
        for old in [k for k in self.msg_seen if k < (ep, t - 1)]:
            del self.msg_seen[old]

    def leader(self, got: dict[int, np.ndarray], lost: AbstractSet[int]) -> int:
        """``RowCodec.leader_of`` of this UAV's group (Eq. 12: the fastest member whose row says
        alive and whose process is there, ties to the lower index; -1: none) on plain floats."""
        speed_col, alive_col = self.leader_cols
        leader, fastest = -1, 0.0
        for m in self.member_list:
            row = got.get(m)
            if row is None or m in lost or not row[alive_col] > 0.5:
                continue
            speed = float(row[speed_col])
            if speed != speed:  # a nan speed: the vectorised rule elects no one
                return -1
            if leader < 0 or speed > fastest:
                leader, fastest = m, speed
        return leader

    def _lead(self, ep: int, t: int, got: dict[int, np.ndarray], row: np.ndarray) -> None:
        lost = self.member_set - self.present
        if self.leader(got, lost) != self.uav:
            return
        values = self.policy.message(row)
        key = self.msg_key
        bits = self.policy.bits
        msg = messages.GroupMsg.build(
            group=self.group, leader=self.uav, episode=ep, t=t, values=values, bits=bits
        )
        if self.node.publish(key, msg, values=values):  # encoded once; degraded if it must be
            self.msgs[self.group] = 0.0
            self.msg_t[self.group] = t
            return
        self.counters["msgs_skipped"] += 1  # the inter-group budget skipped it: announce that
        notice = messages.GroupMsg(
            group=self.group,
            leader=self.uav,
            episode=ep,
            t=t,
            bits=bits,
            n=0,
            lo=0.0,
            hi=0.0,
            codes=b"",
        )
        self.node.publish(key, notice, notice=True)

    def _presence_changed(self) -> None:
        """Recompute the present mates and the other groups with a UAV process present (so a
        leader that will send)."""
        self.mates_present = self.member_set & self.present
        group_of = self.rows.group_of
        self.groups_present = frozenset(int(group_of[u]) for u in self.present) - {self.group}

    def run(self) -> None:
        r, g = self.run_id, self.group
        self.node.subscribe(keys.obs(r, self.uav), "obs")
        # its own report and group message it keeps as it sends them: only the others' arrive
        self.node.subscribe(keys.group_reports(r, g), "report", remote_only=True)
        if self.policy.uses_messages:
            # the other groups' messages only: the own group's token is this UAV's own summary,
            # and its leader's message, counted toward the wait for the others, would wake it
            # before they are all there
            for other in range(self.M):
                if other != g:
                    self.node.subscribe(keys.group_msg(r, other), "msg", remote_only=True)
        self.node.subscribe(keys.weights(r), "weights")
        self.node.subscribe(keys.ctl(r, "stop"), "ctl")
        self.node.watch_alive(keys.all_alive(r))
        # declare publishers now, so they know their subscribers by the first step
        self.node.prepare(keys.act(r, self.uav), "act", 0.0)
        self.node.prepare(keys.report(r, g, self.uav), "report", 0.0)
        if self.policy.uses_messages:
            self.node.prepare(keys.group_msg(r, g), "msg", 0.0)
        self.node.token(keys.alive(r, "uav", str(self.uav)))
        settle_gc()
        while not self.stop:
            item = self.node.next(0.5)
            if item is None:
                continue
            self.handle(*item)
            if self.current is not None:
                obs, self.current = self.current, None
                self.step(obs)
        log.info("uav %d stopping: %s", self.uav, self.counters)


def main(cfg: RunConfig, uav: int, policy: str = "nntm", weights: str | None = None) -> int:
    """Run UAV ``uav`` until the world says stop."""
    if not 0 <= uav < cfg.env.n_uavs:
        raise ValueError(f"uav={uav} is not allowed: expected 0..{cfg.env.n_uavs - 1}")
    with Node(cfg.bus, f"uav-{uav}", budget=cfg.budget) as node:
        Uav(cfg, node, uav, make_uav_policy(cfg, policy, weights)).run()
    return 0
