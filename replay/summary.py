"""An MCAP file's footer and summary section, checked before a reader trusts them.

The summary is used only when the footer is intact and its CRC (when written) matches, and when
its chunk index adds up: chunks in order, inside the data section, not overlapping, each with
message index records that fill the space the index gives them. It then locates every chunk,
metadata and message index record of the data section, and says how many messages of which
channel each chunk holds (a Message Index record of n entries is 15 + 16 n bytes long).
"""

from __future__ import annotations

import bisect
import dataclasses
import struct
import zlib
from typing import BinaryIO

from replay.records import (
    FOOTER_BYTES,
    MAGIC,
    MAX_RECORD_BYTES,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK_INDEX,
    OP_FOOTER,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    RECORD_HEAD,
    ChannelInfo,
    Cursor,
    Malformed,
    SchemaInfo,
    channel,
    schema,
)

_MESSAGE_INDEX_FIXED = RECORD_HEAD.size + 6
_MESSAGE_INDEX_ENTRY = 16
_DATA_END_BYTES = RECORD_HEAD.size + 4


@dataclasses.dataclass(frozen=True, slots=True)
class ChunkEntry:
    """One chunk as the summary's chunk index describes it."""

    start: int
    """Offset of the chunk record."""
    length: int
    """Bytes of the whole chunk record, its 9-byte record header included."""
    index_end: int
    """End of the message index records that follow the chunk."""
    start_ns: int
    end_ns: int
    """Log times of its first and last message."""
    counts: dict[int, int]
    """Messages per channel id."""

    @property
    def messages(self) -> int:
        """Messages in the chunk."""
        return sum(self.counts.values())


@dataclasses.dataclass(frozen=True, slots=True)
class Summary:
    """What an intact summary says about the data section before it."""

    data_end: int
    """Where the summary section starts (the data section ends here)."""
    chunks: tuple[ChunkEntry, ...]
    channels: dict[int, ChannelInfo]
    schemas: dict[int, SchemaInfo]
    message_count: int | None
    """The statistics record's message count (None without statistics)."""
    record_starts: tuple[int, ...]
    """Sorted offsets of every data-section record the summary locates."""
    chunk_starts: tuple[int, ...]
    """Sorted offsets of the chunks (those of ``chunks``)."""

    def chunk_at(self, offset: int) -> ChunkEntry | None:
        """The chunk that starts at ``offset``, if the index has one there."""
        i = bisect.bisect_left(self.chunk_starts, offset)
        if i < len(self.chunks) and self.chunk_starts[i] == offset:
            return self.chunks[i]
        return None

    def next_start(self, offset: int) -> int | None:
        """The first located record strictly after ``offset`` (None: none before the summary)."""
        i = bisect.bisect_right(self.record_starts, offset)
        return self.record_starts[i] if i < len(self.record_starts) else None


@dataclasses.dataclass(frozen=True, slots=True)
class Tail:
    """The end of a file: whether it has a footer, and its summary if that can be trusted."""

    footer: bool
    """The file ends with a footer record and the magic."""
    summary: Summary | None
    problem: str | None
    """Why a summary the footer points to is not used (None when there is none or it is used)."""


def read_tail(stream: BinaryIO, size: int) -> Tail:
    """The footer and summary of a file of ``size`` bytes whose leading magic was read."""
    if size < len(MAGIC) + FOOTER_BYTES:
        return Tail(False, None, None)
    footer_at = size - FOOTER_BYTES
    stream.seek(footer_at)
    tail = stream.read(FOOTER_BYTES)
    opcode, length = RECORD_HEAD.unpack_from(tail)
    if len(tail) < FOOTER_BYTES or tail[-len(MAGIC) :] != MAGIC:
        return Tail(False, None, None)
    if opcode != OP_FOOTER or length != 20:
        return Tail(False, None, None)
    summary_start, _, crc = struct.unpack_from("<QQI", tail, RECORD_HEAD.size)
    if summary_start == 0:
        return Tail(True, None, None)
    if not len(MAGIC) < summary_start <= footer_at or footer_at - summary_start > MAX_RECORD_BYTES:
        return Tail(True, None, f"the footer points to a summary at byte {summary_start}")
    stream.seek(summary_start)
    data = stream.read(footer_at - summary_start)
    if crc and zlib.crc32(tail[: RECORD_HEAD.size + 16], zlib.crc32(data)) != crc:
        return Tail(True, None, "the summary's CRC does not match its contents")
    try:
        return Tail(True, _parse(data, summary_start), None)
    except Malformed as exc:
        return Tail(True, None, f"the summary does not add up: {exc}")


def _parse(data: bytes, data_end: int) -> Summary:
    cur = Cursor(data)
    chunks: list[ChunkEntry] = []
    channels: dict[int, ChannelInfo] = {}
    schemas: dict[int, SchemaInfo] = {}
    starts: set[int] = set()
    message_count: int | None = None
    while cur.left:
        opcode, length = cur.u8(), cur.u64()
        body = Cursor(cur.take(length))
        if opcode == OP_CHUNK_INDEX:
            chunks.append(_chunk_entry(body))
        elif opcode == OP_CHANNEL:
            info = channel(body)
            channels[info.id] = info
        elif opcode == OP_SCHEMA:
            found = schema(body)
            schemas[found.id] = found
        elif opcode == OP_STATISTICS:
            message_count = body.u64()
        elif opcode in (OP_METADATA_INDEX, OP_ATTACHMENT_INDEX):
            offset = body.u64()
            if not len(MAGIC) <= offset < data_end:
                raise Malformed(f"an index points to byte {offset}, outside the data section")
            starts.add(offset)
    chunks.sort(key=lambda c: c.start)
    previous_end = len(MAGIC)
    for c in chunks:
        if c.start < previous_end or c.index_end > data_end:
            raise Malformed(f"chunk at byte {c.start} overlaps another or the summary")
        previous_end = c.index_end
        starts.add(c.start)
        starts.update(_index_offsets(c))
    if data_end - _DATA_END_BYTES >= previous_end:
        starts.add(data_end - _DATA_END_BYTES)
    return Summary(
        data_end=data_end,
        chunks=tuple(chunks),
        channels=channels,
        schemas=schemas,
        message_count=message_count,
        record_starts=tuple(sorted(starts)),
        chunk_starts=tuple(c.start for c in chunks),
    )


def _index_offsets(c: ChunkEntry) -> list[int]:
    # the offsets are rebuilt from the counts in the order the index gave them (by offset)
    out, at = [], c.start + c.length
    for cid in c.counts:
        out.append(at)
        at += _MESSAGE_INDEX_FIXED + _MESSAGE_INDEX_ENTRY * c.counts[cid]
    return out


def _chunk_entry(cur: Cursor) -> ChunkEntry:
    start_ns, end_ns, start, length = cur.u64(), cur.u64(), cur.u64(), cur.u64()
    offsets_end = cur.u32() + cur.pos
    offsets: list[tuple[int, int]] = []
    while cur.pos < offsets_end:
        offsets.append((cur.u16(), cur.u64()))
    if cur.pos != offsets_end:
        raise Malformed("a chunk index's offset map does not match its length")
    index_length = cur.u64()
    if length < RECORD_HEAD.size or start < len(MAGIC):
        raise Malformed(f"a chunk index gives a chunk of {length} bytes at byte {start}")
    chunk_end = start + length
    index_end = chunk_end + index_length
    offsets.sort(key=lambda pair: pair[1])
    counts: dict[int, int] = {}
    at = chunk_end
    for i, (cid, offset) in enumerate(offsets):
        following = offsets[i + 1][1] if i + 1 < len(offsets) else index_end
        size = following - offset
        if offset != at or size < _MESSAGE_INDEX_FIXED or (size - _MESSAGE_INDEX_FIXED) % 16:
            raise Malformed(f"the message indexes of the chunk at byte {start} do not add up")
        counts[cid] = (size - _MESSAGE_INDEX_FIXED) // _MESSAGE_INDEX_ENTRY
        at = following
    if at != index_end:
        raise Malformed(f"the message indexes of the chunk at byte {start} do not add up")
    return ChunkEntry(start, length, index_end, start_ns, end_ns, counts)
