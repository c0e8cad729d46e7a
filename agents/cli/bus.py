"""``hamrl bus``: host a router, watch liveliness and stats, or tap a run's traffic."""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import msgpack

from agents.cli import add_bus_args, add_config_args, config_from_args
from bus import keys, messages
from bus.node import Node
from bus.session import Router


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hamrl bus", description=__doc__)
    sub = parser.add_subparsers(dest="action", required=True)
    router = sub.add_parser("router", help="host a Zenoh router on a loopback port")
    router.add_argument(
        "--port", type=int, default=None, help="port (default bus.router_port; 0 = a free one)"
    )
    router.add_argument("--host", default="127.0.0.1", help="address to listen on")
    watch = sub.add_parser("watch", help="print liveliness joins/losses and stats of a run")
    tap = sub.add_parser("tap", help="print every message header of a run (plain msgpack)")
    certs = sub.add_parser(
        "certs",
        help="make a CA and a node certificate for TLS on every link (needs openssl)",
        description="Write ca.pem, ca.key, NAME.pem and NAME.key into DIR and print the config "
        "lines that switch TLS on. Copy DIR to every host (ca.key only where more certificates "
        "are made: --ca DIR signs a new node certificate with an existing CA).",
    )
    certs.add_argument("dir", help="output folder")
    certs.add_argument(
        "--host",
        dest="hosts",
        action="append",
        default=[],
        help="DNS name or IP address the routers are reached by (repeatable; default localhost "
        "and 127.0.0.1, always included)",
    )
    certs.add_argument("--name", default="node", help="file name of the node certificate")
    certs.add_argument("--days", type=int, default=None, help="validity in days (default 825)")
    certs.add_argument("--ca", default=None, metavar="DIR", help="sign with DIR/ca.pem, ca.key")
    certs.add_argument("--mutual", action="store_true", help="print the lines for mutual TLS")
    for p in (router, watch, tap):
        add_config_args(p)
        add_bus_args(p)
        p.add_argument(
            "--seconds", type=float, default=0.0, help="stop after this long (0 = never)"
        )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``hamrl bus`` action until interrupted (or ``--seconds``)."""
    args = _parser().parse_args(argv)
    if args.action == "certs":
        return _certs(args)
    cfg = config_from_args(args).bus
    stop_at = time.monotonic() + args.seconds if args.seconds > 0 else float("inf")
    if args.action == "router":
        # across hosts, routers connect to each other: ``--connect`` names the other routers
        peers = {"connect": {"endpoints": list(cfg.connect)}} if cfg.connect else None
        with Router(cfg, port=args.port, host=args.host, extra=peers) as router:
            print(f"router listening on {router.endpoint}", flush=True)
            while time.monotonic() < stop_at:
                time.sleep(0.2)
        return 0
    with Node(cfg, f"bus-{args.action}") as node:
        if args.action == "watch":
            watcher = node.watch_liveliness()
            stats = node.subscription(keys.all_stats(cfg.run), kind="stats")
            while time.monotonic() < stop_at:
                for event in watcher.poll(timeout=0.2):
                    print(f"{event.kind:<4} {event.role}/{event.id}", flush=True)
                for d in stats.drain():
                    assert isinstance(d.message, messages.Stats)
                    totals: dict[str, int] = {}
                    for key, counters in d.message.per_key.items():
                        if not key.startswith("budget/"):
                            for name, value in counters.items():
                                totals[name] = totals.get(name, 0) + value
                    shown = " ".join(f"{k}={v}" for k, v in totals.items() if v)
                    print(f"stats {d.message.process}: {shown}", flush=True)
        else:
            tap = node.subscription(keys.run_prefix(cfg.run))
            while time.monotonic() < stop_at:
                raw = tap.recv_sample(timeout=0.2)
                if raw is None:
                    continue
                try:
                    data = msgpack.unpackb(raw.payload, raw=False)
                    head = {k: data.get(k) for k in ("kind", "seq", "sender", "ts")}
                except Exception as exc:  # show, never crash, on foreign payloads
                    head = {"error": f"{type(exc).__name__}"}
                print(f"{raw.key} {len(raw.payload)}B {head}", flush=True)
    return 0


def _certs(args: argparse.Namespace) -> int:
    from pathlib import Path

    from bus.tls import CERT_DAYS, DEFAULT_HOSTS, make_certs

    ca = None
    if args.ca:
        ca = (Path(args.ca) / "ca.pem", Path(args.ca) / "ca.key")
    hosts = tuple(dict.fromkeys([*DEFAULT_HOSTS, *args.hosts]))
    files = make_certs(args.dir, hosts=hosts, name=args.name, days=args.days or CERT_DAYS, ca=ca)
    print(f"wrote {files.ca}, {files.cert}, {files.key} (valid for {', '.join(hosts)})")
    print("switch TLS on with, in the [bus] section of the config:")
    for line in files.overrides(args.mutual):
        print("  " + line.removeprefix("bus."))
    print("or: " + " ".join(f"--set '{line}'" for line in files.overrides(args.mutual)))
    print("and tls/HOST:PORT endpoints for --connect and --listen")
    return 0
