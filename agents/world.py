"""The world process: hosts one simulator episode at a time and drives the lock-step protocol.

Per step t: publish every UAV's observation (mates' report columns stripped), wait for the UAVs'
actions until the deadline (a missing action is standby and counted), step the simulator, and
publish the joint ``step`` record (observations, actions, reward, the group messages as delivered
and their ages, the episode metrics at its end). A UAV whose liveliness token disappears is
treated as damaged and its queued tasks are handed to its group's leader (counted as rescued).
"""

from __future__ import annotations

import csv
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.runtime import settle_gc
from agents.swarm_core import RowCodec
from bus import keys, messages
from bus.node import ALIVE, Node
from configs.run import RunConfig
from sim.env import METRIC_NAMES, BatchEnv

log = logging.getLogger(__name__)

STARTUP_TIMEOUT_S = 120.0


class World:
    """The world's state between steps; ``run`` is the whole job."""

    def __init__(self, cfg: RunConfig, node: Node, out_dir: Path | None = None) -> None:
        self.cfg = cfg
        self.node = node
        self.run_id = cfg.bus.run
        self.env = BatchEnv(cfg.env, cfg.risk, batch=1)
        self.rows = RowCodec(cfg.env)
        self.N, self.M = cfg.env.n_uavs, cfg.env.n_groups
        self.out_dir = out_dir
        self.present: set[int] = set()  # UAV processes whose token is there
        self.learner_present = False
        self.lost_in_episode: set[int] = set()
        self.acts: dict[int, messages.Act] = {}
        self.msgs: dict[int, tuple[int, np.ndarray]] = {}  # group -> (t sent, values)
        self.episode = 0
        self.t = 0
        self.counters = {
            "missed_actions": 0,
            "rescued_tasks": 0,
            "lost_uavs": 0,
            "rejoins": 0,
            "late_actions": 0,
        }
        self.rows_out: list[dict[str, Any]] = []

    # ------------------------------------------------------------------ inbox
    def handle(self, tag: str, key: str, payload: Any) -> None:
        if tag == ALIVE:
            parsed = keys.parse(key)
            if parsed.role == "learner":
                self.learner_present = bool(payload)
                return
            if parsed.role != "uav" or parsed.id is None or not parsed.id.isdigit():
                return
            uav = int(parsed.id)
            if payload:
                if uav in self.lost_in_episode:
                    self.counters["rejoins"] += 1
                self.present.add(uav)
            elif uav in self.present:
                self.present.discard(uav)
                self._lose(uav)
            return
        msg = self.node.decode(key, payload)
        if isinstance(msg, messages.Act):
            if msg.episode == self.episode and msg.t == self.t:
                self.acts[msg.uav] = msg
            else:
                self.counters["late_actions"] += 1
        elif isinstance(msg, messages.GroupMsg) and msg.episode == self.episode and msg.n > 0:
            self.msgs[msg.group] = (msg.t, msg.values())

    def _lose(self, uav: int) -> None:
        """Mark ``uav`` damaged in the simulator and hand its queue to its group's leader."""
        st = self.env.state
        if st is None:
            return
        self.counters["lost_uavs"] += 1
        self.lost_in_episode.add(uav)
        st.alive[0, uav] = False
        self.env.refresh()
        leader = int(self.env.derived.leader[0, self.rows.group_of[uav]])  # type: ignore[union-attr]
        if leader >= 0:
            mine = st.owner[0] == uav
            st.owner[0, mine] = leader
            self.counters["rescued_tasks"] += int(mine.sum())
        self.env.refresh()
        log.warning("uav %d lost: marked damaged, tasks handed to leader %d", uav, leader)

    # ------------------------------------------------------------------ protocol
    def wait_for_uavs(self, timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        need_learner = self.cfg.swarm.learn
        while len(self.present) < self.N or (need_learner and not self.learner_present):
            item = self.node.next(deadline - time.monotonic())
            if item is None:
                break
            self.handle(*item)
        if need_learner and not self.learner_present:
            log.warning("starting without the learner")
        if len(self.present) < self.N:
            log.warning("starting with %d of %d UAVs present", len(self.present), self.N)

    def run(self) -> list[dict[str, Any]]:
        cfg = self.cfg
        self.node.subscribe(keys.all_acts(self.run_id), "act")
        self.node.subscribe(keys.all_group_msgs(self.run_id), "msg")
        self.node.watch_alive(keys.all_alive(self.run_id))
        self.node.prepare(keys.step(self.run_id), "step", 0.0)
        self.node.prepare(keys.ctl(self.run_id, "episode"), "ctl", 0.0)
        self.node.token(keys.alive(self.run_id, "world", "0"))
        self.wait_for_uavs()
        settle_gc()
        budget = time.monotonic() + 2.0  # every UAV subscribed before its token: seconds at most
        for uav in range(self.N):
            self.node.prepare(keys.obs(self.run_id, uav), "obs", budget - time.monotonic())
        deadline_s = 3 * cfg.swarm.phase_deadline_ms / 1000.0
        d_msg = cfg.budget.d_msg
        for episode in range(cfg.swarm.episodes):
            self.episode, seed = episode, cfg.swarm.seed + episode
            self.lost_in_episode = set(range(self.N)) - self.present
            obs = self.env.reset(seed)
            for uav in self.lost_in_episode.copy():
                self.lost_in_episode.discard(uav)
                self._lose(uav)
            obs = self.env.observe()
            self.msgs.clear()
            t0 = time.monotonic()
            missed_ep = 0
            for t in range(cfg.env.horizon):
                self.t = t
                self.acts = {}
                flat = obs.flat[0]
                stripped = self.rows.strip(flat)
                mask = obs.action_mask[0]
                for uav in range(self.N):
                    self.node.publish(
                        keys.obs(self.run_id, uav),
                        messages.Obs(
                            uav=uav, episode=episode, t=t, obs=stripped[uav], mask=mask[uav]
                        ),
                    )
                expected = set(self.present)
                deadline = time.monotonic() + deadline_s
                while not expected.issubset(self.acts):
                    # one wake for all of them (an act from outside ``expected`` can only make
                    # this count low, waking the loop early, never late)
                    waiting = len(expected) - len(self.acts)
                    item = self.node.next(deadline - time.monotonic(), tag="act", count=waiting)
                    if item is None:
                        break
                    self.handle(*item)
                    expected &= self.present
                actions = np.zeros((1, self.N), dtype=np.int64)
                logp = np.zeros(self.N, np.float32)
                explore = np.zeros(self.N, np.bool_)
                version = np.full(self.N, messages.NOT_RECORDED, np.int64)  # standby, not chosen
                for uav, act in self.acts.items():
                    actions[0, uav] = act.action
                    logp[uav], explore[uav], version[uav] = act.logp, act.explore, act.version
                missing = expected - set(self.acts)
                missed_ep += len(missing)
                self.counters["missed_actions"] += len(missing)
                if missing:  # per step, so a partition's start and end can be told apart
                    log.warning(
                        "episode %d t=%d: no action from uav(s) %s within the deadline: standby",
                        episode,
                        t,
                        " ".join(map(str, sorted(missing))),
                    )
                delivered = np.zeros((self.M, d_msg), np.float32)
                ages = np.full(self.M, -1, np.int64)
                for g, (t_sent, values) in self.msgs.items():
                    delivered[g, : min(d_msg, values.size)] = values[:d_msg]
                    ages[g] = t - t_sent
                obs, reward, done, info = self.env.step(actions)
                metrics = {}
                if done[0]:
                    final = info["final"]
                    metrics = {k: float(final[k][0]) for k in METRIC_NAMES}
                self.node.publish(
                    keys.step(self.run_id),
                    messages.Step(
                        run=self.run_id,
                        episode=episode,
                        seed=seed,
                        t=t,
                        obs=flat,
                        mask=mask,
                        action=actions[0],
                        reward=float(reward[0]),
                        done=bool(done[0]),
                        msg=delivered,
                        msg_age=ages,
                        metrics=metrics,
                        rewards=info["reward_agent"][0].astype(np.float32),
                        handoff=info["handoff"][0].astype(np.float32),
                        logp=logp,
                        explore=explore,
                        version=version,
                    ),
                )
                if done[0]:
                    break
            elapsed = time.monotonic() - t0
            row = {
                "episode": episode,
                "seed": seed,
                **metrics,
                "missed_actions": missed_ep,
                "steps": t + 1,
                "steps_per_s": (t + 1) / max(elapsed, 1e-9),
                **{k: v for k, v in self.counters.items() if k != "missed_actions"},
            }
            self.rows_out.append(row)
            self.node.publish(
                keys.ctl(self.run_id, "episode"),
                messages.Ctl(command="episode_end", args=_plain(row)),
            )
            log.info("episode %d: %s", episode, json.dumps(_plain(row)))
        self.node.publish(keys.ctl(self.run_id, "stop"), messages.Ctl(command="stop", args={}))
        if self.out_dir is not None:
            write_metrics(self.out_dir / "metrics.csv", self.rows_out)
        return self.rows_out


def _plain(row: dict[str, Any]) -> dict[str, Any]:
    return {
        k: (float(v) if isinstance(v, (float, np.floating)) else int(v)) for k, v in row.items()
    }


def write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    """Per-episode metrics CSV."""
    if not rows:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    names = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=names)
        w.writeheader()
        w.writerows(rows)


def main(cfg: RunConfig, out_dir: str | None = None) -> int:
    """Run the world until ``swarm.episodes`` are done."""
    with Node(cfg.bus, "world") as node:
        World(cfg, node, Path(out_dir) if out_dir else None).run()
    return 0
