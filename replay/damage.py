"""What a damaged or cut recording lost: spans of unreadable bytes and what they held.

A reader records one ``Damage`` per span it could not read. ``DAMAGED`` spans lie inside the
file and reading went on after them; a ``CUT`` is a file that ends early (inside a record, or
without its footer), so what would have followed never reached it; ``NO_SUMMARY`` means every
data record was read and only the summary or footer is missing or unusable. ``Loss`` adds up the
spans for the tools that report them (``replay info``, ``recover``, ``verify``).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable
from typing import Any


class DamageKind(enum.StrEnum):
    """How a span of a file was lost."""

    DAMAGED = "damaged"
    """Unreadable bytes inside the file; reading resumed after them."""
    CUT = "cut"
    """The file ends early: inside a record, or without its footer."""
    NO_SUMMARY = "no summary"
    """Every data record was read; only the summary or footer is missing or unusable."""


@dataclasses.dataclass(slots=True, kw_only=True)
class Damage:
    """One span of a file that could not be read, and what is known to have been in it."""

    offset: int
    """First byte of the span (the start of the first record that failed)."""
    end: int
    """First byte read again after it (the file size for a cut)."""
    reason: str
    kind: DamageKind
    chunks: int = 0
    """Chunks lost in the span."""
    messages: int = 0
    """Messages known to be lost in it (from the chunk index, else from message indexes)."""
    channels: dict[int, int] = dataclasses.field(default_factory=dict)
    """Of those, per channel id."""
    start_ns: int | None = None
    end_ns: int | None = None
    """Log times of the first and last message known to be lost in it."""

    @property
    def data_complete(self) -> bool:
        """True when every data record was read and only the summary or footer is missing."""
        return self.kind is DamageKind.NO_SUMMARY

    @property
    def bytes(self) -> int:
        """Length of the span."""
        return self.end - self.offset

    def lose(self, channel_id: int, count: int, start_ns: int, end_ns: int) -> None:
        """Count ``count`` messages of ``channel_id`` logged between the two times as lost."""
        if count <= 0:
            return
        self.messages += count
        self.channels[channel_id] = self.channels.get(channel_id, 0) + count
        self.start_ns = start_ns if self.start_ns is None else min(self.start_ns, start_ns)
        self.end_ns = end_ns if self.end_ns is None else max(self.end_ns, end_ns)

    def as_dict(self, topic: Callable[[int], str]) -> dict[str, Any]:
        """Plain data (``replay info --json``): channel ids named by ``topic``."""
        return {
            "kind": str(self.kind),
            "offset": self.offset,
            "end": self.end,
            "bytes": self.bytes,
            "reason": self.reason,
            "chunks": self.chunks,
            "messages": self.messages,
            "topics": _by_topic(self.channels, topic),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
        }


def _by_topic(channels: dict[int, int], topic: Callable[[int], str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for cid, count in channels.items():
        name = topic(cid)
        out[name] = out.get(name, 0) + count
    return dict(sorted(out.items()))


@dataclasses.dataclass(frozen=True, slots=True, kw_only=True)
class Loss:
    """Everything a read of one file knows it could not deliver."""

    spans: tuple[Damage, ...]
    messages_read: int
    """Messages delivered (every topic, the recorder's stats included)."""
    messages_in_file: int | None
    """Messages the summary's statistics say the file holds (None without a summary)."""
    exact: bool
    """True when the lost counts come from an intact chunk index (else they are a lower bound)."""
    undeclared: int
    """Messages in intact chunks on channels whose declaration was in a lost chunk."""
    topic: Callable[[int], str] = dataclasses.field(repr=False, compare=False)

    @property
    def damaged(self) -> tuple[Damage, ...]:
        """The spans inside the file (reading resumed after each)."""
        return tuple(d for d in self.spans if d.kind is DamageKind.DAMAGED)

    @property
    def cut(self) -> Damage | None:
        """The span where the file ends early, if it does."""
        return next((d for d in self.spans if d.kind is DamageKind.CUT), None)

    @property
    def no_summary(self) -> Damage | None:
        """The span saying the summary or footer is missing or unusable, if one does."""
        return next((d for d in self.spans if d.kind is DamageKind.NO_SUMMARY), None)

    @property
    def chunks(self) -> int:
        return sum(d.chunks for d in self.spans)

    @property
    def messages(self) -> int:
        """Messages known to be lost: in lost chunks, and on undeclared channels."""
        return sum(d.messages for d in self.spans) + self.undeclared

    def topics(self) -> dict[str, int]:
        """Lost messages per topic (a channel declared only in a lost chunk by its id)."""
        merged: dict[int, int] = {}
        for d in self.spans:
            for cid, count in d.channels.items():
                merged[cid] = merged.get(cid, 0) + count
        return _by_topic(merged, self.topic)

    def time_ranges(self) -> list[tuple[int, int]]:
        """Log-time ranges of the lost messages, merged where they overlap."""
        ranges = sorted(
            (d.start_ns, d.end_ns)
            for d in self.spans
            if d.start_ns is not None and d.end_ns is not None
        )
        out: list[tuple[int, int]] = []
        for start, end in ranges:
            if out and start <= out[-1][1]:
                out[-1] = (out[-1][0], max(out[-1][1], end))
            else:
                out.append((start, end))
        return out

    def as_dict(self) -> dict[str, Any]:
        """Plain data (``replay info --json``, ``recover --json``)."""
        cut = self.cut
        return {
            "damaged_spans": len(self.damaged),
            "damaged_bytes": sum(d.bytes for d in self.damaged),
            "cut_at": None if cut is None else cut.offset,
            "summary_missing": self.no_summary is not None,
            "chunks_lost": self.chunks,
            "messages_lost": self.messages,
            "messages_lost_exact": self.exact,
            "messages_read": self.messages_read,
            "messages_in_file": self.messages_in_file,
            "messages_on_undeclared_channels": self.undeclared,
            "topics_lost": self.topics(),
            "time_ranges_lost_ns": [list(r) for r in self.time_ranges()],
            "spans": [d.as_dict(self.topic) for d in self.spans],
        }

    def middle_line(self, origin_ns: int | None) -> str | None:
        """What the damage inside the file cost, in one sentence (None when there is none)."""
        damaged = self.damaged
        if not damaged:
            return None
        where = ", ".join(f"{d.bytes} B at byte {d.offset}" for d in damaged[:3])
        if len(damaged) > 3:
            where += f", +{len(damaged) - 3} more"
        spans = f"{len(damaged)} damaged span{'s' if len(damaged) > 1 else ''} ({where})"
        lost = sum(d.messages for d in damaged)
        count = f"{lost} messages" + (
            " (from the chunk index)" if self.exact else " at least (from the message indexes)"
        )
        topics = {t for d in damaged for t in _by_topic(d.channels, self.topic)}
        times = ""
        ranges = [(d.start_ns, d.end_ns) for d in damaged if d.start_ns is not None]
        if ranges and origin_ns is not None:
            first = min(r[0] for r in ranges if r[0] is not None)
            last = max(r[1] for r in ranges if r[1] is not None)
            times = (
                f", log time +{(first - origin_ns) / 1e9:.3f} s "
                f"to +{(last - origin_ns) / 1e9:.3f} s"
            )
        chunks = sum(d.chunks for d in damaged)
        return (
            f"{spans}: lost {chunks} chunk{'s' if chunks != 1 else ''}, {count} on "
            f"{len(topics)} topic{'s' if len(topics) != 1 else ''}{times}; "
            "every other record was read"
        )
