"""The recorder's file side: MCAP writing with one channel per key, timed flushes and splitting."""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import struct
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from configs.record import RecordConfig
from replay.errors import ReplayError

log = logging.getLogger(__name__)

PROFILE = "hamrl"
LIBRARY = "hamrl-swarm replay"
MESSAGE_ENCODING = "msgpack"
STATS_TOPIC = "_recorder/stats"
"""The recorder's own channel (JSON): its counts at every flush, so a killed recorder's file
still tells what was received and dropped up to its last flush. Never republished."""

COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


MAGIC = b"\x89MCAP0\r\n"
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_OP_MESSAGE = 0x05


class _FastAppend:
    """Appends Message records to an ``mcap`` Writer's open chunk in a tight loop.

    Does exactly what ``Writer.add_message`` does per message (statistics, chunk times, message
    index, the record bytes, closing a full chunk) without building a ``Message`` object and five
    small writes per record. It reaches into the writer's private state, so ``usable()`` checks
    once per process that it produces byte-identical files to ``add_message``; where it does not
    (another ``mcap`` version), the sink falls back to ``add_message``.
    """

    def __init__(self, writer: Writer) -> None:
        self.stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self.chunk = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self.chunk_size = writer._Writer__chunk_size  # type: ignore[attr-defined]
        self.finalize = writer._Writer__finalize_chunk  # type: ignore[attr-defined]
        if self.chunk is None:
            raise TypeError("unchunked writer")

    def add(self, items: Iterable[tuple[int, int, bytes, int, int]]) -> None:
        """Add ``(channel, log_time, data, publish_time, sequence)`` records in order."""
        st, cb, chunk_size = self.stats, self.chunk, self.chunk_size
        counts, indices = st.channel_message_counts, cb.message_indices
        buf = cb.record_writer._buffer
        tell, write, head = buf.tell, buf.write, _MESSAGE_HEAD.pack
        for cid, log_time, data, publish_time, sequence in items:
            if st.message_count == 0 or log_time < st.message_start_time:
                st.message_start_time = log_time
            if log_time > st.message_end_time:
                st.message_end_time = log_time
            counts[cid] += 1
            st.message_count += 1
            if cb.num_messages == 0 or log_time < cb.message_start_time:
                cb.message_start_time = log_time
            if log_time > cb.message_end_time:
                cb.message_end_time = log_time
            index = indices.get(cid)
            if index is None:
                index = indices[cid] = MessageIndex(channel_id=cid, records=[])
            pos = tell()
            index.records.append((log_time, pos))
            cb.num_messages += 1
            write(head(_OP_MESSAGE, 22 + len(data), cid, sequence, log_time, publish_time))
            write(data)
            if pos + 31 + len(data) > chunk_size:
                self.finalize()
                buf = cb.record_writer._buffer
                tell, write = buf.tell, buf.write

    _usable: bool | None = None

    @classmethod
    def usable(cls) -> bool:
        """Whether this ``mcap`` version's writer gives the same bytes both ways (checked once)."""
        if cls._usable is None:
            try:
                cls._usable = _same_bytes_both_ways()
            except Exception as exc:  # private state not as expected: use add_message
                log.debug("fast MCAP append unavailable: %s", exc)
                cls._usable = False
        return cls._usable


def _same_bytes_both_ways() -> bool:
    records = [
        (i % 3 + 1, 10**18 + (i * 7919) % 1000, bytes([i % 251]) * (i % 97), 5 * i, i)
        for i in range(300)
    ]
    out = []
    for fast in (False, True):
        stream = io.BytesIO()
        w = Writer(stream, chunk_size=2048, compression=CompressionType.NONE)
        w.start(profile=PROFILE, library=LIBRARY)
        for topic in ("a", "b", "c"):
            w.register_channel(topic, MESSAGE_ENCODING, 0)
        if fast:
            _FastAppend(w).add(records[:150])
            w.add_message(1, 5, b"x", 6, 7)  # interleaved with the library's own path
            _FastAppend(w).add(records[150:])
        else:
            for cid, log_time, data, publish, seq in records[:150]:
                w.add_message(cid, log_time, data, publish, seq)
            w.add_message(1, 5, b"x", 6, 7)
            for cid, log_time, data, publish, seq in records[150:]:
                w.add_message(cid, log_time, data, publish, seq)
        w.finish()
        out.append(stream.getvalue())
    return out[0] == out[1]


def split_path(output: Path, index: int) -> Path:
    """File ``index`` of a split recording: ``run.mcap`` -> ``run_0000.mcap``, ``run_0001.mcap``."""
    return output.with_name(f"{output.stem}_{index:04d}{output.suffix or '.mcap'}")


class McapSink:
    """Writes recorded messages to one MCAP file, or a numbered series when splitting.

    Not thread-safe: the recorder's writer thread owns it. ``metadata`` (name -> string map) is
    written at the start of every file; ``close(final)`` writes ``final`` as the last metadata.
    """

    def __init__(
        self, output: str | Path, cfg: RecordConfig, metadata: dict[str, dict[str, str]]
    ) -> None:
        self.output = Path(output)
        self.cfg = cfg
        self.metadata = metadata
        self.splitting = cfg.split_bytes > 0 or cfg.split_seconds > 0
        self.files: list[Path] = []
        self.messages_in_file = 0
        self._stream: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._stats_channel = 0
        self._repeated: set[int] = set()
        """Channels whose declaration this file repeats outside the chunks (see ``flush``)."""
        self._file_start_ns = 0
        self._since_size_check = 0
        self.good_offset = 0
        """End of the last chunk handed to the OS in the current file (where ``abandon`` cuts)."""
        self.messages_written = 0
        """Messages added through ``write``/``write_batch`` (all files)."""
        self.messages_safe = 0
        """Of those, the ones before ``good_offset`` or in finished files: kept by ``abandon``."""
        self._open_next()

    # -- files -------------------------------------------------------------------------------
    def _open_next(self) -> None:
        path = split_path(self.output, len(self.files)) if self.splitting else self.output
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._stream = open(path, "wb")  # noqa: SIM115 - owned and closed by this sink
        except OSError as exc:
            raise ReplayError(f"cannot write MCAP file {str(path)!r}: {exc}") from None
        self.files.append(path)
        writer = Writer(
            self._stream,
            chunk_size=self.cfg.chunk_size,
            compression=COMPRESSION[self.cfg.compression],
        )
        writer.start(profile=PROFILE, library=LIBRARY)
        for name, data in self.metadata.items():
            writer.add_metadata(name, data)
        self._stats_channel = writer.register_channel(STATS_TOPIC, "json", 0)
        self._writer = writer
        self._fast = _FastAppend(writer) if _FastAppend.usable() else None
        self._channels = {}
        self._repeated = set()
        self._file_start_ns = 0
        self.messages_in_file = 0
        self._stream.flush()
        self.good_offset = self._stream.tell()

    def _finish_file(self, final: dict[str, str] | None) -> None:
        writer, stream = self._writer, self._stream
        if writer is None or stream is None:
            return
        writer.flush()
        if final is not None:
            writer.add_metadata("hamrl.recorder", final)
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
        stream.close()
        self._writer = self._stream = None
        self.messages_safe = self.messages_written

    # -- writing -----------------------------------------------------------------------------
    def write(
        self, topic: str, log_time: int, publish_time: int, sequence: int, data: bytes
    ) -> None:
        """Add one message; ``sequence`` is kept modulo 2**32 (MCAP's field is 32-bit)."""
        writer = self._writer
        assert writer is not None, "write after close"
        if self.splitting and self.messages_in_file and self._should_split(log_time):
            self.roll(None)
            writer = self._writer
            assert writer is not None
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, 0)
        if not self.messages_in_file:
            self._file_start_ns = log_time
        writer.add_message(channel, log_time, data, publish_time, sequence & 0xFFFFFFFF)
        self.messages_in_file += 1
        self.messages_written += 1

    def write_batch(self, items: Sequence[tuple[str, int, int, int, bytes]]) -> None:
        """Add ``(topic, log_time, publish_time, sequence, data)`` messages in order.

        The same as ``write`` for each, in one tight loop when the file is not being split.
        """
        fast = self._fast
        if fast is None or self.splitting:
            for topic, log_time, publish_time, sequence, data in items:
                self.write(topic, log_time, publish_time, sequence, data)
            return
        if not items:
            return
        writer = self._writer
        assert writer is not None, "write after close"
        channels = self._channels
        for topic, *_ in items:
            if topic not in channels:
                channels[topic] = writer.register_channel(topic, MESSAGE_ENCODING, 0)
        if not self.messages_in_file:
            self._file_start_ns = items[0][1]
        fast.add(
            (channels[topic], log_time, data, publish_time, sequence & 0xFFFFFFFF)
            for topic, log_time, publish_time, sequence, data in items
        )
        self.messages_in_file += len(items)
        self.messages_written += len(items)

    def _should_split(self, log_time: int) -> bool:
        cfg = self.cfg
        if cfg.split_seconds > 0 and log_time - self._file_start_ns >= cfg.split_seconds * 1e9:
            return True
        if cfg.split_bytes > 0:
            self._since_size_check += 1
            if self._since_size_check >= 256:
                self._since_size_check = 0
                assert self._stream is not None
                return self._stream.tell() >= cfg.split_bytes
        return False

    def roll(self, final: dict[str, str] | None) -> None:
        """Finish the current file and start the next one of the series."""
        self._finish_file(final)
        self._open_next()
        log.info("recording continues in %s", self.files[-1])

    def flush(self, stats: dict[str, Any] | None = None, log_time: int = 0) -> None:
        """Close the open chunk and hand it to the OS (a killed process loses nothing before it).

        ``stats`` goes first onto the recorder's stats channel, inside the chunk it flushes.
        """
        writer, stream = self._writer, self._stream
        if writer is None or stream is None:
            return
        if stats is not None:
            writer.add_message(self._stats_channel, log_time, json.dumps(stats).encode(), log_time)
        writer.flush()
        self._repeat_declarations(stream)
        stream.flush()
        self.good_offset = stream.tell()
        self.messages_safe = self.messages_written

    def _repeat_declarations(self, stream: BinaryIO) -> None:
        """Channel records declared since the last flush, again, outside any chunk.

        The writer declares a channel once, inside the chunk of its first message; a file
        without its summary (a killed recorder's) whose early chunk is damaged would otherwise
        lose every later message on the channels that chunk declared. The copies follow the
        chunk they repeat (at most one flush interval later), are identical to it, and cost
        some 60 bytes per channel per file. Written between chunks, after the writer flushed:
        its offsets come from the stream's position, so its index stays right.
        """
        named = {STATS_TOPIC: self._stats_channel, **self._channels}
        fresh = [(topic, cid) for topic, cid in named.items() if cid not in self._repeated]
        if not fresh:
            return
        stream.write(
            b"".join(
                _record(
                    0x04,
                    _channel_body(cid, topic, "json" if topic == STATS_TOPIC else MESSAGE_ENCODING),
                )
                for topic, cid in fresh
            )
        )
        self._repeated.update(cid for _, cid in fresh)

    def close(self, final: dict[str, str] | None = None) -> list[Path]:
        """Finish the last file with its summary; returns every file written."""
        self._finish_file(final)
        return list(self.files)

    def abandon(self, final: dict[str, str]) -> bool:
        """After a failed write (disk full, file size limit): end the file at its last flush.

        Cuts the file back to ``good_offset`` (the end of the last chunk flushed to the OS), then
        appends ``final`` as metadata, a data end and a footer without summary; if even that does
        not fit, leaves the cut prefix (which ``recover`` reads). Returns True when the footer
        was written. Nothing more can be written to this sink afterwards.
        """
        stream, self._writer, self._stream = self._stream, None, None
        if stream is None:
            return False
        with contextlib.suppress(OSError, ValueError):  # its pending buffer cannot be written
            stream.close()
        path, good = self.files[-1], self.good_offset
        tail = _unsummarised_end(final)
        try:
            fd = os.open(path, os.O_WRONLY)
        except OSError as exc:
            log.error("cannot reopen %s to end it: %s", path, exc)
            return False
        try:
            os.ftruncate(fd, good)
            try:
                if os.pwrite(fd, tail, good) != len(tail):
                    raise OSError("short write")
                os.fsync(fd)
                return True
            except OSError as exc:
                log.warning(
                    "no room to end %s with a footer (%s): left at its last flush", path, exc
                )
                os.ftruncate(fd, good)
                return False
        except OSError as exc:
            log.error("cannot cut %s back to its last flush: %s", path, exc)
            return False
        finally:
            os.close(fd)


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _channel_body(cid: int, topic: str, encoding: str) -> bytes:
    """A Channel record's body as the ``mcap`` writer writes it (no schema, no metadata)."""
    return struct.pack("<HH", cid, 0) + _string(topic) + _string(encoding) + struct.pack("<I", 0)


def _unsummarised_end(final: dict[str, str]) -> bytes:
    """Metadata ``hamrl.recorder``, a data end and a footer that says there is no summary."""

    entries = b"".join(_string(k) + _string(v) for k, v in final.items())
    metadata = _string("hamrl.recorder") + struct.pack("<I", len(entries)) + entries
    return (
        _record(0x0C, metadata)
        + _record(0x0F, struct.pack("<I", 0))  # data end, no data section CRC
        + _record(0x02, struct.pack("<QQI", 0, 0, 0))  # footer: no summary, no offsets, no CRC
        + MAGIC
    )
