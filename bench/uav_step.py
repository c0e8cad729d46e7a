"""The Python work of one UAV step, without Zenoh's delivery: what the bus machinery costs beside.

Drives ``agents.uav.Uav`` in this process from pre-encoded payloads: per step, the observation
and the four mates' reports are handed to the node's inbox as its Zenoh callbacks would, then the
UAV decodes them, puts its report, assembles its row, runs the NNTM rule and puts its action (to a
router with no subscribers). configs/ci.toml scaled to ``--uavs`` as in ``bench/swarm_rate.py``.
Prints microseconds per step and one JSON line.

    .venv/bin/python bench/uav_step.py --steps 2000
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

from swarm_common import scaled_config  # noqa: E402

from agents.swarm_core import RowCodec  # noqa: E402
from agents.uav import Uav, make_uav_policy  # noqa: E402
from bus import codec, keys, messages  # noqa: E402
from bus.node import Node  # noqa: E402
from bus.session import Router  # noqa: E402
from sim.env import BatchEnv  # noqa: E402

RUN = "uavstep"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--uavs", type=int, default=50)
    p.add_argument("--steps", type=int, default=2000, help="timed steps (after 100 warm-up)")
    args = p.parse_args()
    n = args.uavs
    cfg = scaled_config(n, [f'bus.run="{RUN}"', "bus.stats_period_s=0"])
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    obs = env.reset(0)
    rows = RowCodec(cfg.env)
    stripped, mask = rows.strip(obs.flat[0]), obs.action_mask[0]
    mates = [int(m) for m in rows.members(0)]
    total = args.steps + 100
    pre = []
    for t in range(total):  # what the world and the mates would send at step t
        o = messages.Obs(uav=0, episode=0, t=t, obs=stripped[0], mask=mask[0])
        reports = [
            (keys.report(RUN, 0, m), codec.encode(
                messages.Report(uav=m, group=0, episode=0, t=t, state=stripped[m]),
                seq=t, sender=f"uav-{m}", ts=time.time_ns()))
            for m in mates if m != 0
        ]  # fmt: skip
        pre.append((codec.encode(o, seq=t, sender="world", ts=time.time_ns()), reports))
    with Router(cfg.bus, port=0) as router:
        bus = dataclasses.replace(cfg.bus, connect=(router.endpoint,))
        cfg = dataclasses.replace(cfg, bus=bus)
        with Node(cfg.bus, "uav-0", budget=cfg.budget) as node:
            uav = Uav(cfg, node, 0, make_uav_policy(cfg, "nntm", None))
            uav.present = set(mates)
            uav._presence_changed()
            node.prepare(keys.act(RUN, 0), "act", 0.0)
            node.prepare(keys.report(RUN, 0, 0), "report", 0.0)
            key_obs = keys.obs(RUN, 0)

            def run(lo: int, hi: int) -> None:
                for t in range(lo, hi):
                    payload, reports = pre[t]
                    node._hand_off("obs", key_obs, payload)
                    for key, rep in reports:
                        node._hand_off("report", key, rep)
                    item = node.next(0.1)
                    assert item is not None
                    uav.handle(*item)
                    current, uav.current = uav.current, None
                    assert current is not None
                    uav.step(current)

            run(0, 100)
            t0 = time.perf_counter()
            run(100, total)
            per_step = (time.perf_counter() - t0) / args.steps
    missed = uav.counters["missed_reports"]
    print(f"{1e6 * per_step:.1f} us of Python work per UAV step ({args.steps}, missed {missed})")
    print(json.dumps({"bench": "uav_step", "n_uavs": n, "steps": args.steps,
                      "us_per_step": round(1e6 * per_step, 1), "missed_reports": missed,
                      "time": time.strftime("%Y-%m-%dT%H:%M:%S")}))  # fmt: skip


if __name__ == "__main__":
    main()
