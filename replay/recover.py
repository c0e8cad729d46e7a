"""Rebuild a readable, indexed MCAP file from a truncated or damaged one (``replay recover``)."""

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
    unread_bytes: int
    lost_known: int | None
    """Messages the recorder had written by its last flush that are missing (None: no counts)."""
    lost_after_last_flush: bool
    """True when traffic after the last flush may be lost (a cut data section)."""
    last_counts: dict[str, Any] | None

    def line(self) -> str:
        """One line for the CLI."""
        if self.was_complete:
            return f"{self.source} was complete: copied {self.kept} messages to {self.output}"
        if not self.lost_after_last_flush:
            lost = "nothing lost (only the summary was missing)"
        elif self.lost_known is None:
            lost = "lost: an unknown tail (the file holds no recorder counts)"
        elif self.lost_known == 0:
            lost = (
                "everything written by the last flush was kept; lost: what arrived after it "
                "(bounded by flush_interval_s)"
            )
        else:
            lost = f"lost: {self.lost_known} written message(s) plus what came after the last flush"
        return (
            f"recovered {self.bus_messages} bus messages ({self.kept} records) from {self.source} "
            f"to {self.output}; damage: {self.damage}; {lost}"
        )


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
        cut = log.damage is not None and not log.damage.data_complete
        lost_known = max(0, written - bus) if written is not None else None
        writer.add_metadata(
            "hamrl.recovery",
            {
                "source": str(src),
                "kept": str(kept),
                "damage": log.damage.reason if log.damage else "",
                "lost_known": "" if lost_known is None else str(lost_known),
                "lost_after_last_flush": str(cut).lower(),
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
        unread_bytes=log.size - log.bytes_read,
        lost_known=lost_known,
        lost_after_last_flush=cut,
        last_counts=counts,
    )
