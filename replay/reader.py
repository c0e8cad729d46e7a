"""Defensive MCAP reader: every intact message of a complete, cut or damaged file, in file order.

The ``mcap`` package's readers assume a well-formed file; a killed recorder or a bad disk leaves
one that is not. This reader walks the records itself with a bound on every length it reads and
yields every message it can prove intact (chunks are CRC-checked and parsed whole). A damaged
record costs that record: it is skipped by its length where the length is plausible (the next
record is valid), otherwise the reader resynchronises on the next valid record (a chunk must
decompress and match its CRC); where the summary is intact, its chunk index locates every
record directly and says what each lost chunk held. ``McapLog.damages`` lists what could not be
read and ``McapLog.loss`` adds it up. Only ``ReplayError`` escapes.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from replay.damage import Damage, DamageKind, Ledger, Loss
from replay.errors import ReplayError
from replay.records import (
    KNOWN_OPCODES,
    MAGIC,
    MAX_RECORD_BYTES,
    MESSAGE_HEAD,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_SCHEMA,
    OP_STATISTICS,
    RECORD_HEAD,
    ChannelInfo,
    Cursor,
    Malformed,
    SchemaInfo,
    channel,
    chunk_records,
    message_index,
    metadata,
    plausible_at,
    scan_for_record,
    schema,
)
from replay.summary import Summary, read_tail

__all__ = ["MAGIC", "OP_CHUNK", "ChannelInfo", "Damage", "McapLog", "RecordedMessage", "SchemaInfo"]


@dataclasses.dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message as recorded: its key, times in ns since the epoch and the raw payload."""

    topic: str
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes
    message_encoding: str


class McapLog:
    """One MCAP file, read front to back; ``damages`` tells what could not be read, if anything.

    ``messages()`` yields in file order (the recorder writes in receive order). Channels, schemas
    and metadata are filled in as the read meets them (channels and schemas first from an intact
    summary); ``scan()`` reads everything once.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ReplayError(f"MCAP file {str(self.path)!r} does not exist")
        self.size = os.path.getsize(self.path)
        self.profile = ""
        self.library = ""
        self.channels: dict[int, ChannelInfo] = {}
        self.schemas: dict[int, SchemaInfo] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.statistics_message_count: int | None = None
        self.ledger = Ledger(indexed=False)
        self.summary: Summary | None = None
        """The summary when it is intact (it then locates every chunk)."""
        self.summary_problem: str | None = None
        self.data_end_seen = False
        self.footer_seen = False
        self.bytes_read = 0
        """How far the read has come (for progress)."""
        self.chunks = 0
        """Chunks read intact."""
        self.messages_read = 0
        """Messages read intact (every topic, whatever ``messages()`` was asked to yield)."""
        self.on_progress: Callable[[int], None] | None = None
        self.scanned = False
        """True once a read has reached the end of the file."""
        self._starts: frozenset[int] = frozenset()

    # -- public ------------------------------------------------------------------------------
    @property
    def damages(self) -> list[Damage]:
        """Every span the last read could not read, in file order."""
        return self.ledger.spans

    @property
    def damage(self) -> Damage | None:
        """The first span that could not be read, or None for a complete, well-formed file."""
        return self.damages[0] if self.damages else None

    @property
    def truncated(self) -> bool:
        """True when the file is not a complete, well-formed MCAP file."""
        return bool(self.damages)

    @property
    def loss(self) -> Loss:
        """What the last read could not deliver (read the file first: ``scan()``)."""
        return Loss(
            spans=tuple(self.damages),
            messages_read=self.messages_read,
            messages_in_file=self.summary.message_count if self.summary else None,
            exact=self.summary is not None,
            undeclared=sum(self.ledger.undeclared.values()),
            topic=self.topic_of,
        )

    def topic_of(self, channel_id: int) -> str:
        """The topic of a channel, or ``channel N`` for one whose declaration was lost."""
        info = self.channels.get(channel_id)
        return info.topic if info is not None else f"channel {channel_id}"

    def metadata_dict(self, name: str) -> dict[str, str] | None:
        """The last metadata record called ``name``, or None (reads the file if not yet read)."""
        if not self.scanned:
            self.scan()
        found = [data for key, data in self.metadata if key == name]
        return found[-1] if found else None

    def messages(self, topics: Callable[[str], bool] | None = None) -> Iterator[RecordedMessage]:
        """Every intact message in file order (only topics for which ``topics`` holds, if given)."""
        self._reset()
        try:
            with open(self.path, "rb") as stream:
                if self._magic(stream):
                    yield from self._walk(stream, topics)
                    self._account()
            self.scanned = True
        except OSError as exc:
            raise ReplayError(f"cannot read MCAP file {str(self.path)!r}: {exc}") from None

    def scan(self) -> int:
        """Read the whole file once (channels, metadata, damage); return the message count."""
        return sum(1 for _ in self.messages())

    # -- the walk ----------------------------------------------------------------------------
    def _reset(self) -> None:
        self.channels.clear()
        self.schemas.clear()
        self.metadata.clear()
        self.ledger = Ledger(indexed=False)
        self.summary = self.summary_problem = None
        self.data_end_seen = self.footer_seen = False
        self.bytes_read = self.chunks = self.messages_read = 0
        self._starts = frozenset()

    def _magic(self, stream: BinaryIO) -> bool:
        magic = stream.read(len(MAGIC))
        if not magic:
            self._end_early(0, "file is empty")
            return False
        if len(magic) < len(MAGIC) and magic == MAGIC[: len(magic)]:
            self._end_early(len(magic), "file ends inside the leading magic")
            return False
        tail = read_tail(stream, self.size) if len(magic) == len(MAGIC) else None
        if magic != MAGIC:
            # damaged magic in a file that ends as MCAP does (or whose header follows) is damage
            if tail is None or not (tail.footer or _header_at(stream, len(MAGIC))):
                raise ReplayError(
                    f"{str(self.path)!r} is not an MCAP file: it starts with {magic[:8]!r}, "
                    f"expected {MAGIC!r}"
                )
            self._damaged(0, len(MAGIC), "the leading magic is damaged", False)
        assert tail is not None
        self.summary, self.summary_problem = tail.summary, tail.problem
        if tail.summary is not None:
            self.channels.update(tail.summary.channels)
            self.schemas.update(tail.summary.schemas)
            self.statistics_message_count = tail.summary.message_count
            self._starts = frozenset(tail.summary.record_starts)
            self.ledger.indexed = True
        return True

    def _walk(
        self, stream: BinaryIO, topics: Callable[[str], bool] | None
    ) -> Iterator[RecordedMessage]:
        summary = self.summary
        limit = summary.data_end if summary is not None else self.size
        wanted: dict[int, bool] = {}
        pos = len(MAGIC)
        while pos < limit:
            stream.seek(pos)
            head = stream.read(RECORD_HEAD.size)
            if len(head) < RECORD_HEAD.size:
                self._end_early(pos, f"file ends inside a record header ({len(head)} of 9 bytes)")
                return
            opcode, length = RECORD_HEAD.unpack(head)
            end = pos + RECORD_HEAD.size + length
            problem = self._implausible(pos, opcode, length, end, limit)
            if problem is None:
                out: list[RecordedMessage] = []
                try:
                    out = self._record(pos, opcode, stream.read(length), topics, wanted)
                    if opcode == OP_FOOTER and not self._footer_ends_file(stream, end):
                        problem = f"a footer at offset {pos} does not end the file"
                except Malformed as exc:
                    problem = f"record 0x{opcode:02x} at offset {pos} is damaged: {exc}"
                except MemoryError:
                    # a claim no bound caught still ends as damage, never as a MemoryError
                    problem = f"record 0x{opcode:02x} at offset {pos} does not fit in memory"
                if problem is None:
                    yield from out
                    if opcode == OP_FOOTER:
                        self.footer_seen, self.bytes_read = True, self.size
                        return
                    pos = self._advance(end)
                    continue
                resume = end if self._plausible(stream, end, limit) else None
                resume = resume if resume is not None else self._resync(stream, pos, limit)
            else:
                resume = self._resync(stream, pos, limit)
            assert problem is not None
            if resume is None:
                # a cut leaves a valid header whose record runs past the end; anything else
                # that nothing readable follows is damage reaching the end of the file
                runs_past = opcode in KNOWN_OPCODES and length <= MAX_RECORD_BYTES and end > limit
                self._end_early(pos, problem, cut=runs_past)
                return
            self._damaged(pos, resume, problem, opcode == OP_CHUNK and resume <= end)
            pos = self._advance(resume)
        if summary is None:
            self._end_early(pos, "file ends before the footer (no summary)")
        else:
            self.footer_seen, self.bytes_read = True, self.size

    def _advance(self, pos: int) -> int:
        self.bytes_read = pos
        if self.on_progress is not None:
            self.on_progress(pos)
        return pos

    def _implausible(self, pos: int, opcode: int, length: int, end: int, limit: int) -> str | None:
        """Why the record header at ``pos`` cannot be right, or None."""
        if opcode not in KNOWN_OPCODES and opcode < 0x80:
            return f"no record has opcode 0x{opcode:02x} (at offset {pos})"
        if length > MAX_RECORD_BYTES:
            return f"record 0x{opcode:02x} claims {length} bytes, limit {MAX_RECORD_BYTES}"
        summary = self.summary
        if end > limit:
            where = "the data section" if summary is not None else "the file"
            return (
                f"file ends inside record 0x{opcode:02x} (needs {length} bytes, "
                f"{limit - pos - RECORD_HEAD.size} left in {where})"
            )
        if summary is None:
            return None
        entry = summary.chunk_at(pos)
        if entry is not None and (opcode != OP_CHUNK or entry.length != end - pos):
            return (
                f"the chunk index has a chunk of {entry.length} bytes at offset {pos}, the file "
                f"a record 0x{opcode:02x} of {end - pos}"
            )
        following = summary.next_start(pos)
        if following is not None and following < end:
            return (
                f"record 0x{opcode:02x} at offset {pos} of {end - pos} bytes runs over the "
                f"record the summary places at byte {following}"
            )
        return None

    def _plausible(self, stream: BinaryIO, offset: int, limit: int) -> bool:
        """Whether reading may go on at ``offset`` after a damaged record ends there."""
        if offset == limit:
            return True
        if self.summary is not None:
            return offset in self._starts
        return plausible_at(stream, offset, limit, self.size)

    def _resync(self, stream: BinaryIO, pos: int, limit: int) -> int | None:
        """The first valid record after the damaged one at ``pos`` (None: nothing follows)."""
        if self.summary is not None:
            following = self.summary.next_start(pos)
            return following if following is not None else limit
        return scan_for_record(stream, pos + 1, limit, self.size)

    def _footer_ends_file(self, stream: BinaryIO, end: int) -> bool:
        stream.seek(end)
        return end + len(MAGIC) == self.size and stream.read(len(MAGIC)) == MAGIC

    # -- damage ------------------------------------------------------------------------------
    def _damaged(self, pos: int, resume: int, reason: str, was_chunk: bool) -> None:
        kind = DamageKind.NO_SUMMARY if self.data_end_seen else DamageKind.DAMAGED
        self.ledger.damaged(pos, resume, reason, kind, was_chunk=was_chunk)

    def _end_early(self, pos: int, reason: str, *, cut: bool = True) -> None:
        if self.summary is not None:
            kind = DamageKind.DAMAGED  # the summary and footer are intact: not a cut
        elif self.data_end_seen:
            kind = DamageKind.NO_SUMMARY
        else:
            kind = DamageKind.CUT if cut else DamageKind.UNREADABLE_END
        self.ledger.ended_early(pos, self.size, reason, kind)

    def _account(self) -> None:
        """Lost chunks from the index; a summary the footer points to but which is unusable."""
        if self.summary is not None:
            self.ledger.account(self.summary.chunks)
        elif self.summary_problem and not any(d.data_complete for d in self.damages):
            self.ledger.ended_early(
                self.size, self.size, self.summary_problem, DamageKind.NO_SUMMARY
            )

    # -- records -----------------------------------------------------------------------------
    def _record(
        self,
        pos: int,
        opcode: int,
        body: bytes,
        topics: Callable[[str], bool] | None,
        wanted: dict[int, bool],
    ) -> list[RecordedMessage]:
        if opcode == OP_MESSAGE_INDEX:
            self.ledger.message_index(pos, message_index(body))
            return []
        self.ledger.other_record()
        out: list[RecordedMessage] = []
        if opcode == OP_CHUNK:
            out, counts = self._chunk(body, topics, wanted)
            self.chunks += 1
            self.ledger.chunk_read(pos, counts)
        elif opcode == OP_MESSAGE:
            message = self._message(Cursor(body), topics, wanted)
            if message is not None:
                out.append(message)
        elif opcode == OP_FOOTER:
            if len(body) != 20:
                raise Malformed(f"footer of {len(body)} bytes, expected 20")
        else:
            self._other(opcode, Cursor(body))
        return out

    def _other(self, opcode: int, cur: Cursor) -> None:
        if opcode == OP_HEADER:
            self.profile, self.library = cur.string(), cur.string()
        elif opcode == OP_SCHEMA:
            found = schema(cur)
            self.schemas[found.id] = found
        elif opcode == OP_CHANNEL:
            info = channel(cur)
            self.channels[info.id] = info
        elif opcode == OP_METADATA:
            self.metadata.append(metadata(cur.buf))
        elif opcode == OP_DATA_END:
            if len(cur.buf) != 4:
                raise Malformed(f"data end of {len(cur.buf)} bytes, expected 4")
            self.data_end_seen = True
        elif opcode == OP_STATISTICS and self.summary is None:
            self.statistics_message_count = cur.u64()
        # indexes and summary offsets are rebuilt by whoever needs them; private records skip

    def _message(
        self, cur: Cursor, topics: Callable[[str], bool] | None, wanted: dict[int, bool]
    ) -> RecordedMessage | None:
        cid, seq, log_time, publish_time = MESSAGE_HEAD.unpack(cur.take(MESSAGE_HEAD.size))
        channel_info = self.channels.get(cid)
        data = cur.take(len(cur.buf) - cur.pos)
        if channel_info is None:
            # its channel record was in a lost chunk: the message cannot be named
            self.ledger.undeclared[cid] = self.ledger.undeclared.get(cid, 0) + 1
            return None
        self.messages_read += 1
        keep = wanted.get(cid)
        if keep is None:
            keep = wanted[cid] = topics is None or bool(topics(channel_info.topic))
        if not keep:
            return None
        return RecordedMessage(
            channel_info.topic,
            cid,
            seq,
            log_time,
            publish_time,
            bytes(data),
            channel_info.message_encoding,
        )

    def _chunk(
        self, body: bytes, topics: Callable[[str], bool] | None, wanted: dict[int, bool]
    ) -> tuple[list[RecordedMessage], dict[int, int]]:
        """The chunk's messages and its message count per channel."""
        data = chunk_records(body)
        inner = Cursor(data)
        # parse the whole chunk before yielding, so a damaged chunk yields nothing
        out: list[RecordedMessage] = []
        counts: dict[int, int] = {}
        count = self.summary is None  # without the index, its message indexes are matched
        read_before, undeclared_before = self.messages_read, dict(self.ledger.undeclared)
        size = len(data)
        try:
            while inner.pos < size:
                opcode, length = RECORD_HEAD.unpack(inner.take(RECORD_HEAD.size))
                rec = Cursor(inner.take(length))
                if opcode == OP_MESSAGE:
                    if count:
                        cid = int.from_bytes(rec.buf[:2], "little")
                        counts[cid] = counts.get(cid, 0) + 1
                    message = self._message(rec, topics, wanted)
                    if message is not None:
                        out.append(message)
                elif opcode == OP_CHANNEL:
                    info = channel(rec)
                    self.channels[info.id] = info
                elif opcode == OP_SCHEMA:
                    found = schema(rec)
                    self.schemas[found.id] = found
        except Malformed:
            self.messages_read, self.ledger.undeclared = read_before, undeclared_before
            raise
        return out, counts


def _header_at(stream: BinaryIO, offset: int) -> bool:
    """Whether a Header record (profile and library strings, nothing else) starts at ``offset``."""
    stream.seek(offset)
    head = stream.read(RECORD_HEAD.size)
    if len(head) < RECORD_HEAD.size:
        return False
    opcode, length = RECORD_HEAD.unpack(head)
    if opcode != OP_HEADER or length > 1024 * 1024:
        return False
    cur = Cursor(stream.read(length))
    try:
        cur.string(), cur.string()
        cur.end()
    except Malformed:
        return False
    return True


def open_log(path: str | Path) -> McapLog:
    """Open an MCAP file for reading (nothing is read until ``messages()`` or ``scan()``)."""
    return McapLog(path)
