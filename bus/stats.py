"""Per-key bus statistics (messages, bytes, drops, decode errors), readable in-process."""

from __future__ import annotations

import dataclasses
import threading


@dataclasses.dataclass
class KeyStats:
    """Counters of one key expression in one process."""

    sent: int = 0
    sent_bytes: int = 0
    received: int = 0
    received_bytes: int = 0
    dropped: int = 0  # receive queue full (ring overwrite or FIFO bound)
    decode_errors: int = 0
    skipped: int = 0  # not sent: over the bandwidth budget
    degraded: int = 0  # sent with fewer bits than configured

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dataclasses.asdict(self)


class StatsRegistry:
    """Counters per key; increments are plain attribute updates (cheap enough for hot paths)."""

    def __init__(self) -> None:
        self._keys: dict[str, KeyStats] = {}
        self._lock = threading.Lock()

    def get(self, key: str) -> KeyStats:
        """The counters of ``key`` (created on first use)."""
        stats = self._keys.get(key)
        if stats is None:
            with self._lock:
                stats = self._keys.setdefault(key, KeyStats())
        return stats

    def snapshot(self) -> dict[str, dict[str, int]]:
        """A copy of every key's counters."""
        with self._lock:
            items = list(self._keys.items())
        return {key: stats.as_dict() for key, stats in items}

    def totals(self) -> dict[str, int]:
        """Counters summed over keys."""
        out = KeyStats().as_dict()
        for counters in self.snapshot().values():
            for name, value in counters.items():
                out[name] += value
        return out
