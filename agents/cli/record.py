"""``hamrl record``: record a run's traffic (or chosen topics) from the bus to MCAP."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence

from agents.cli import add_bus_args, add_config_args, config_from_args
from configs.record import COMPRESSIONS


def build_parser() -> argparse.ArgumentParser:
    """The ``hamrl record`` argument parser."""
    p = argparse.ArgumentParser(
        prog="hamrl record",
        description="Record hamrl/v1/<run>/** (or chosen topics) to MCAP until Ctrl-C/SIGTERM.",
    )
    p.add_argument("-o", "--output", required=True, metavar="FILE.mcap", help="output file")
    p.add_argument(
        "--topics",
        nargs="+",
        default=[],
        metavar="KEYEXPR",
        help="only these key expressions (world/step = hamrl/v1/*/world/step)",
    )
    p.add_argument("--regex", default=None, help="only keys matching this regular expression")
    p.add_argument("--exclude", default=None, help="drop keys matching this regular expression")
    p.add_argument(
        "--compression",
        choices=COMPRESSIONS,
        default=None,
        help="chunk compression (default: record.compression)",
    )
    p.add_argument("--chunk-size", type=int, default=None, metavar="BYTES")
    p.add_argument(
        "--flush-interval",
        type=float,
        default=None,
        metavar="S",
        help="close the open chunk at least this often; bounds a kill's loss",
    )
    p.add_argument("--queue-size", type=int, default=None, metavar="N")
    p.add_argument(
        "--split-size",
        type=int,
        default=None,
        metavar="BYTES",
        help="start a new file after this many bytes (FILE_0000.mcap, ...)",
    )
    p.add_argument(
        "--split-duration",
        type=float,
        default=None,
        metavar="S",
        help="start a new file after this many seconds",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after this many seconds (0 = until interrupted)",
    )
    p.add_argument(
        "--ready-file",
        default=None,
        metavar="PATH",
        help="write this file once subscribed (for launchers and tests)",
    )
    p.add_argument("--json", action="store_true", help="print the final counts as JSON")
    p.add_argument(
        "--behaviour",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="what chooses the recorded actions, written as the hamrl.behaviour metadata"
        " (policy=NAME, weights=FILE, sha256=HEX; repeatable; hamrl launch passes them)",
    )
    add_config_args(p)
    add_bus_args(p)
    return p


_FLAGS = {
    "compression": "compression",
    "chunk_size": "chunk_size",
    "flush_interval": "flush_interval_s",
    "queue_size": "queue_size",
    "split_size": "split_bytes",
    "split_duration": "split_seconds",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, record, print the counts; 0 on a clean stop, 1 if messages could not be written."""
    from replay.process import run_recorder
    from replay.topics import TopicFilter

    args = build_parser().parse_args(argv)
    for flag, field in _FLAGS.items():
        value = getattr(args, flag)
        if value is not None:
            text = json.dumps(value)
            args.overrides.append(f"record.{field}={text}")
    cfg = config_from_args(args)
    topics = TopicFilter.from_args(args.topics, args.regex, args.exclude)
    behaviour = {}
    for item in args.behaviour:
        key, sep, value = item.partition("=")
        if not sep or not key:
            print(f"hamrl record: error: --behaviour {item!r}: expected KEY=VALUE", file=sys.stderr)
            return 2
        behaviour[key] = value
    counts = run_recorder(
        cfg,
        args.output,
        topics=topics,
        duration_s=args.duration,
        ready_file=args.ready_file,
        behaviour=behaviour,
    )
    if args.json:
        print(json.dumps({"output": args.output, **dataclasses.asdict(counts)}))
    else:
        print(
            f"recorded {counts.written} messages to {args.output}: received {counts.received}, "
            f"dropped {counts.dropped} (queue full), unparsed headers {counts.unparsed_headers}"
            + (f", unwritten {counts.unwritten} (a write failed)" if counts.unwritten else "")
        )
    sys.stdout.flush()
    return 1 if counts.unwritten else 0
