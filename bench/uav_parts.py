"""The parts of a UAV step's Python work, each timed alone: codec, budget, rule, row assembly.

Beside each part its floor in the same run: msgpack's own pack/unpack of the same map (what any
Python layer with this wire format pays) and the batched NNTM rule on one row. Each figure is
the best of ``--repeats`` runs of ``--number`` calls (the machine is shared; the best is the
least disturbed). Run it on another checkout with ``PYTHONPATH=<checkout>`` for a before/after
(parts the checkout lacks are left out). Prints a table, writes ``results/bench/uav_parts.csv``
and prints one JSON line.

    .venv/bin/python bench/uav_parts.py
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
import timeit
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.append(str(ROOT))

from bus import codec, keys, messages  # noqa: E402
from bus.budget import Budget  # noqa: E402
from configs.bus import BudgetConfig  # noqa: E402


def parts(uavs: int) -> dict[str, Any]:
    """name -> a zero-argument call doing that part once, for a UAV of a ``uavs``-UAV swarm."""
    sys.path.insert(0, str(ROOT / "bench"))
    from swarm_common import scaled_config

    from agents.local_policy import nntm_local
    from agents.swarm_core import RowCodec
    from sim.env import BatchEnv

    cfg = scaled_config(uavs)
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    flat = env.reset([0]).flat[0].astype(np.float32)  # [N, D]
    rows = RowCodec(cfg.env)
    stripped = rows.strip(flat)
    uav = 1
    group = int(rows.group_of[uav])
    mates = {int(m): stripped[int(m)] for m in rows.mate_ids[uav] if m >= 0}
    report = messages.Report(uav=uav, group=group, episode=0, t=3, state=stripped[uav])
    key = keys.report(cfg.bus.run, group, uav)
    payload = codec.encode(report, seq=7, sender="uav-1", ts=time.time_ns())
    as_map = msgpack.unpackb(payload)
    packer = msgpack.Packer(use_bin_type=True)
    budget = Budget(BudgetConfig(intra_bytes_per_s=1e9, clock="wall"))
    link = keys.link_class(key)
    rule = nntm_local(cfg.env)
    out: dict[str, Any] = {
        "msgpack_pack (floor)": lambda: packer.pack(as_map),
        "msgpack_unpack (floor)": lambda: msgpack.unpackb(payload),
        "encode report": lambda: codec.encode(report, seq=7, sender="uav-1", ts=1),
        "decode report": lambda: codec.decode(payload, key=key),
        "budget admit": lambda: budget.admit("uav-1", link, len(payload) + len(key)),
        "nntm batched, one row": lambda: rule(flat[uav][None], np.array([uav])),
        "assemble row": lambda: rows.assemble(uav, stripped[uav], mates),
    }
    one = getattr(rule, "one", None)
    if one is not None:
        out["nntm one row"] = lambda: one(flat[uav], uav)
    out |= paper_parts()
    return out


def paper_parts() -> dict[str, Any]:
    """A paper-setting UAV's policy work (configs/paper.toml, 10 steps into an episode): the
    shipped ``models/paper-hamrl`` actor on one row, and beside it the local values an actor
    with ``train.value_source = "local"`` adds (``sim.values.local_values``; left out where the
    checkout lacks it), and with ``"reports"`` (every other group's member valued too)."""
    from configs.run import load_config
    from learner.runtime.actor import NumpyActor
    from sim.env import BatchEnv
    from sim.policies import make_policy

    cfg = load_config(ROOT / "configs" / "paper.toml")
    env = BatchEnv(cfg.env, cfg.risk, batch=1)
    obs = env.reset([1_000_000])
    rule = make_policy("nntm", 0)
    for _ in range(10):
        obs, *_ = env.step(rule(env, obs))
    uav = 7
    row, mask = obs.flat[0, uav].astype(np.float32), obs.action_mask[0, uav]
    actor = NumpyActor.load(ROOT / "models" / "paper-hamrl" / "actor.npz")
    msgs = np.zeros((cfg.env.n_groups, actor.msg_dim), np.float32)
    avail = np.ones(cfg.env.n_groups, bool)
    out: dict[str, Any] = {
        "paper actor act, one row": lambda: actor.act(row, mask, msgs, avail),
    }
    try:
        from sim.values.local_values import LocalValues
    except ImportError:
        return out
    local = LocalValues(cfg.env, cfg.risk, clip=100.0, series=env.series)
    ids = np.array([uav])
    out["paper local values, one row"] = lambda: local.rows(row[None], ids, mask[None])
    if not hasattr(local, "reports"):  # checkouts before value_source = "reports"
        return out
    from sim.values.local_values import exact_reports

    rep = LocalValues(cfg.env, cfg.risk, clip=100.0, series=env.series, reports=True)
    fields, has = exact_reports(obs.flat, obs.leader, rep.layout)
    got = fields.reshape(1, cfg.env.n_groups, -1)  # every leader's reports, as received
    out["paper report values, one row"] = lambda: rep.rows(
        row[None], ids, mask[None], msgs=got, avail=has
    )
    return out


def main(argv: list[str] | None = None) -> int:
    """Time every part; the last printed line is one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uavs", type=int, default=50, help="swarm size the rows are cut for")
    parser.add_argument("--number", type=int, default=200, help="calls per timed run")
    parser.add_argument("--repeats", type=int, default=200, help="timed runs; the best is kept")
    parser.add_argument("--out", default=str(ROOT / "results" / "bench"), help="CSV folder")
    args = parser.parse_args(argv)
    table = parts(args.uavs)
    result: dict[str, float] = {}
    for name, call in table.items():
        best = min(timeit.repeat(call, number=args.number, repeat=args.repeats))
        result[name] = round(best / args.number * 1e6, 3)
        print(f"{name:24s} {result[name]:8.2f} us", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "uav_parts.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["part", "us"])
        writer.writerows(result.items())
    print(json.dumps({"bench": "uav_parts", "uavs": args.uavs, "us": result,
                      "code": str(Path(codec.__file__).resolve().parent.parent)}))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
