"""What a damaged or cut recording lost: spans of unreadable bytes and what they held.

A reader records one ``Damage`` per span it could not read. ``DAMAGED`` spans lie inside the
file and reading went on after them; a ``CUT`` is a file that ends early (inside a record, or
without its footer), so what would have followed never reached it; an ``UNREADABLE_END`` is
damage that nothing readable follows, in a file without a footer (what it held is unknown);
``NO_SUMMARY`` means every data record was read and only the summary or footer is missing or
unusable. ``Loss`` adds up the
spans for the tools that report them (``replay info``, ``recover``, ``verify``).
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Callable, Sequence
from typing import Any

from replay.records import MessageIndex
from replay.summary import ChunkEntry


class DamageKind(enum.StrEnum):
    """How a span of a file was lost."""

    DAMAGED = "damaged"
    """Unreadable bytes inside the file; reading resumed after them."""
    CUT = "cut"
    """The file ends early: inside a record, or at a record's end without its footer."""
    UNREADABLE_END = "unreadable end"
    """From a damaged record to the end of the file nothing is readable, and no footer."""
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
    def unreadable_end(self) -> Damage | None:
        """The damage that reaches the end of a file without a footer, if there is one."""
        return next((d for d in self.spans if d.kind is DamageKind.UNREADABLE_END), None)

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
        cut, end = self.cut, self.unreadable_end
        return {
            "damaged_spans": len(self.damaged),
            "damaged_bytes": sum(d.bytes for d in self.damaged),
            "cut_at": None if cut is None else cut.offset,
            "unreadable_end_at": None if end is None else end.offset,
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

    def short(self) -> str:
        """Everything lost, briefly (a log line): damage skipped, a cut, a missing summary."""
        parts = []
        if self.damaged or self.undeclared:
            bound = "" if self.exact else " at least"
            parts.append(
                f"{len(self.damaged)} damaged span(s) skipped: lost {self.chunks} chunk(s), "
                f"{self.messages} messages{bound}"
            )
        cut, end, missing = self.cut, self.unreadable_end, self.no_summary
        if cut is not None:
            parts.append(f"cut at byte {cut.offset} ({cut.reason}): what followed is lost")
        elif end is not None:
            parts.append(
                f"unreadable from byte {end.offset} to the end ({end.reason}), no footer: "
                "what those bytes held is lost"
            )
        elif missing is not None:
            parts.append(f"no summary ({missing.reason}): every data record was read")
        return "; ".join(parts) or "complete"

    def middle_line(self, origin_ns: int | None) -> str | None:
        """What the damage inside the file cost, in one sentence (None when there is none)."""
        damaged = self.damaged
        if not damaged:
            return None if not self.undeclared else self._undeclared_line()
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
        undeclared = f"; {self._undeclared_line()}" if self.undeclared else ""
        return (
            f"{spans}: lost {chunks} chunk{'s' if chunks != 1 else ''}, {count} on "
            f"{len(topics)} topic{'s' if len(topics) != 1 else ''}{times}{undeclared}; "
            "every other record was read"
        )

    def _undeclared_line(self) -> str:
        return (
            f"{self.undeclared} messages of intact chunks lost with them: their channels were "
            "declared only in a lost chunk"
        )


class Ledger:
    """The damage a read has met, and which lost chunk the message indexes it meets describe.

    Without an intact summary, a lost chunk's Message Index records (which follow it outside the
    chunk) still say how many messages of which channel it held, and when; an intact chunk's own
    indexes match the counts it was read with and say nothing. With the summary, ``account``
    takes every lost chunk's counts from the chunk index instead.
    """

    def __init__(self, *, indexed: bool) -> None:
        self.spans: list[Damage] = []
        self.indexed = indexed
        self.read_chunks: set[int] = set()
        """Offsets of the chunks read intact."""
        self.undeclared: dict[int, int] = {}
        """Messages in intact chunks on channels no intact record declared, per channel id."""
        self._owner: Damage | None = None
        self._owner_counts_chunk = False
        self._pending: dict[int, int] = {}

    def chunk_read(self, offset: int, counts: dict[int, int]) -> None:
        """An intact chunk at ``offset`` with ``counts`` messages per channel."""
        self.read_chunks.add(offset)
        self._owner, self._pending = None, dict(counts)

    def other_record(self) -> None:
        """Any record but a chunk or a message index ends a chunk's run of message indexes."""
        self._owner, self._pending = None, {}

    def damaged(
        self, offset: int, resume: int, reason: str, kind: DamageKind, *, was_chunk: bool
    ) -> None:
        """Bytes ``offset`` to ``resume`` unreadable; ``was_chunk``: one chunk skipped whole."""
        last = self.spans[-1] if self.spans else None
        if last is not None and last.end == offset and last.kind is kind:
            last.end = resume  # a resynchronisation that landed on more damage: one span
            span = last
        else:
            span = Damage(offset=offset, end=resume, reason=reason, kind=kind)
            self.spans.append(span)
        self._owner = span
        # a chunk skipped whole counts here and the indexes after it say what it held; after a
        # resynchronisation past it, the next run of indexes means one more chunk lost
        self._owner_counts_chunk = not was_chunk
        if was_chunk:
            self._pending = {}
            if not self.indexed:
                span.chunks += 1

    def ended_early(self, offset: int, size: int, reason: str, kind: DamageKind) -> None:
        """Nothing readable from ``offset`` to the end of the file (``size``)."""
        self.spans.append(Damage(offset=offset, end=size, reason=reason, kind=kind))

    def message_index(self, offset: int, index: MessageIndex) -> None:
        """A Message Index record at ``offset``."""
        if self.indexed:
            return  # the chunk index counts lost chunks
        channel_id = index.channel_id
        if self._pending.get(channel_id) == index.count:
            del self._pending[channel_id]  # the index of the intact chunk before it
            return
        owner = self._owner
        if owner is None:  # the index of a chunk this read never met
            owner = Damage(
                offset=offset,
                end=offset,
                reason=f"message index at offset {offset} follows no intact chunk",
                kind=DamageKind.DAMAGED,
            )
            self.spans.append(owner)
            self._owner, self._owner_counts_chunk = owner, True
        if self._owner_counts_chunk:
            owner.chunks += 1
            self._owner_counts_chunk = False
        if index.count:
            owner.lose(channel_id, index.count, *index.time_range())

    def account(self, chunks: Sequence[ChunkEntry]) -> None:
        """Every indexed chunk not read intact is lost, with the counts its index gives."""
        for entry in chunks:
            if entry.start in self.read_chunks:
                continue
            span = next((d for d in self.spans if d.offset <= entry.start < d.end), None)
            if span is None:
                span = Damage(
                    offset=entry.start,
                    end=entry.start + entry.length,
                    reason=f"the chunk at offset {entry.start} was not read",
                    kind=DamageKind.DAMAGED,
                )
                self.spans.append(span)
            span.chunks += 1
            for cid, count in entry.counts.items():
                span.lose(cid, count, entry.start_ns, entry.end_ns)
        self.spans.sort(key=lambda d: d.offset)
