"""Where a UAV process's CPU goes in the running swarm, phase by phase of its step.

Runs ``bench/swarm_rate.py``'s swarm (``--checkpoint models/NAME``: every UAV runs that shipped
actor in its own config; without it the NNTM rule on configs/ci.toml scaled) with a
``sitecustomize`` on the children's ``PYTHONPATH`` that wraps the UAV's own methods with thread-CPU
counters (``time.thread_time``; the product code is not changed): the observation's handling, the
report's put, the wait for the mates' reports (the reports' decoding included), the row's assembly,
the group messages' dequantisation, the leader's message, the wait for the other groups' messages,
the decision (for an actor reading values, its value inputs and their DP within it too) and the
action's put. At its stop every UAV writes its counters and the CPU of each of its threads (the
main one, Zenoh's); the first episode (start-up) is left out. Prints microseconds of CPU per step
per UAV (the mean over the UAVs), writes CSV and one JSON line. ``--no-messages`` and ``--relay``
measure bounds, not the product: the UAVs skip the group-message phase (no leader sends, no one
waits for the others' messages); or the world gathers each step's group messages and sends them to
every UAV as one bundle, which the UAV unpacks into the nine it would have received.

    .venv/bin/python bench/uav_phases.py --checkpoint models/paper-hamrl-values --episodes 4
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

from swarm_rate import run_size, size_config  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

HOOK = r"""
import collections, json, os, sys, time
from pathlib import Path

OUT = os.environ.get("HAMRL_PHASES_OUT")
if OUT and "proc" in sys.argv and "uav" in sys.argv:  # a UAV process only
    from agents import uav as _uav
    from bus import node as _node

    _cpu = time.thread_time
    _T = collections.defaultdict(float)
    _N = collections.Counter()
    _STATE = {"first": None, "skip": True}

    def _timed(name_of):
        def wrap(fn):
            def inner(*a, **k):
                c0 = _cpu()
                try:
                    return fn(*a, **k)
                finally:
                    if not _STATE["skip"]:
                        _T[name_of(a, k)] += _cpu() - c0
            return inner
        return wrap

    U = _uav.Uav
    _step = U.step

    def step(self, obs):
        if _STATE["first"] is None:
            _STATE["first"] = obs.episode
        _STATE["skip"] = obs.episode == _STATE["first"]  # the first episode is the warm-up
        c0 = _cpu()
        _step(self, obs)
        if not _STATE["skip"]:
            _T["step"] += _cpu() - c0
            _N["steps"] += 1

    U.step = step
    U._wait = _timed(lambda a, k: "wait " + a[2])(U._wait)
    U._receive = _timed(lambda a, k: "dequantise messages")(U._receive)
    U._lead = _timed(lambda a, k: "leader's message")(U._lead)
    _handle = U.handle

    def handle(self, tag, key, payload):
        if tag == "obs":
            c0 = _cpu()
            _handle(self, tag, key, payload)
            if not _STATE["skip"]:
                _T["observation"] += _cpu() - c0
        else:
            _handle(self, tag, key, payload)

    U.handle = handle
    _publish = _node.Node.publish
    _node.Node.publish = _timed(lambda a, k: "put " + a[2].kind)(_publish)

    _run = U.run

    def run(self):
        policy = type(self.policy)
        if hasattr(policy, "act") and not getattr(policy, "_timed", False):
            policy.act = _timed(lambda a, k: "decision")(policy.act)
            if hasattr(policy, "logits"):
                policy.logits = _timed(lambda a, k: "decision")(policy.logits)
            policy._timed = True
            values = getattr(self.policy, "row_values", None)
            if values is not None:  # the decision's value inputs, and their DP within them
                from sim.values import row_values as _rv

                kind = type(values)
                kind.__call__ = _timed(lambda a, k: "decision: value inputs")(kind.__call__)
                dp = _timed(lambda a, k: "decision: their DP")
                _rv.shared_risk_values = dp(_rv.shared_risk_values)
        rows = type(self.rows)
        rows.assemble = _timed(lambda a, k: "assemble")(rows.assemble)
        t0 = {}
        for task in Path("/proc/self/task").glob("*"):
            t0[task.name] = _thread_cpu(task)
        try:
            _run(self)
        finally:
            threads = collections.defaultdict(float)
            for task in Path("/proc/self/task").glob("*"):
                try:
                    name = (task / "comm").read_text().strip().rstrip("0123456789-") or "?"
                except OSError:
                    continue
                threads[name] += _thread_cpu(task) - t0.get(task.name, 0.0)
            Path(OUT, f"uav-{self.uav}.json").write_text(json.dumps(
                {"uav": self.uav, "steps": _N["steps"], "phases": dict(_T),
                 "threads": dict(threads)}))

    def _thread_cpu(task):
        try:
            stat = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            return 0.0
        return (int(stat[11]) + int(stat[12])) / os.sysconf("SC_CLK_TCK")

    U.run = run
    if os.environ.get("HAMRL_PHASES_NO_MESSAGES"):  # the bound: no message phase at all
        from agents.actor_adapter import ActorAdapter

        ActorAdapter.uses_messages = property(lambda self: False)
    if os.environ.get("HAMRL_PHASES_RELAY"):  # the nine group messages as one delivery
        import msgpack
        from bus import keys as _keys

        _subscribe = _node.Node.subscribe

        def subscribe(self, key, tag, *, remote_only=False):
            if tag != "msg":
                return _subscribe(self, key, tag, remote_only=remote_only)
            if not getattr(self, "_relay", False):  # one subscription: the world's bundle
                self._relay = True
                run = key.split("/")[2]
                _subscribe(self, _keys.base(run) + "/relay/msgs", "bundle")

        _node.Node.subscribe = subscribe
        _uav_handle = U.handle

        def handle_bundle(self, tag, key, payload):
            if tag != "bundle":
                return _uav_handle(self, tag, key, payload)
            for k, p in msgpack.unpackb(payload):
                if k != self.msg_key:  # its own group's message it keeps as it is sent
                    _uav_handle(self, "msg", k, p)

        U.handle = handle_bundle

if OUT and os.environ.get("HAMRL_PHASES_RELAY") and "proc" in sys.argv and "world" in sys.argv:
    import msgpack
    from agents import world as _world
    from bus import codec as _codec, keys as _keys

    _run = _world.World.run
    _handle = _world.World.handle

    def run(self):
        self._bundles = {}
        self._relay_pub = self.node.session.declare_publisher(
            _keys.base(self.run_id) + "/relay/msgs")
        return _run(self)

    def handle(self, tag, key, payload):
        if tag == "msg":  # gather a step's messages; all groups in: one bundle to every UAV
            try:
                m = _codec.decode(payload, key=key)
            except Exception:
                m = None
            if m is not None:
                got = self._bundles.setdefault((m.episode, m.t), {})
                got[m.group] = (key, payload)
                if len(got) == self.M:
                    self._relay_pub.put(msgpack.packb(list(got.values())))
                    for old in [k for k in self._bundles if k <= (m.episode, m.t)]:
                        del self._bundles[old]
        return _handle(self, tag, key, payload)

    _world.World.run = run
    _world.World.handle = handle
"""

# the order the table prints the phases in (a step's own order)
ORDER = (
    "observation", "put report", "wait report", "assemble", "dequantise messages",
    "leader's message", "wait msg", "decision", "decision: value inputs", "decision: their DP",
    "put act",
)  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", type=int, default=50, help="UAV processes")
    p.add_argument("--checkpoint", default=None, help="a shipped actor (models/NAME)")
    p.add_argument("--episodes", type=int, default=4, help="episodes (the first is warm-up)")
    p.add_argument(
        "--no-messages",
        action="store_true",
        help="a bound, not the product: the actor's UAVs skip the group-message phase (no leader"
        " sends, no one waits; every message reads as missing, so the actions differ)",
    )
    p.add_argument(
        "--relay",
        action="store_true",
        help="a bound, not the product: the world gathers each step's group messages and sends"
        " them to every UAV as one bundle (one delivery, not nine)",
    )
    p.add_argument("--out", default=str(ROOT / "results" / "bench" / "uav_phases.csv"))
    args = p.parse_args()
    if args.episodes < 2:
        raise SystemExit(f"--episodes {args.episodes}: at least 2 (the first is warm-up)")
    cfg = size_config(args.sizes, args.episodes, None, None, args.checkpoint)
    with tempfile.TemporaryDirectory(prefix="uav-phases-") as tmp:
        hook, out = Path(tmp, "hook"), Path(tmp, "out")
        hook.mkdir()
        out.mkdir()
        (hook / "sitecustomize.py").write_text(HOOK)
        old = os.environ.get("PYTHONPATH")
        os.environ["PYTHONPATH"] = os.pathsep.join([str(hook), *([old] if old else [])])
        os.environ["HAMRL_PHASES_OUT"] = str(out)
        if args.no_messages:
            os.environ["HAMRL_PHASES_NO_MESSAGES"] = "1"
        if args.relay:
            os.environ["HAMRL_PHASES_RELAY"] = "1"
        try:
            swarm = run_size(cfg, args.checkpoint)
        finally:
            os.environ.pop("HAMRL_PHASES_OUT")
            os.environ.pop("HAMRL_PHASES_NO_MESSAGES", None)
            os.environ.pop("HAMRL_PHASES_RELAY", None)
            if old is None:
                os.environ.pop("PYTHONPATH")
            else:
                os.environ["PYTHONPATH"] = old
        per_uav = [json.loads(f.read_text()) for f in sorted(out.glob("uav-*.json"))]
    if len(per_uav) < args.sizes:
        raise SystemExit(f"only {len(per_uav)} of {args.sizes} UAVs wrote their counters")
    steps = sum(u["steps"] for u in per_uav)
    names = list(ORDER) + sorted({n for u in per_uav for n in u["phases"]} - {*ORDER, "step"})
    us = {n: 1e6 * sum(u["phases"].get(n, 0.0) for u in per_uav) / max(steps, 1) for n in names}
    step_us = 1e6 * sum(u["phases"].get("step", 0.0) for u in per_uav) / max(steps, 1)
    threads: dict[str, float] = {}
    for u in per_uav:
        for name, cpu in u["threads"].items():
            threads[name] = threads.get(name, 0.0) + cpu
    # the threads' CPU is over the whole run, warm-up included: per step of every episode
    all_steps = cfg.env.horizon * args.episodes * len(per_uav)
    thread_us = {n: 1e6 * v / all_steps for n, v in sorted(threads.items(), key=lambda x: -x[1])}
    bound = " without the message phase" if args.no_messages else ""
    bound += " with the messages relayed as one" if args.relay else ""
    print(f"{args.sizes} UAVs, {args.checkpoint or 'nntm'}{bound}: {swarm['steps_per_s']} steps/s, "
          f"{swarm['uav_cpu_ms_per_step'] * 1000:.0f} us of UAV CPU per step; per UAV per step "
          "(thread CPU, us):")  # fmt: skip
    for n in names:
        print(f"  {n:22s} {us[n]:8.1f}")
    print(f"  {'step (all of it)':22s} {step_us:8.1f}")
    print("  by thread, whole run: " + ", ".join(f"{n} {v:.1f}" for n, v in thread_us.items()))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["part", "us_per_step"])
        w.writerows([[n, round(us[n], 1)] for n in names])
        w.writerow(["step", round(step_us, 1)])
        w.writerows([[f"thread:{n}", round(v, 1)] for n, v in thread_us.items()])
    print(json.dumps({"bench": "uav_phases", "checkpoint": args.checkpoint,
                      "no_messages": args.no_messages, "swarm": swarm,
                      "us_per_step": {n: round(v, 1) for n, v in us.items()},
                      "step_us": round(step_us, 1), "thread_us": thread_us,
                      "csv": args.out}))  # fmt: skip


if __name__ == "__main__":
    main()
