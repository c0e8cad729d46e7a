"""The recorder's file side: MCAP writing with one channel per key, timed flushes and splitting."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from replay.config import RecordConfig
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
        self._file_start_ns = 0
        self._since_size_check = 0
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
        self._channels = {}
        self._file_start_ns = 0
        self.messages_in_file = 0
        self._stream.flush()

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
        stream.flush()

    def close(self, final: dict[str, str] | None = None) -> list[Path]:
        """Finish the last file with its summary; returns every file written."""
        self._finish_file(final)
        return list(self.files)
