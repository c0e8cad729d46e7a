"""``hamrl replay``: info, play, recover, export, verify and train on MCAP recordings."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from agents.cli import add_bus_args, add_config_args, config_from_args

VERBS = ("info", "play", "recover", "export", "verify", "train")


def build_parser() -> argparse.ArgumentParser:
    """The ``hamrl replay`` parser with one sub-parser per verb."""
    p = argparse.ArgumentParser(prog="hamrl replay", description=__doc__)
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")

    info = sub.add_parser("info", help="duration, topics, rates, bandwidth, ages, losses")
    info.add_argument("file", metavar="FILE.mcap")
    info.add_argument("--json", action="store_true", help="print the report as JSON")
    info.add_argument("--bin", type=float, default=1.0, metavar="S", help="bandwidth bin seconds")

    play = sub.add_parser("play", help="republish onto a bus with the recorded timing")
    play.add_argument("file", metavar="FILE.mcap")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    play.add_argument("--loop", action="store_true", help="start over at the end")
    play.add_argument("--topics", nargs="+", default=[], metavar="KEYEXPR")
    play.add_argument("--regex", default=None)
    play.add_argument("--exclude", default=None)
    play.add_argument("--start-offset", type=float, default=0.0, metavar="S")
    play.add_argument("--until", type=float, default=None, metavar="S")
    play.add_argument(
        "--paused",
        action="store_true",
        help="start paused; space (on a terminal) or SIGUSR1 resumes",
    )
    play.add_argument("--json", action="store_true", help="print the final counts as JSON")
    add_config_args(play)
    add_bus_args(play)  # --run here is the run id to publish under (default: as recorded)

    rec = sub.add_parser("recover", help="rebuild a readable, indexed file from a truncated one")
    rec.add_argument("input", metavar="IN.mcap")
    rec.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    rec.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    rec.add_argument("--json", action="store_true")

    exp = sub.add_parser("export", help="tables (parquet, csv) or a JSON MCAP copy (Foxglove)")
    exp.add_argument("file", metavar="FILE.mcap")
    exp.add_argument("--to", required=True, choices=["parquet", "csv", "json-mcap"])
    exp.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT",
        help="a directory for parquet/csv, a file for json-mcap",
    )
    exp.add_argument("--bin", type=float, default=1.0, metavar="S", help="bandwidth bin seconds")
    exp.add_argument("--json", action="store_true")

    ver = sub.add_parser("verify", help="re-simulate recorded actions; rewards/metrics must match")
    ver.add_argument("files", nargs="+", metavar="FILE.mcap")
    ver.add_argument("--strict-obs", action="store_true", help="observation differences fail too")
    ver.add_argument("--json", action="store_true")

    tr = sub.add_parser(
        "train",
        help="learn a policy from recordings alone; save it as a model folder; evaluate it"
        " beside the recordings' behaviours",
        description="Learn an actor from the step records of FILE... (their own config unless"
        " --config), select it on the validation seeds, write DIR (actor.npz, config.toml,"
        " train.json: what hamrl eval and hamrl launch --checkpoint take) and print its paired"
        " evaluation on held-out seeds beside each recording's behaviour, NNTM and random, with"
        " the normalised score 100 (R - R_random) / (R_behaviour - R_random).",
    )
    tr.add_argument("files", nargs="+", metavar="FILE.mcap")
    tr.add_argument("--algo", default="hamrl", help="the hybrid to learn: hamrl | hama | ...")
    tr.add_argument(
        "--method",
        choices=("bc", "awbc", "maddpg"),
        default=None,
        help="bc (behaviour cloning) | awbc (advantage-weighted cloning, the default) | maddpg"
        " (the off-policy actor-critic update on the logged joint actions)",
    )
    tr.add_argument(
        "--init", default=None, metavar="DIR", help="start from this actor (models/NAME, a run)"
    )
    tr.add_argument("--out", default=None, metavar="DIR", help="the model folder to write")
    tr.add_argument("--no-progress", action="store_true", help="no progress bars")
    tr.add_argument("--json", action="store_true")
    add_config_args(tr)
    return p


def _emit(data: dict[str, Any], as_json: bool, text: str) -> None:
    print(json.dumps(data, default=str) if as_json else text)


def _info(args: argparse.Namespace) -> int:
    from replay.info import render, summarise

    report = summarise(args.file, bin_s=args.bin, progress=sys.stderr.isatty())
    _emit(report, args.json, render(report))
    return 0


def _play(args: argparse.Namespace) -> int:
    from bus.session import open_session
    from replay.player import Player, PlayOptions, keyboard_controls
    from replay.topics import TopicFilter

    run = args.run
    args.run = None  # the session's config must not require the target run
    cfg = config_from_args(args)
    options = PlayOptions(
        rate=args.rate, loop=args.loop,
        topics=TopicFilter.from_args(args.topics, args.regex, args.exclude),
        start_offset_s=args.start_offset, until_s=args.until, paused=args.paused, run=run,
    )  # fmt: skip
    with open_session(cfg.bus) as session:
        player = Player(session, args.file, options)
        try:
            with keyboard_controls(player):
                counts = player.play(progress=sys.stderr.isatty())
        except KeyboardInterrupt:
            player.stop()
            counts = player.counts
    data = {
        "published": counts.published,
        "skipped": counts.skipped,
        "loops": counts.loops,
        "max_late_ms": round(counts.max_late_ms, 3),
    }
    _emit(
        data,
        args.json,
        f"published {counts.published} messages ({counts.loops} pass(es), "
        f"{counts.skipped} skipped, at most {counts.max_late_ms:.1f} ms late)",
    )
    return 0


def _recover(args: argparse.Namespace) -> int:
    import dataclasses

    from replay.recover import recover

    report = recover(
        args.input, args.output, compression=args.compression, progress=sys.stderr.isatty()
    )
    _emit(dataclasses.asdict(report), args.json, report.line())
    return 0


def _export(args: argparse.Namespace) -> int:
    from replay.export import export

    result = export(args.file, args.to, args.output, bin_s=args.bin, progress=sys.stderr.isatty())
    _emit(
        result,
        args.json,
        f"exported {args.file} to {result['output']} ({args.to}): "
        f"{result.get('rows', result.get('messages'))}",
    )
    return 0


def _verify(args: argparse.Namespace) -> int:
    import dataclasses

    from replay.verify import verify

    report = verify(args.files, strict_obs=args.strict_obs)
    data = {**dataclasses.asdict(report), "ok": report.ok}
    _emit(data, args.json, report.line())
    return 0 if report.ok else 1


def _train(args: argparse.Namespace) -> int:
    import shlex

    from learner.actor_settings import adopt_actor_settings
    from learner.offline import fit, offline_config
    from learner.offline_eval import label_rows
    from replay.episodes import Dataset

    data = Dataset.load(args.files)
    over = list(args.overrides) + [f'train.algo="{args.algo}"']
    if args.method:
        over.append(f'offline.method="{args.method}"')
    args.overrides = over
    cfg = config_from_args(args) if args.config else offline_config(data, over)
    if args.init:
        cfg, _ = adopt_actor_settings(cfg, args.init, [o.split("=", 1)[0] for o in over])
    command = "hamrl replay " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    record = fit(data, cfg, init=args.init, out=args.out, progress=not args.no_progress,
                 command=command)  # fmt: skip
    record.pop("history", None)
    text = "\n".join(label_rows(record)) + (f"\nwrote {args.out}" if args.out else "")
    _emit(record, args.json, text)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch ``hamrl replay VERB ...``."""
    args = build_parser().parse_args(argv)
    handler = {
        "info": _info,
        "play": _play,
        "recover": _recover,
        "export": _export,
        "verify": _verify,
        "train": _train,
    }[args.verb]
    return handler(args)
