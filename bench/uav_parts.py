"""The parts of a UAV step's Python work, each timed alone: codec, budget, rule, row assembly.

Beside each part its floor in the same run: msgpack's own pack/unpack of the same map (what any
Python layer with this wire format pays) and the batched NNTM rule on one row. Each figure is
the best of ``--repeats`` runs of ``--number`` calls (the machine is shared; the best is the
least disturbed). Run it on another checkout with ``PYTHONPATH=<checkout>`` for a before/after
(parts the checkout lacks are left out). Prints a table, writes ``results/bench/uav_parts.csv``
and prints one JSON line.

With ``--checkpoint models/NAME`` it also times a UAV's decision with that shipped actor on every
agent's row of ``--episodes`` of its own episodes (its config; the messages as received): the
decision (values + actor, ``ActorAdapter.act``) and its parts (the value inputs, the embedding,
the inter-group attention, the head, the decoding), and beside them the batched code's decision
on the same row (``LocalValues.rows``, ``NumpyActor.act``), interleaved row by row. Per part the
p50 and p99 of wall and thread-CPU time per call; ``results/bench/uav_decision.csv``.

    .venv/bin/python bench/uav_parts.py
    .venv/bin/python bench/uav_parts.py --checkpoint models/paper-hamrl-values --skip-codec
"""

from __future__ import annotations

import argparse
import csv
import gc
import json
import sys
import time
import timeit
from collections.abc import Callable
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


def decision_timings(checkpoint: str, episodes: int) -> dict[str, dict[str, float]]:
    """part -> p50 / p99 of wall and thread-CPU microseconds per call, over every agent's row
    of ``episodes`` episodes of the shipped actor (module docstring)."""
    sys.path.insert(0, str(ROOT / "bench"))
    from decision_rows import BatchedDecision, actor_file, checkpoint_config, episode_rows

    from agents.actor_adapter import ActorAdapter

    cfg = checkpoint_config(checkpoint)
    new = ActorAdapter(cfg, actor_file(checkpoint))
    old = BatchedDecision(cfg, actor_file(checkpoint))
    rows = list(episode_rows(checkpoint, episodes))
    actor, values = new.row_actor, new.row_values
    wall: dict[str, list[int]] = {}
    cpu: dict[str, list[int]] = {}

    def timed(name: str, call: Callable[..., Any], *args: Any) -> Any:
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        got = call(*args)
        t1, c1 = time.perf_counter_ns(), time.thread_time_ns()
        wall.setdefault(name, []).append(t1 - t0)
        cpu.setdefault(name, []).append(c1 - c0)
        return got

    gc.collect()
    gc.freeze()  # as a UAV process runs (agents.runtime.settle_gc)
    for j, r in enumerate(rows):
        avail, held = r.ages >= 0, np.maximum(r.ages, 0)
        args = (r.row, r.uav, r.msgs, r.ages, r.mask)
        pair = [("decision, batched code", old.act), ("decision", new.act)]
        for name, act in pair if j % 2 else pair[::-1]:  # neither always goes first
            timed(name, act, *args)
        vfeat = None
        if values is not None:
            vfeat = timed("value inputs", values, r.row, r.uav, r.mask, r.msgs, avail)
        emb = timed("embedding", actor.embed, r.row)
        att = timed("attention", actor.attend, emb, r.msgs, avail, held)
        _, score = timed("head", actor.head, emb, att)
        logits = timed("decoding: mask", actor.masked, emb, att, score, r.mask, vfeat)
        timed("decoding: choice", actor.decode, logits, att.kinds)
    gc.unfreeze()
    out = {}
    for name in wall:
        w, c = np.asarray(wall[name]) / 1e3, np.asarray(cpu[name]) / 1e3
        out[name] = {
            "p50_us": round(float(np.percentile(w, 50)), 1),
            "p99_us": round(float(np.percentile(w, 99)), 1),
            "cpu_p50_us": round(float(np.percentile(c, 50)), 1),
            "cpu_p99_us": round(float(np.percentile(c, 99)), 1),
            "calls": len(w),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    """Time every part; the last printed line is one JSON object."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--uavs", type=int, default=50, help="swarm size the rows are cut for")
    parser.add_argument("--number", type=int, default=200, help="calls per timed run")
    parser.add_argument("--repeats", type=int, default=200, help="timed runs; the best is kept")
    parser.add_argument("--out", default=str(ROOT / "results" / "bench"), help="CSV folder")
    parser.add_argument(
        "--checkpoint", default=None, help="a shipped actor (models/NAME): time its decision too"
    )
    parser.add_argument("--episodes", type=int, default=2, help="episodes of rows (--checkpoint)")
    parser.add_argument(
        "--skip-codec", action="store_true", help="only the decision (with --checkpoint)"
    )
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"bench": "uav_parts", "uavs": args.uavs}
    if not args.skip_codec:
        table = parts(args.uavs)
        result: dict[str, float] = {}
        for name, call in table.items():
            best = min(timeit.repeat(call, number=args.number, repeat=args.repeats))
            result[name] = round(best / args.number * 1e6, 3)
            print(f"{name:24s} {result[name]:8.2f} us", flush=True)
        with open(out / "uav_parts.csv", "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["part", "us"])
            writer.writerows(result.items())
        summary["us"] = result
    if args.checkpoint:
        timing = decision_timings(args.checkpoint, args.episodes)
        print(f"{args.checkpoint}, {next(iter(timing.values()))['calls']} rows, us per call:")
        print(f"{'part':24s} {'p50':>8s} {'p99':>8s} {'cpu p50':>8s} {'cpu p99':>8s}")
        for name, t in timing.items():
            print(f"{name:24s} {t['p50_us']:8.1f} {t['p99_us']:8.1f} {t['cpu_p50_us']:8.1f} "
                  f"{t['cpu_p99_us']:8.1f}")  # fmt: skip
        with open(out / "uav_decision.csv", "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(["part", *next(iter(timing.values()))])
            writer.writerows([name, *t.values()] for name, t in timing.items())
        summary |= {"checkpoint": args.checkpoint, "decision": timing}
    summary["code"] = str(Path(codec.__file__).resolve().parent.parent)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
