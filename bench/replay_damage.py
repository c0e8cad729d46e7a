"""What a damaged recording keeps: recover and verify on damaged copies of one recording.

Prints figures, writes results/bench/replay_damage.csv; the last line is JSON.

Cases, each a copy of RECORDING with its damage, run through the CLI as a user would
(``hamrl replay info F --json``, ``hamrl replay recover F -o G --json``, ``hamrl replay verify G
--json``), then G read by the official ``mcap`` library:

1. chunk: ``--flips`` random bytes inside one early chunk's compressed records (``--chunk``, its
   length field and every other byte intact). Expected: recover keeps exactly the file's messages
   minus that chunk's (the chunk index's count).
2. overwrite-i: ``--trials`` random ``--span``-byte overwrites anywhere in the file (seeded).
   Expected: every chunk the span does not touch is kept; every episode none of whose step
   records lies in a touched chunk re-simulates exactly.

What each chunk holds (its messages, the episodes of its step records) comes from the original
file read with the ``mcap`` library, not with this project's reader.
"""

from __future__ import annotations

import argparse
import csv
import json
import random
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader, breakup_chunk

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bus import codec, keys, messages  # noqa: E402

CSV = ROOT / "results" / "bench" / "replay_damage.csv"


def _chunks(path: Path) -> list[dict[str, Any]]:
    """Each chunk of the original: byte range, message count, episodes of its step records."""
    out = []
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        if summary is None or not summary.chunk_indexes:
            raise SystemExit(f"{path} has no chunk index: use a complete recording")
        for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(index.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            assert isinstance(chunk, Chunk)
            episodes: set[tuple[str, int]] = set()
            count = 0
            for record in breakup_chunk(chunk):
                if type(record).__name__ != "Message":
                    continue
                count += 1
                topic = summary.channels[record.channel_id].topic  # type: ignore[attr-defined]
                if keys.is_step(topic):
                    step = codec.decode(record.data, key=topic)  # type: ignore[attr-defined]
                    assert isinstance(step, messages.Step)
                    episodes.add((step.run, step.episode))
            start = index.chunk_start_offset
            out.append(
                {"start": start, "end": start + index.chunk_length, "messages": count,
                 "episodes": episodes}
            )  # fmt: skip
    return out


def _cli(*args: str) -> tuple[int, dict[str, Any] | None, str]:
    """``hamrl ARGS --json``: exit status, the JSON it printed (None if none), stderr's tail."""
    done = subprocess.run(
        [sys.executable, "-m", "agents.cli", *args, "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    data = json.loads(lines[-1]) if lines else None
    return done.returncode, data, done.stderr[-400:]


def _outside_reader_count(path: Path) -> int | str:
    """Messages the ``mcap`` library reads from ``path`` (its error text where it cannot)."""
    try:
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages())
    except Exception as exc:  # a file the library rejects is reported, not raised
        return f"error: {exc}"


def _case(
    name: str,
    raw: bytes,
    lo: int,
    hi: int,
    chunks: list[dict[str, Any]],
    episodes: set[tuple[str, int]],
    work: Path,
    keep: Path | None,
) -> dict[str, Any]:
    """Run info, recover and verify on the damaged copy ``raw`` (damage at bytes lo..hi)."""
    damaged, fixed = work / f"{name}.mcap", work / f"{name}.fixed.mcap"
    damaged.write_bytes(raw)
    total = sum(c["messages"] for c in chunks)
    touched = [c for c in chunks if c["start"] < hi and lo < c["end"]]
    untouched = total - sum(c["messages"] for c in touched)
    hit = set().union(*(c["episodes"] for c in touched)) if touched else set()
    rc_info, info, err_info = _cli("replay", "info", str(damaged))
    rc_rec, rec, err_rec = _cli("replay", "recover", str(damaged), "-o", str(fixed))
    rc_ver, ver, err_ver = _cli("replay", "verify", str(fixed))
    loss = (info or {}).get("loss", {})
    kept = (rec or {}).get("kept", 0)
    verified = (ver or {}).get("episodes", 0)
    not_whole = {(u["run"], u["episode"]) for u in (ver or {}).get("unreadable", [])}
    row = {
        "case": name,
        "damage_from": lo,
        "damage_bytes": hi - lo,
        "chunks_touched": len(touched),
        "messages": total,
        "kept": kept,
        "kept_pct": round(100 * kept / total, 3),
        "untouched_messages": untouched,
        "untouched_all_kept": kept >= untouched,
        "lost_reported": loss.get("messages_lost"),
        "lost_exact": loss.get("messages_lost_exact"),
        "lost_reported_matches": loss.get("messages_lost") == total - kept,
        "tail": loss.get("tail", ""),
        "episodes": len(episodes),
        "episodes_touched": len(hit),
        "episodes_verified": verified,
        "episodes_not_whole": len(not_whole),
        "not_whole_were_touched": not_whole <= hit,
        "untouched_episodes_verified": verified >= len(episodes - hit),
        "mismatches": (ver or {}).get("mismatch_count"),
        "verify_ok": rc_ver == 0,
        "mcap_library_reads": _outside_reader_count(fixed) if rec else "no file",
        "errors": " | ".join(
            e.strip().splitlines()[-1]
            for rc, e in ((rc_info, err_info), (rc_rec, err_rec), (rc_ver, err_ver))
            if rc not in (0, 1) and e.strip()
        ),
    }
    if keep is None:
        damaged.unlink()
        fixed.unlink(missing_ok=True)
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording", type=Path, help="a complete recording (hamrl launch ... --out R)")
    p.add_argument("--trials", type=int, default=20, help="random overwrites")
    p.add_argument("--span", type=int, default=4096, help="bytes per overwrite")
    p.add_argument(
        "--chunk",
        type=int,
        default=None,
        help="which chunk (in file order) to damage (default: the first of 100 messages or more)",
    )
    p.add_argument("--flips", type=int, default=50, help="random bytes written into that chunk")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--csv", type=Path, default=CSV)
    p.add_argument(
        "--keep",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep the damaged and recovered copies",
    )
    args = p.parse_args()
    raw = args.recording.read_bytes()
    chunks = _chunks(args.recording)
    episodes: set[tuple[str, int]] = set().union(*(c["episodes"] for c in chunks))
    rng = random.Random(args.seed)
    rows = []
    with tempfile.TemporaryDirectory(prefix="replay-damage-") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.chunk is None:
            args.chunk = next((i for i, c in enumerate(chunks) if c["messages"] >= 100), 0)
        chunk = chunks[args.chunk]
        # the records start after the chunk's fixed fields; its length field stays intact
        name_len = int.from_bytes(raw[chunk["start"] + 37 : chunk["start"] + 41], "little")
        first = chunk["start"] + 41 + name_len + 8
        data = bytearray(raw)
        for _ in range(args.flips):
            data[rng.randrange(first, chunk["end"])] = rng.randrange(256)
        rows.append(
            _case("chunk", bytes(data), first, chunk["end"], chunks, episodes, work, args.keep)
        )
        for i in range(args.trials):
            at = rng.randrange(0, len(raw) - args.span + 1)
            data = bytearray(raw)
            data[at : at + args.span] = rng.randbytes(args.span)
            rows.append(
                _case(
                    f"overwrite-{i}",
                    bytes(data),
                    at,
                    at + args.span,
                    chunks,
                    episodes,
                    work,
                    args.keep,
                )  # fmt: skip
            )
            print(_line(rows[-1]), flush=True)
    print(_line(rows[0]))
    args.csv.parent.mkdir(parents=True, exist_ok=True)
    with open(args.csv, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    overwrites = rows[1:]
    result = {
        "recording": str(args.recording),
        "messages": rows[0]["messages"],
        "chunks": len(chunks),
        "episodes": len(episodes),
        "chunk_case_kept": rows[0]["kept"],
        "chunk_case_expected": rows[0]["untouched_messages"],
        "chunk_case_exact": rows[0]["kept"] == rows[0]["untouched_messages"],
        "overwrite_trials": len(overwrites),
        "overwrite_min_kept_pct": min((r["kept_pct"] for r in overwrites), default=None),
        "overwrite_trials_kept_95pct": sum(r["kept_pct"] >= 95 for r in overwrites),
        "overwrite_trials_all_untouched_kept": sum(r["untouched_all_kept"] for r in overwrites),
        "overwrite_trials_untouched_episodes_verified": sum(
            r["untouched_episodes_verified"] and r["mismatches"] == 0 for r in overwrites
        ),
        "trials_with_errors": sum(bool(r["errors"]) for r in rows),
        "csv": str(args.csv),
    }
    print(
        f"one chunk ({args.flips} bytes flipped in chunk {args.chunk}): kept {rows[0]['kept']} "
        f"of {rows[0]['messages']}, expected {rows[0]['untouched_messages']} "
        f"({'exact' if result['chunk_case_exact'] else 'NOT exact'}); "
        f"{args.trials} random {args.span}-byte overwrites: kept >= 95% in "
        f"{result['overwrite_trials_kept_95pct']}, every untouched chunk kept in "
        f"{result['overwrite_trials_all_untouched_kept']}, every untouched episode verified in "
        f"{result['overwrite_trials_untouched_episodes_verified']} (min kept "
        f"{result['overwrite_min_kept_pct']}%)"
    )
    print(json.dumps(result))
    return 0


def _line(row: dict[str, Any]) -> str:
    return (
        f"{row['case']:>13}: bytes {row['damage_from']}+{row['damage_bytes']}, "
        f"{row['chunks_touched']} chunk(s) touched; kept {row['kept']} of {row['messages']} "
        f"({row['kept_pct']}%), untouched {row['untouched_messages']}; lost reported "
        f"{row['lost_reported']} (exact {row['lost_exact']}); episodes verified "
        f"{row['episodes_verified']} of {row['episodes']}, {row['episodes_touched']} touched, "
        f"{row['episodes_not_whole']} not whole; mismatches {row['mismatches']}; "
        f"mcap library reads {row['mcap_library_reads']}"
        + (f"; ERRORS {row['errors']}" if row["errors"] else "")
    )


if __name__ == "__main__":
    sys.exit(main())
