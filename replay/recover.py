"""Rebuild a readable, indexed MCAP file from a cut or damaged one (``replay recover``).

Every message the reader can prove intact is copied; the report and the ``hamrl.recovery``
metadata of the new file say what was lost: chunks, messages, topics and log-time ranges of
damage inside the file, and for a cut file whether everything the recorder had flushed is there.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer
from tqdm import tqdm

from replay.errors import ReplayError
from replay.info import RECORDER_META
from replay.reader import McapLog
from replay.sink import STATS_TOPIC

COMPRESSIONS = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecoveryReport:
    """What ``recover`` kept and what it knows was lost."""

    source: str
    output: str
    kept: int
    """Messages copied (bus messages and recorder stats)."""
    bus_messages: int
    """Of which on bus keys (the recorder's stats channel excluded)."""
    was_complete: bool
    damage: str | None
    """Why the first unreadable span could not be read (None for a complete file)."""
    unread_bytes: int
    messages_in_source: int | None
    """Messages the source's summary counts (None when it has no intact summary)."""
    lost_chunks: int
    lost_messages: int
    """Messages known to be lost in damaged spans and on undeclared channels."""
    lost_exact: bool
    """True when ``lost_messages`` comes from an intact chunk index (else a lower bound)."""
    lost_topics: dict[str, int]
    lost_time_ranges_ns: list[list[int]]
    damaged: str | None
    """What damage inside the file cost, in one sentence (None when there was none)."""
    damaged_spans: list[dict[str, Any]]
    """Every unreadable span (damaged, cut or a missing summary) with what it held."""
    cut_at: int | None
    """Where the source ends early, if it does."""
    unreadable_end_at: int | None
    """Where damage begins that nothing readable follows, in a source without a footer."""
    lost_known: int | None
    """Messages the recorder had written by its last flush that are neither here nor counted in
    a damaged span (None: the file holds no recorder counts)."""
    lost_after_last_flush: bool
    """True when what followed the last flush read may be lost (a cut or unreadable end)."""
    last_counts: dict[str, Any] | None

    def line(self) -> str:
        """One line for the CLI."""
        if self.was_complete:
            return f"{self.source} was complete: copied {self.kept} messages to {self.output}"
        parts = [
            f"recovered {self.bus_messages} bus messages ({self.kept} records) from "
            f"{self.source} to {self.output}"
        ]
        if self.damaged is not None:
            parts.append(f"damaged in the middle: {self.damaged}")
        if self.cut_at is None and self.unreadable_end_at is None:
            if self.damaged is None:
                parts.append("nothing lost (only the summary was missing)")
            return "; ".join(parts)
        if self.cut_at is not None:
            parts.append(f"cut at byte {self.cut_at} ({self._reason('cut')})")
            after = "what arrived after the last flush (bounded by flush_interval_s)"
        else:
            parts.append(
                f"unreadable from byte {self.unreadable_end_at} to the end, no footer "
                f"({self._reason('unreadable end')})"
            )
            after = "what the unreadable end held"
        if self.lost_known is None:
            parts.append(f"lost: {after}; the file holds no recorder counts")
        elif self.lost_known == 0:
            parts.append(
                "everything written by the last flush read was kept or counted above; "
                f"lost: {after}"
            )
        else:
            parts.append(f"lost: {self.lost_known} written message(s) and {after}")
        return "; ".join(parts)

    def _reason(self, kind: str) -> str:
        return next((s["reason"] for s in self.damaged_spans if s["kind"] == kind), "")


def recover(
    source: str | Path, output: str | Path, *, compression: str = "zstd", progress: bool = False
) -> RecoveryReport:
    """Copy every intact message of ``source`` into a new, complete file at ``output``."""
    if compression not in COMPRESSIONS:
        raise ReplayError(f"--compression {compression!r} is not allowed: expected zstd, lz4, none")
    src, out = Path(source), Path(output)
    if src.resolve() == out.resolve():
        raise ReplayError(f"output {str(out)!r} must differ from the input file")
    log = McapLog(src)
    try:
        stream = open(out, "wb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise ReplayError(f"cannot write {str(out)!r}: {exc}") from None
    kept = bus = 0
    first_ns: int | None = None
    last_stats: dict[str, Any] | None = None
    bar = tqdm(total=log.size, unit="B", unit_scale=True, disable=not progress, desc="recover")
    log.on_progress = lambda offset: bar.update(offset - bar.n)
    with stream:
        writer = Writer(stream, compression=COMPRESSIONS[compression])
        started = False
        channels: dict[int, int] = {}
        metadata_done = 0
        for m in log.messages():
            if not started:
                writer.start(profile=log.profile, library=log.library)
                started = True
            for name, data in log.metadata[metadata_done:]:
                writer.add_metadata(name, data)
            metadata_done = len(log.metadata)
            cid = channels.get(m.channel_id)
            if cid is None:
                info = log.channels[m.channel_id]
                cid = channels[m.channel_id] = writer.register_channel(
                    info.topic, info.message_encoding, 0, dict(info.metadata)
                )
            writer.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
            kept += 1
            if m.topic != STATS_TOPIC and (first_ns is None or m.log_time < first_ns):
                first_ns = m.log_time
            if m.topic == STATS_TOPIC:
                try:
                    last_stats = json.loads(m.data)
                except ValueError:
                    last_stats = None
            else:
                bus += 1
        bar.close()
        if not started:
            writer.start(profile=log.profile, library=log.library)
        for name, data in log.metadata[metadata_done:]:
            writer.add_metadata(name, data)
        final = log.metadata_dict(RECORDER_META)
        counts: dict[str, Any] | None = dict(final) if final else last_stats
        written = int(counts["written"]) if counts and "written" in counts else None
        loss = log.loss
        cut, end = loss.cut, loss.unreadable_end
        middle_bus = sum(
            n
            for d in loss.damaged
            for cid, n in d.channels.items()
            if log.topic_of(cid) != STATS_TOPIC
        )
        lost_known = max(0, written - bus - middle_bus) if written is not None else None
        origin = min(
            [t for t in (first_ns, *(r[0] for r in loss.time_ranges())) if t is not None],
            default=None,
        )
        middle = loss.middle_line(origin)
        writer.add_metadata(
            "hamrl.recovery",
            {
                "source": str(src),
                "kept": str(kept),
                "damage": log.damage.reason if log.damage else "",
                "damaged_spans": str(len(loss.damaged)),
                "chunks_lost": str(loss.chunks),
                "messages_lost": str(loss.messages),
                "messages_lost_exact": str(loss.exact).lower(),
                "topics_lost": json.dumps(loss.topics()),
                "time_ranges_lost_ns": json.dumps(loss.time_ranges()),
                "cut_at": "" if cut is None else str(cut.offset),
                "unreadable_end_at": "" if end is None else str(end.offset),
                "lost_known": "" if lost_known is None else str(lost_known),
                "lost_after_last_flush": str(cut is not None or end is not None).lower(),
            },
        )
        writer.finish()
    return RecoveryReport(
        source=str(src),
        output=str(out),
        kept=kept,
        bus_messages=bus,
        was_complete=log.damage is None,
        damage=log.damage.reason if log.damage else None,
        unread_bytes=sum(d.bytes for d in log.damages),
        messages_in_source=loss.messages_in_file,
        lost_chunks=loss.chunks,
        lost_messages=loss.messages,
        lost_exact=loss.exact,
        lost_topics=loss.topics(),
        lost_time_ranges_ns=[list(r) for r in loss.time_ranges()],
        damaged=middle,
        damaged_spans=[d.as_dict(log.topic_of) for d in log.damages],
        cut_at=None if cut is None else cut.offset,
        unreadable_end_at=None if end is None else end.offset,
        lost_known=lost_known,
        lost_after_last_flush=cut is not None or end is not None,
        last_counts=counts,
    )
