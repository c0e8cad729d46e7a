"""MCAP records read from outside bytes: bounded field reads, chunk decompression, record checks.

Everything here raises ``Malformed`` on a record that does not parse; the reader turns that into
damage. ``plausible_at`` is the strict test a record must pass before a reader that lost its place
trusts it (a chunk must decompress and match its CRC).
"""

from __future__ import annotations

import dataclasses
import re
import struct
import zlib
from collections.abc import Callable
from typing import BinaryIO

import lz4.frame
import zstandard

MAGIC = b"\x89MCAP0\r\n"
MAX_RECORD_BYTES = 1024 * 1024 * 1024
"""Largest record (and uncompressed chunk) accepted from a file; larger ones count as damage."""
DECOMPRESS_PIECE_BYTES = 1024 * 1024
"""Decompressed output grows by at most this much at a time, whatever a frame header claims."""
ZSTD_MIN_WINDOW_BYTES = 8 * 1024 * 1024
ZSTD_MAX_WINDOW_BYTES = 128 * 1024 * 1024
"""A zstd frame may ask for a window of max(8 MiB, its chunk size) and never more than this."""
MAX_SMALL_RECORD_BYTES = 64 * 1024 * 1024
"""Largest metadata or summary record a resynchronising reader reads to test it."""

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX = 0x05, 0x06, 0x07, 0x08
OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA = 0x09, 0x0A, 0x0B, 0x0C
OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0D, 0x0E, 0x0F
KNOWN_OPCODES = frozenset(range(0x01, 0x11))
"""Opcodes of MCAP 0 (0x10 is the data section's Message Index of newer writers: skipped).
Others below 0x80 are no record a writer produces and count as damage; 0x80-0xff (private
records) are skipped by their length, as the specification asks."""
RECORD_HEAD = struct.Struct("<BQ")
MESSAGE_HEAD = struct.Struct("<HIQQ")
FOOTER_BYTES = RECORD_HEAD.size + 20 + len(MAGIC)
"""A footer record and the trailing magic: the last bytes of a complete file."""
COMPRESSIONS = ("", "zstd", "lz4")


class Malformed(Exception):
    """A record's body does not parse."""


class Cursor:
    """Bounds-checked little-endian reads over one record body."""

    __slots__ = ("buf", "pos")

    def __init__(self, buf: bytes | memoryview) -> None:
        self.buf = memoryview(buf)
        self.pos = 0

    @property
    def left(self) -> int:
        """Bytes not read yet."""
        return len(self.buf) - self.pos

    def take(self, n: int) -> memoryview:
        end = self.pos + n
        if n < 0 or end > len(self.buf):
            raise Malformed(f"field of {n} bytes runs past the record end")
        out = self.buf[self.pos : end]
        self.pos = end
        return out

    def u8(self) -> int:
        return int(self.take(1)[0])

    def u16(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u32(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u64(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        try:
            return str(self.take(self.u32()), "utf-8")
        except UnicodeDecodeError as exc:
            raise Malformed(f"string is not UTF-8: {exc}") from None

    def string_map(self) -> dict[str, str]:
        end = self.u32() + self.pos
        if end > len(self.buf):
            raise Malformed("string map runs past the record end")
        out: dict[str, str] = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        if self.pos != end:
            raise Malformed("string map length does not match its entries")
        return out

    def end(self) -> None:
        """The record must end here (strict parsing of records without a CRC)."""
        if self.pos != len(self.buf):
            raise Malformed(f"{len(self.buf) - self.pos} bytes follow the record's last field")


def _bounded(read: Callable[[int], bytes], size: int, compression: str) -> bytes:
    """Decompressed bytes in pieces until ``size`` + 1 at most: nothing is allocated on a claim."""
    pieces: list[bytes] = []
    got = 0
    while got <= size:
        piece = read(min(DECOMPRESS_PIECE_BYTES, size + 1 - got))
        if not piece:
            break
        pieces.append(piece)
        got += len(piece)
    if got > size:
        raise Malformed(f"{compression} chunk decompresses to more than the {size} bytes it claims")
    return b"".join(pieces)


def _zstd(data: memoryview, size: int) -> bytes:
    try:
        claimed = zstandard.frame_content_size(data)
        if claimed >= 0 and claimed != size:
            raise Malformed(f"zstd frame claims {claimed} bytes, its chunk header says {size}")
        # a window larger than the chunk is legal (streaming writers) but bounded all the same
        window = max(ZSTD_MIN_WINDOW_BYTES, 1 << max(size - 1, 1).bit_length())
        decompressor = zstandard.ZstdDecompressor(
            max_window_size=min(window, ZSTD_MAX_WINDOW_BYTES)
        )
        with decompressor.stream_reader(data, read_across_frames=True) as reader:
            return _bounded(reader.read, size, "zstd")
    except zstandard.ZstdError as exc:
        raise Malformed(f"zstd chunk does not decompress: {exc}") from None


def _lz4(data: memoryview, size: int) -> bytes:
    decompressor = lz4.frame.LZ4FrameDecompressor()
    source = [bytes(data)]

    def read(n: int) -> bytes:
        if decompressor.eof:
            return b""
        # the first call feeds the whole frame, later ones drain what max_length held back
        piece = decompressor.decompress(source.pop() if source else b"", max_length=n)
        return bytes(piece)

    try:
        out = _bounded(read, size, "lz4")
    except RuntimeError as exc:
        raise Malformed(f"lz4 chunk does not decompress: {exc}") from None
    if not decompressor.eof:
        raise Malformed(f"lz4 frame ends early ({len(out)} of {size} bytes)")
    if decompressor.unused_data:
        raise Malformed(f"{len(decompressor.unused_data)} bytes follow the chunk's lz4 frame")
    return out


def _decompress(compression: str, data: memoryview, size: int) -> bytes:
    if size > MAX_RECORD_BYTES:
        raise Malformed(f"chunk claims {size} uncompressed bytes, limit {MAX_RECORD_BYTES}")
    match compression:
        case "":
            return bytes(data)
        case "zstd":
            return _zstd(data, size)
        case "lz4":
            return _lz4(data, size)
        case _:
            raise Malformed(f"unknown chunk compression {compression!r}; allowed: zstd, lz4, ''")


def chunk_records(body: bytes | memoryview) -> bytes:
    """A chunk's records, decompressed and checked against its size and CRC."""
    cur = Cursor(body)
    cur.take(16)  # message start and end times: recomputed from the messages
    size, crc = cur.u64(), cur.u32()
    compression = cur.string()
    data = _decompress(compression, cur.take(cur.u64()), size)
    cur.end()
    if len(data) != size:
        raise Malformed(f"chunk holds {len(data)} bytes, its header says {size}")
    if crc and zlib.crc32(data) != crc:
        raise Malformed("chunk CRC does not match its contents")
    return data


@dataclasses.dataclass(frozen=True, slots=True)
class ChannelInfo:
    """An MCAP channel: one bus key."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]


@dataclasses.dataclass(frozen=True, slots=True)
class SchemaInfo:
    """An MCAP schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


def channel(cur: Cursor) -> ChannelInfo:
    """Parse a Channel record."""
    cid = cur.u16()
    schema_id = cur.u16()
    topic, encoding = cur.string(), cur.string()
    meta = cur.string_map()
    return ChannelInfo(cid, topic, encoding, schema_id, meta)


def schema(cur: Cursor) -> SchemaInfo:
    """Parse a Schema record."""
    sid = cur.u16()
    name, encoding = cur.string(), cur.string()
    data = bytes(cur.take(cur.u32()))
    return SchemaInfo(id=sid, name=name, encoding=encoding, data=data)


@dataclasses.dataclass(frozen=True, slots=True)
class MessageIndex:
    """A Message Index record: one channel's messages in the chunk before it."""

    channel_id: int
    count: int
    entries: memoryview
    """(log time, offset) pairs, 16 bytes each."""

    def time_range(self) -> tuple[int, int]:
        """The first and last log time it lists (of a non-empty index)."""
        times = [
            int.from_bytes(self.entries[i : i + 8], "little") for i in range(0, 16 * self.count, 16)
        ]
        return min(times), max(times)


def message_index(body: bytes | memoryview) -> MessageIndex:
    """Parse a Message Index record strictly (its entry list must fill the record exactly)."""
    cur = Cursor(body)
    channel_id, length = cur.u16(), cur.u32()
    if length % 16 or length != cur.left:
        raise Malformed(f"message index of {length} bytes in a record of {len(body)}")
    return MessageIndex(channel_id, length // 16, cur.take(length))


def metadata(body: bytes | memoryview) -> tuple[str, dict[str, str]]:
    """Parse a Metadata record strictly."""
    cur = Cursor(body)
    name = cur.string()
    data = cur.string_map()
    cur.end()
    return name, data


def _summary_record(opcode: int, body: bytes) -> None:
    """Parse a summary-section record strictly (resynchronisation only needs it to be whole)."""
    cur = Cursor(body)
    if opcode == OP_SUMMARY_OFFSET:
        cur.u8(), cur.u64(), cur.u64()
    elif opcode == OP_STATISTICS:
        cur.u64(), cur.u16(), cur.u32(), cur.u32(), cur.u32(), cur.u32(), cur.u64(), cur.u64()
        cur.take(cur.u32())
    elif opcode == OP_METADATA_INDEX:
        cur.u64(), cur.u64(), cur.string()
    elif opcode == OP_CHUNK_INDEX:
        cur.u64(), cur.u64(), cur.u64(), cur.u64()
        cur.take(cur.u32())
        cur.u64(), cur.string(), cur.u64(), cur.u64()
    elif opcode == OP_ATTACHMENT_INDEX:
        cur.u64(), cur.u64(), cur.u64(), cur.u64(), cur.u64(), cur.string(), cur.string()
    cur.end()


RESYNC_OPCODES = frozenset(
    {
        OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX,
        OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET,
        OP_DATA_END,
    }
)  # fmt: skip
"""Records a reader that lost its place may land on. Messages are not among them: inside an
uncompressed chunk they are real records, but not top-level ones; a channel or schema record
counts only when the declarations that start there end in a record that counts on its own
(inside a chunk, a message follows them)."""
MAX_DECLARATIONS = 65536
"""Consecutive channel and schema records a resynchronising reader follows at most."""


def plausible_at(stream: BinaryIO, offset: int, limit: int, size: int) -> bool:
    """Whether a whole, valid record that ends by ``limit`` starts at ``offset``.

    Chunks must decompress to their size and match their CRC, other records must parse exactly
    (a footer must be followed by the trailing magic at the end of the file).
    """
    stream.seek(offset)
    head = stream.read(RECORD_HEAD.size)
    if len(head) < RECORD_HEAD.size:
        return False
    opcode, length = RECORD_HEAD.unpack(head)
    end = offset + RECORD_HEAD.size + length
    if opcode not in RESYNC_OPCODES or length > MAX_RECORD_BYTES or end > limit:
        return False
    try:
        if opcode in (OP_CHANNEL, OP_SCHEMA):
            return _declarations_at(stream, offset, limit, size)
        if opcode == OP_FOOTER:
            return length == 20 and end + len(MAGIC) == size and _tail_magic(stream, end)
        if opcode == OP_DATA_END:
            return length == 4 and _summary_follows(stream, end, size)
        if opcode == OP_CHUNK:
            if not _chunk_head_fits(stream.read(min(length, 64)), length):
                return False
            stream.seek(offset + RECORD_HEAD.size)
            chunk_records(stream.read(length))
            return True
        if opcode == OP_MESSAGE_INDEX:
            prefix = stream.read(6)
            return (
                len(prefix) == 6
                and int.from_bytes(prefix[2:], "little") == length - 6
                and ((length - 6) % 16 == 0)
            )
        if length > MAX_SMALL_RECORD_BYTES:
            return False
        body = stream.read(length)
        if opcode == OP_METADATA:
            metadata(body)
        else:
            _summary_record(opcode, body)
        return True
    except (Malformed, MemoryError):
        return False


_AFTER_DATA_END = frozenset(
    {
        OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS,
        OP_METADATA_INDEX, OP_SUMMARY_OFFSET,
    }
)  # fmt: skip


def _summary_follows(stream: BinaryIO, offset: int, size: int) -> bool:
    """A data end (four bytes of little weight) must be followed by a summary record or footer."""
    stream.seek(offset)
    head = stream.read(RECORD_HEAD.size)
    if len(head) < RECORD_HEAD.size:
        return False
    opcode, length = RECORD_HEAD.unpack(head)
    return opcode in _AFTER_DATA_END and offset + RECORD_HEAD.size + length <= size


def _declarations_at(stream: BinaryIO, offset: int, limit: int, size: int) -> bool:
    """Channel and schema records from ``offset`` that parse exactly, followed by a record that
    ``plausible_at`` accepts on its own (or by ``limit``)."""
    for _ in range(MAX_DECLARATIONS):
        if offset == limit:
            return True
        stream.seek(offset)
        head = stream.read(RECORD_HEAD.size)
        if len(head) < RECORD_HEAD.size:
            return False
        opcode, length = RECORD_HEAD.unpack(head)
        if opcode not in (OP_CHANNEL, OP_SCHEMA):
            return plausible_at(stream, offset, limit, size)
        if length > MAX_SMALL_RECORD_BYTES or offset + RECORD_HEAD.size + length > limit:
            return False
        cur = Cursor(stream.read(length))
        if opcode == OP_CHANNEL:
            channel(cur)
        else:
            schema(cur)
        cur.end()
        offset += RECORD_HEAD.size + length
    return False


def _tail_magic(stream: BinaryIO, end: int) -> bool:
    stream.seek(end)
    return stream.read(len(MAGIC)) == MAGIC


def _chunk_head_fits(prefix: bytes, length: int) -> bool:
    """The fixed fields of a chunk body agree with its record length (checked before reading)."""
    if len(prefix) < 32:
        return False
    size = int.from_bytes(prefix[16:24], "little")
    name_len = int.from_bytes(prefix[28:32], "little")
    if size > MAX_RECORD_BYTES or name_len > 8 or len(prefix) < 40 + name_len:
        return False
    if bytes(prefix[32 : 32 + name_len]).decode("latin-1") not in COMPRESSIONS:
        return False
    records = int.from_bytes(prefix[32 + name_len : 40 + name_len], "little")
    return records == length - 40 - name_len


SCAN_WINDOW_BYTES = 1024 * 1024
"""A resynchronising reader searches the file this much at a time."""
_CANDIDATE = re.compile(rb"(?=[\x02-\x04\x06-\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.DOTALL)
"""Where a record may start: a resynchronisation opcode and a length under 4 GiB."""


def scan_for_record(stream: BinaryIO, start: int, limit: int, size: int) -> int | None:
    """The first offset from ``start`` where ``plausible_at`` holds (None: none by ``limit``)."""
    at = start
    while at < limit:
        stream.seek(at)
        window = stream.read(min(SCAN_WINDOW_BYTES + RECORD_HEAD.size, limit - at))
        for match in _CANDIDATE.finditer(window):
            if match.start() >= SCAN_WINDOW_BYTES:
                break
            if plausible_at(stream, at + match.start(), limit, size):
                return at + match.start()
        at += SCAN_WINDOW_BYTES
    return None
