"""The Python work of one UAV step, without Zenoh's delivery: what the bus machinery costs beside.

Drives ``agents.uav.Uav`` in this process from pre-encoded payloads: per step, the observation
and the four mates' reports are handed to the node's inbox as its Zenoh callbacks would, then the
UAV decodes them, puts its report, assembles its row, runs the NNTM rule and puts its action (to a
router with no subscribers). configs/ci.toml scaled to ``--uavs`` as in ``bench/swarm_rate.py``.
Prints microseconds per step and one JSON line.

With ``--checkpoint models/NAME`` the UAV runs in that shipped actor's config on the steps of
the actor's own episodes (its rows, its mates' reports and every other group's message as its
leader sent it), by turns one episode each with the NNTM rule, the actor deciding on its row
(``ActorAdapter``) and the actor deciding through the batched code (``LocalValues.rows``,
``NumpyActor.act`` on a one-row batch): the three in one sitting.

    .venv/bin/python bench/uav_step.py --steps 2000
    .venv/bin/python bench/uav_step.py --checkpoint models/paper-hamrl-values --episodes 12
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from decision_rows import SEED, BatchedDecision, actor_file, checkpoint_config  # noqa: E402
from swarm_common import scaled_config  # noqa: E402

from agents.actor_adapter import ActorAdapter  # noqa: E402
from agents.swarm_core import RowCodec  # noqa: E402
from agents.uav import Uav, UavPolicy, make_uav_policy  # noqa: E402
from bus import codec, keys, messages  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.session import Router  # noqa: E402
from configs.run import RunConfig  # noqa: E402
from learner.runtime.actor import NumpyActor  # noqa: E402
from learner.runtime.policy import NumpyPolicy, load_shipped  # noqa: E402
from sim.env import BatchEnv  # noqa: E402

RUN = "uavstep"
Sent = list[tuple[str, str, Any, str]]  # a step's (tag, key, message, sender), in order
Payloads = list[tuple[str, str, bytes]]  # a step's (tag, key, payload) for the node, in order


def encode(steps: list[Sent], episode: int) -> list[Payloads]:
    """The steps' messages encoded as of episode ``episode`` (each run of a UAV a new episode,
    so that it starts each afresh, as at a real episode's start)."""
    out = []
    for i, step in enumerate(steps):
        put = [dataclasses.replace(msg, episode=episode) for _, _, msg, _ in step]
        out.append([(tag, key, codec.encode(m, seq=i, sender=sender, ts=0))
                    for (tag, key, _, sender), m in zip(step, put, strict=True)])  # fmt: skip
    return out


def rule_steps(cfg: RunConfig, total: int) -> list[Sent]:
    """What the world and the mates would send UAV 0 at each of ``total`` steps: the first
    observation of an episode, again and again."""
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    obs = env.reset(0)
    rows = RowCodec(cfg.env)
    stripped, mask = rows.strip(obs.flat[0]), obs.action_mask[0]
    mates = [int(m) for m in rows.members(0)]
    out: list[Sent] = []
    for t in range(total):
        o = messages.Obs(uav=0, episode=0, t=t, obs=stripped[0], mask=mask[0])
        step: Sent = [("obs", keys.obs(RUN, 0), o, "world")]
        step += [
            ("report", keys.report(RUN, 0, m),
             messages.Report(uav=m, group=0, episode=0, t=t, state=stripped[m]), f"uav-{m}")
            for m in mates if m != 0
        ]  # fmt: skip
        out.append(step)
    return out


def actor_steps(cfg: RunConfig, checkpoint: str, uav: int, episodes: int) -> list[list[Sent]]:
    """What UAV ``uav`` receives at every step of each of ``episodes`` episodes the shipped
    actor plays (``NumpyPolicy``): its observation, its mates' reports, every other group's
    message as its leader sent it."""
    actor = load_shipped(checkpoint).actor
    assert isinstance(actor, NumpyActor)
    env = BatchEnv(cfg.env, cfg.risk, batch=episodes, auto_reset=False)
    policy = NumpyPolicy(actor, cfg.budget)
    rows = RowCodec(cfg.env)
    group = int(rows.group_of[uav])
    mates = [int(m) for m in rows.members(group) if m != uav]
    bits = actor.bits if actor.quantise else 32
    obs = env.reset(np.arange(SEED, SEED + episodes))
    per_episode: list[list[Sent]] = [[] for _ in range(episodes)]
    done = np.zeros(episodes, bool)
    t = 0
    while not done.all():
        flat, mask, msgs, avail, ages, vfeat = policy.inputs(env, obs)
        for b in range(episodes):
            stripped = rows.strip(obs.flat[b])
            o = messages.Obs(uav=uav, episode=b, t=t, obs=stripped[uav], mask=mask[b, uav])
            step: Sent = [("obs", keys.obs(RUN, uav), o, "world")]
            for m in mates:
                rep = messages.Report(uav=m, group=group, episode=b, t=t, state=stripped[m])
                step.append(("report", keys.report(RUN, group, m), rep, f"uav-{m}"))
            for g, leader in enumerate(obs.leader[b]):
                if g == group or leader < 0:
                    continue
                raw, _ = actor.leader_message(flat[b, leader])
                msg = messages.GroupMsg.build(group=g, leader=int(leader), episode=b, t=t,
                                              values=raw, bits=bits)  # fmt: skip
                step.append(("msg", keys.group_msg(RUN, g), msg, f"uav-{leader}"))
            per_episode[b].append(step)
        obs, _, done, _ = env.step(np.asarray(actor.act(flat, mask, msgs, avail, ages, vfeat)))
        t += 1
    return per_episode


def drive(uav: Uav, node: Node, steps: list[Payloads], policy: UavPolicy) -> tuple[float, float]:
    """(wall, thread CPU) seconds of Python work per step of ``steps``, the UAV running
    ``policy`` (the CPU is this thread's: what the machine's other load does not add)."""
    uav.policy = policy
    wall = cpu = 0
    for step in steps:
        for tag, key, payload in step:
            if tag == "msg" and not policy.uses_messages:
                continue
            node._hand_off(tag, key, payload)
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        item = node.next(0.1)
        assert item is not None
        uav.handle(*item)
        current, uav.current = uav.current, None
        assert current is not None
        uav.step(current)
        wall += time.perf_counter_ns() - t0
        cpu += time.thread_time_ns() - c0
    return wall / 1e9 / len(steps), cpu / 1e9 / len(steps)


def run(cfg: RunConfig, uav_id: int, arms: dict[str, UavPolicy], runs: list[list[Sent]]
        ) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, int]]:  # fmt: skip
    """Each arm by turns on each run of steps (after a warm-up run of each), each run a new
    episode; per arm the wall and the CPU microseconds per step of every run, and the UAV's
    missed counters."""
    with Router(cfg.bus, port=0) as router:
        bus = dataclasses.replace(cfg.bus, connect=(router.endpoint,))
        cfg = dataclasses.replace(cfg, bus=bus)
        with Node(cfg.bus, f"uav-{uav_id}", budget=cfg.budget) as node:
            first = next(iter(arms.values()))
            uav = Uav(cfg, node, uav_id, first)
            uav.present = set(range(cfg.env.n_uavs))
            uav._presence_changed()
            r, g = cfg.bus.run, uav.group
            node.prepare(keys.act(r, uav_id), "act", 0.0)
            node.prepare(keys.report(r, g, uav_id), "report", 0.0)
            node.prepare(keys.group_msg(r, g), "msg", 0.0)
            per_step: dict[str, list[float]] = {name: [] for name in arms}
            cpu_step: dict[str, list[float]] = {name: [] for name in arms}
            episode = 0
            for i, steps in enumerate([runs[0], *runs]):
                order = list(arms.items())
                for name, policy in order if i % 2 else order[::-1]:  # neither always first
                    episode += 1
                    wall, cpu = drive(uav, node, encode(steps, episode), policy)
                    if i > 0:  # the first round warms up
                        per_step[name].append(round(1e6 * wall, 1))
                        cpu_step[name].append(round(1e6 * cpu, 1))
    counters = {k: uav.counters[k] for k in ("missed_reports", "missed_msgs")}
    return per_step, cpu_step, counters


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--uavs", type=int, default=50)
    p.add_argument("--steps", type=int, default=2000, help="timed steps (after 100 warm-up)")
    p.add_argument("--checkpoint", default=None, help="a shipped actor (models/NAME)")
    p.add_argument("--uav", type=int, default=7, help="the UAV driven (--checkpoint)")
    p.add_argument("--episodes", type=int, default=12, help="episodes of steps (--checkpoint)")
    args = p.parse_args()
    extra = [f'bus.run="{RUN}"', "bus.stats_period_s=0", "swarm.learn=false"]
    result: dict[str, Any] = {"bench": "uav_step"}
    if args.checkpoint is None:
        cfg = scaled_config(args.uavs, extra)
        steps = rule_steps(cfg, args.steps + 100)
        arms = {"nntm": make_uav_policy(cfg, "nntm", None)}
        per_step, cpu_step, missed = run(cfg, 0, arms, [steps[100:]])
        us, cpu = per_step["nntm"][0], cpu_step["nntm"][0]
        print(f"{us:.1f} us of Python work per UAV step, {cpu:.1f} us of CPU ({args.steps}, "
              f"missed {missed})")  # fmt: skip
        result |= {"n_uavs": args.uavs, "steps": args.steps, "us_per_step": us,
                   "cpu_us_per_step": cpu}  # fmt: skip
    else:
        cfg = checkpoint_config(args.checkpoint, extra)
        runs = actor_steps(cfg, args.checkpoint, args.uav, args.episodes)
        T = len(runs[0])
        weights = actor_file(args.checkpoint)
        arms = {
            "nntm": make_uav_policy(cfg, "nntm", None),
            "actor": ActorAdapter(cfg, weights),
            "actor, batched code": BatchedDecision(cfg, weights),
        }
        per_step, cpu_step, missed = run(cfg, args.uav, arms, runs)
        print(f"{args.checkpoint}, uav {args.uav}, {len(runs)} episodes of {T} steps each, "
              "by turns; us of Python work per UAV step, median of the episodes:")  # fmt: skip
        print(f"  {'':22s} {'wall':>8s} {'CPU':>8s}")
        for name in arms:
            print(f"  {name:22s} {float(np.median(per_step[name])):8.1f} "
                  f"{float(np.median(cpu_step[name])):8.1f}")  # fmt: skip
        result |= {
            "checkpoint": args.checkpoint, "uav": args.uav, "episodes": len(runs),
            "us_per_step": {k: round(float(np.median(v)), 1) for k, v in per_step.items()},
            "cpu_us_per_step": {k: round(float(np.median(v)), 1) for k, v in cpu_step.items()},
            "cpu_us_per_step_runs": cpu_step,
        }  # fmt: skip
    result |= {"missed": missed, "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
