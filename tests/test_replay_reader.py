"""MCAP sink, defensive reader, truncation sweep and recovery (no bus needed)."""

from __future__ import annotations

import contextlib
import json
import random
import struct
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import lz4.frame
import pytest
import zstandard
from fuzzing import examples
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from replay_fixtures import (
    ChunkContents,
    act_payload,
    chunks_of,
    declared_outside_chunks,
    step_payload,
)

from bus import keys
from configs.record import RecordConfig
from replay.errors import ReplayError
from replay.info import summarise
from replay.reader import MAGIC, OP_CHUNK, McapLog
from replay.recover import recover
from replay.sink import STATS_TOPIC, McapSink, split_path

RUN = "unit"


def _write(
    path: Path, n: int, cfg: RecordConfig | None = None, flush_every: int = 0
) -> list[bytes]:
    """n act/step messages with log_time = 1e9 + i ms; returns the payloads in order."""
    sink = McapSink(path, cfg or RecordConfig(chunk_size=4096), {"hamrl.config": {"env": "{}"}})
    out = []
    for i in range(n):
        if i % 10 == 9:
            key, data = keys.step(RUN), step_payload(i, RUN)
        else:
            key, data = keys.act(RUN, i % 3), act_payload(i, uav=i % 3)
        t = 10**9 + i * 10**6
        sink.write(key, t, t - 1000, i, data)
        out.append(data)
        if flush_every and i % flush_every == flush_every - 1:
            sink.flush({"received": i + 1, "written": i + 1, "dropped": 0}, t)
    sink.close({"received": str(n), "written": str(n), "dropped": "0"})
    return out


def _bus(log: McapLog) -> list[bytes]:
    return [m.data for m in log.messages() if m.topic != STATS_TOPIC]


def test_round_trip_keeps_order_times_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    payloads = _write(path, 300, flush_every=50)
    log = McapLog(path)
    msgs = [m for m in log.messages() if m.topic != STATS_TOPIC]
    assert [m.data for m in msgs] == payloads
    assert [m.sequence for m in msgs] == list(range(300))
    assert all(m.publish_time == m.log_time - 1000 for m in msgs)
    assert all(m.message_encoding == "msgpack" for m in msgs)
    assert not log.truncated, log.damage
    assert log.metadata_dict("hamrl.config") == {"env": "{}"}
    assert log.metadata_dict("hamrl.recorder") == {
        "received": "300",
        "written": "300",
        "dropped": "0",
    }
    # one channel per key
    assert sorted({c.topic for c in log.channels.values()} - {STATS_TOPIC}) == sorted(
        {keys.act(RUN, u) for u in range(3)} | {keys.step(RUN)}
    )


def test_the_mcap_library_reads_our_files(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    payloads = _write(path, 200, RecordConfig(compression="lz4", chunk_size=2048))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        got = [m.data for _, ch, m in reader.iter_messages() if ch.topic != STATS_TOPIC]
    assert got == payloads
    assert summary.statistics is not None and summary.statistics.message_count == 200


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_truncation_yields_a_prefix_and_only_replay_error(
    tmp_path: Path, compression: str
) -> None:
    path = tmp_path / "full.mcap"
    payloads = _write(path, 120, RecordConfig(compression=compression, chunk_size=1024), 20)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    offsets = sorted(set(range(0, len(data), max(1, len(data) // 150))) | {len(data) - 1, 1, 9})
    previous = 0
    for offset in offsets:
        cut.write_bytes(data[:offset])
        try:
            log = McapLog(cut)
            got = _bus(log)
        except ReplayError:
            assert offset == 0 or offset < 8, f"cut at {offset}: only a cut magic may raise"
            continue
        assert got == payloads[: len(got)], f"cut at {offset}: not a prefix"
        assert len(got) >= previous, f"cut at {offset}: fewer messages than a shorter cut"
        previous = len(got)
        assert log.truncated, f"cut at {offset} of {len(data)} was not reported as truncated"
    assert previous >= len(payloads) - 20, "the last flushed chunks must survive a cut summary"


def _read_everything(path: Path) -> None:
    """Everything a user can do with a file; only ReplayError may come out, and what recover
    writes the ``mcap`` library reads whole."""
    try:
        log = McapLog(path)
        for m in log.messages():
            assert isinstance(m.data, bytes)
        summarise(path)
        fixed = path.with_suffix(".fixed.mcap")
        report = recover(path, fixed)
    except ReplayError:
        return
    with open(fixed, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == report.kept


def _base(tmp_path_factory: pytest.TempPathFactory, compression: str) -> bytes:
    base = tmp_path_factory.getbasetemp() / f"damage-{compression}.mcap"
    if not base.exists():
        _write(base, 60, RecordConfig(chunk_size=1024, compression=compression), 10)
    return base.read_bytes()


def _first_chunk_data(raw: bytes) -> int:
    """Offset of the first chunk's compressed records (where a zstd or lz4 frame starts)."""
    offset = len(MAGIC)
    while True:
        opcode, length = struct.unpack_from("<BQ", raw, offset)
        if opcode == OP_CHUNK:
            body = offset + 9
            name_len = struct.unpack_from("<I", raw, body + 28)[0]
            return body + 32 + name_len + 8
        offset += 9 + length


compressions = st.sampled_from(["zstd", "lz4", "none"])
edits = st.lists(st.tuples(st.integers(0, 2**20), st.integers(0, 255)), min_size=1, max_size=8)


@settings(max_examples=examples(60))
@given(compression=compressions, edits=edits, keep=st.floats(0, 1))
def test_damaged_bytes_raise_nothing_but_replay_error(
    tmp_path_factory: pytest.TempPathFactory,
    compression: str,
    edits: list[tuple[int, int]],
    keep: float,
) -> None:
    raw = bytearray(_base(tmp_path_factory, compression))
    for pos, value in edits:
        raw[pos % len(raw)] = value
    target = tmp_path_factory.getbasetemp() / "damaged.mcap"
    target.write_bytes(bytes(raw[: int(keep * len(raw))]))
    _read_everything(target)


@settings(max_examples=examples(100))
@given(
    compression=st.sampled_from(["zstd", "lz4"]),
    edits=st.lists(st.tuples(st.integers(0, 31), st.integers(0, 255)), min_size=1, max_size=4),
)
# found by the draws above (mcap#1220): a frame header byte that makes the frame claim
# 2**62+ bytes, on which zstandard and lz4 allocate the claim and raise MemoryError
@example(compression="zstd", edits=[(4, 0xC0)])
@example(compression="lz4", edits=[(11, 179)])
@example(compression="lz4", edits=[(13, 229)])
def test_damaged_frame_headers_raise_nothing_but_replay_error(
    tmp_path_factory: pytest.TempPathFactory, compression: str, edits: list[tuple[int, int]]
) -> None:
    raw = bytearray(_base(tmp_path_factory, compression))
    start = _first_chunk_data(raw)
    for pos, value in edits:
        raw[start + pos] = value
    target = tmp_path_factory.getbasetemp() / "damaged-frame.mcap"
    target.write_bytes(bytes(raw))
    _read_everything(target)


def _one_chunk_file(path: Path, compression: str, frame: bytes, size: int) -> Path:
    """A minimal MCAP file: header, one chunk holding ``frame`` (claiming ``size``), footer."""

    def record(opcode: int, body: bytes) -> bytes:
        return struct.pack("<BQ", opcode, len(body)) + body

    def string(text: str) -> bytes:
        return struct.pack("<I", len(text)) + text.encode()

    chunk = struct.pack("<QQQI", 0, 0, size, 0) + string(compression)
    chunk += struct.pack("<Q", len(frame)) + frame
    path.write_bytes(
        MAGIC
        + record(0x01, string("") + string("test"))
        + record(OP_CHUNK, chunk)
        + record(0x02, struct.pack("<QQI", 0, 0, 0))
        + MAGIC
    )
    return path


def _chunk_damage(path: Path) -> str:
    log = McapLog(path)
    assert list(log.messages()) == []
    assert log.damage is not None, "a chunk that cannot be decompressed must be reported"
    return log.damage.reason


def _zstd_claiming(claim: int, data: bytes = b"x" * 1000) -> bytes:
    frame = zstandard.ZstdCompressor().compress(data)
    assert frame[4] == 0x60, "expected a single-segment frame with a 2-byte content size"
    # frame header descriptor 0xE0: single segment, 8-byte content size
    forged = frame[:4] + bytes([0xE0]) + claim.to_bytes(8, "little") + frame[7:]
    assert zstandard.frame_content_size(forged) == claim
    return forged


def _lz4_claiming(claim: int, data: bytes = b"x" * 1000) -> bytes:
    frame = lz4.frame.compress(data, store_size=True)
    for checksum in range(256):  # the header checksum byte that makes the forged header valid
        forged = frame[:6] + claim.to_bytes(8, "little") + bytes([checksum]) + frame[15:]
        with contextlib.suppress(RuntimeError):
            if lz4.frame.get_frame_info(forged)["content_size"] == claim:
                return forged
    raise AssertionError("no header checksum validates the forged lz4 frame")


@pytest.mark.parametrize("forge", [_zstd_claiming, _lz4_claiming], ids=["zstd", "lz4"])
@pytest.mark.parametrize("size", [1000, 2**29])
def test_frames_claiming_huge_sizes_are_damage_not_memory_errors(
    tmp_path: Path, forge: Callable[[int], bytes], size: int
) -> None:
    compression = "zstd" if forge is _zstd_claiming else "lz4"
    for claim in (2**62, 2**29):
        reason = _chunk_damage(
            _one_chunk_file(tmp_path / "f.mcap", compression, forge(claim), size)
        )
        assert "damaged" in reason, reason


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_frames_that_overrun_or_trail_their_chunk_are_damage(
    tmp_path: Path, compression: str
) -> None:
    data = b"abc" * 1000
    if compression == "zstd":
        # no content size in the header: only the bounded read can notice the overrun
        frame = zstandard.ZstdCompressor(write_content_size=False).compress(data)
    else:
        frame = lz4.frame.compress(data, store_size=False)
    over = _chunk_damage(_one_chunk_file(tmp_path / "o.mcap", compression, frame, len(data) - 1))
    assert "more than the" in over, over
    short = _chunk_damage(_one_chunk_file(tmp_path / "s.mcap", compression, frame[:-7], len(data)))
    assert "damaged" in short, short
    trail = _chunk_damage(
        _one_chunk_file(tmp_path / "t.mcap", compression, frame + b"junk", len(data))
    )
    assert "damaged" in trail, trail


_MEMORY_CHILD = """
import resource, sys
from replay.reader import McapLog
vm = int(next(l.split()[1] for l in open("/proc/self/status") if l.startswith("VmSize:"))) * 1024
hard = resource.getrlimit(resource.RLIMIT_AS)[1]
resource.setrlimit(resource.RLIMIT_AS, (vm + 256 * 2**20, hard))
log = McapLog(sys.argv[1])
print(len(list(log.messages())), log.damage.reason if log.damage else "intact")
"""


def test_a_chunk_larger_than_free_memory_is_damage(tmp_path: Path) -> None:
    # a real 512 MiB chunk of zeros (about 20 kB compressed) read with 256 MiB of address space left
    size = 512 * 2**20
    compressor = zstandard.ZstdCompressor(level=1).compressobj(size=size)
    zeros = bytes(2**20)
    frame = b"".join(compressor.compress(zeros) for _ in range(512)) + compressor.flush()
    path = _one_chunk_file(tmp_path / "big.mcap", "zstd", frame, size)
    done = subprocess.run(
        [sys.executable, "-c", _MEMORY_CHILD, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).parent.parent,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "does not fit in memory" in done.stdout, done.stdout


def test_not_an_mcap_file_is_one_replay_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(ReplayError, match="is not an MCAP file"):
        McapLog(bad).scan()
    with pytest.raises(ReplayError, match="does not exist"):
        McapLog(tmp_path / "missing.mcap")


def test_recover_rebuilds_an_indexed_file_and_reports_the_loss(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    payloads = _write(path, 200, RecordConfig(chunk_size=100_000), flush_every=40)
    data = path.read_bytes()
    # cut inside the last chunk's bytes: the tail after the 4th flush is lost
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 2000])
    report = recover(cut, tmp_path / "fixed.mcap")
    assert not report.was_complete and report.lost_after_last_flush
    fixed = McapLog(tmp_path / "fixed.mcap")
    got = _bus(fixed)
    assert not fixed.truncated, fixed.damage
    assert got == payloads[: len(got)] and len(got) >= 120
    assert report.bus_messages == len(got)
    assert report.lost_known == 0  # everything written by the last flush survived
    meta = fixed.metadata_dict("hamrl.recovery")
    assert meta is not None and meta["kept"] == str(report.kept)
    with open(tmp_path / "fixed.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None and summary.chunk_indexes, "recovered file must be indexed"
    info = summarise(cut)
    assert not info["complete"] and "last flush" in info["loss"]["tail"]
    assert info["recorder"]["source"] == "last flush"


def test_recover_of_a_complete_file_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    payloads = _write(path, 50)
    report = recover(path, tmp_path / "copy.mcap")
    assert report.was_complete and report.lost_known == 0 and not report.lost_after_last_flush
    assert _bus(McapLog(tmp_path / "copy.mcap")) == payloads


def test_split_by_size_writes_a_numbered_series(tmp_path: Path) -> None:
    out = tmp_path / "rec.mcap"
    payloads = _write(out, 3000, RecordConfig(chunk_size=4096, split_bytes=20_000))
    files = sorted(tmp_path.glob("rec_*.mcap"))
    assert len(files) >= 2 and files[0] == split_path(out, 0)
    got = [d for f in files for d in _bus(McapLog(f))]
    assert got == payloads
    assert all(McapLog(f).metadata_dict("hamrl.config") for f in files)


def test_info_counts_topics_gaps_and_ages(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    sink = McapSink(path, RecordConfig(), {})
    for i in [0, 1, 2, 5, 6]:  # seq 3 and 4 missing
        t = 10**9 + i * 10**8
        sink.write(keys.act(RUN, 0), t, t - 2_000_000, i, act_payload(i))
    sink.close({"received": "5", "written": "5", "dropped": "0"})
    report = summarise(path)
    row = report["topics"][keys.act(RUN, 0)]
    assert row["count"] == 5 and row["sequence_gaps"] == 2
    assert row["age_ms"]["p50"] == pytest.approx(2.0)
    assert report["duration_s"] == pytest.approx(0.6)
    assert report["complete"] and report["recorder"]["dropped"] == 0
    json.dumps(report)  # --json must serialise


# -- damage inside a file: what it costs ------------------------------------------------------
def _chunked(tmp_path_factory: pytest.TempPathFactory, compression: str) -> Path:
    """400 messages in some 60 chunks (a flush every 25), shared by the draws below."""
    base = tmp_path_factory.getbasetemp() / f"chunked-{compression}.mcap"
    if not base.exists():
        _write(base, 400, RecordConfig(chunk_size=2048, compression=compression), 25)
    return base


_CHUNKS: dict[Path, list[ChunkContents]] = {}


def _contents(path: Path) -> list[ChunkContents]:
    if path not in _CHUNKS:
        _CHUNKS[path] = chunks_of(path)
    return _CHUNKS[path]


def _read(path: Path) -> tuple[McapLog, list[tuple[str, bytes]]]:
    log = McapLog(path)
    return log, [(m.topic, m.data) for m in log.messages()]


def _recovered_by_the_mcap_library(damaged: Path, tmp: Path) -> list[tuple[str, bytes]]:
    """Recover ``damaged``, then read the new file with the official ``mcap`` library."""
    fixed = tmp / "recovered.mcap"
    report = recover(damaged, fixed)
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        got = [(ch.topic, m.data) for _, ch, m in reader.iter_messages()]
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == report.kept == len(got)
    return got


def _summary_start(raw: bytes) -> int:
    return int.from_bytes(raw[-len(MAGIC) - 20 : -len(MAGIC) - 12], "little")


@settings(max_examples=examples(60))
@given(
    compression=compressions,
    which=st.integers(0, 10**6),
    edits=st.lists(st.tuples(st.integers(0, 2**31), st.integers(1, 255)), min_size=1, max_size=8),
    indexed=st.booleans(),
)
def test_a_damaged_chunk_costs_that_chunk_and_nothing_else(
    tmp_path_factory: pytest.TempPathFactory,
    compression: str,
    which: int,
    edits: list[tuple[int, int]],
    indexed: bool,
) -> None:
    source = _chunked(tmp_path_factory, compression)
    chunks = _contents(source)
    raw = bytearray(source.read_bytes())
    hit = chunks[which % len(chunks)]
    for pos, delta in edits:  # inside its compressed records: the length field stays intact
        raw[hit.records + pos % (hit.end - hit.records)] ^= delta
    if not indexed:  # as a recorder killed after its last flush leaves it: no summary
        raw = raw[: _summary_start(bytes(raw))]
    target = tmp_path_factory.getbasetemp() / "one-chunk.mcap"
    target.write_bytes(bytes(raw))
    log, got = _read(target)
    everything = [(t, d) for c in chunks for _, t, d in c.messages]
    if log.loss.chunks == 0:  # an edit the decoder and the CRC cannot see: the chunk is intact
        assert got == everything and not log.loss.damaged
        return
    declared_elsewhere = set().union(*(c.declares for c in chunks if c is not hit))
    # without the summary, a channel declared only in the lost chunk is named again by the
    # recorder's copy of its declaration outside the chunks, from where that copy is on
    unnamed = set() if indexed else hit.declares - declared_elsewhere
    copies = declared_outside_chunks(source)

    def named(cid: int, chunk: ChunkContents) -> bool:
        return cid not in unnamed or copies.get(cid, len(raw)) < chunk.start

    expected = [(t, d) for c in chunks if c is not hit for cid, t, d in c.messages if named(cid, c)]
    assert got == expected, f"chunk at {hit.start}: other chunks' messages were lost"
    loss = log.loss
    undeclared = sum(not named(cid, c) for c in chunks if c is not hit for cid, _, _ in c.messages)
    assert (loss.chunks, loss.undeclared) == (1, undeclared), loss.as_dict()
    assert loss.messages == len(hit.messages) + undeclared, loss.as_dict()
    assert loss.exact == indexed and [d.offset for d in loss.damaged] == [hit.start]
    assert loss.cut is None and loss.unreadable_end is None, "a damaged chunk is not a cut"
    report = summarise(target)
    assert "last flush" not in report["loss"]["tail"] and "cut" not in report["loss"]["tail"]
    assert _recovered_by_the_mcap_library(target, tmp_path_factory.getbasetemp()) == got


def _subsequence(part: list[tuple[str, bytes]], whole: list[tuple[str, bytes]]) -> bool:
    found = iter(whole)
    return all(any(item == other for other in found) for item in part)


@settings(max_examples=examples(60))
@given(
    compression=compressions,
    at=st.integers(0, 2**31),
    span=st.integers(1, 4096),
    seed=st.integers(0, 2**32 - 1),
)
def test_an_overwritten_span_costs_only_the_chunks_it_touches(
    tmp_path_factory: pytest.TempPathFactory, compression: str, at: int, span: int, seed: int
) -> None:
    source = _chunked(tmp_path_factory, compression)
    chunks = _contents(source)
    raw = bytearray(source.read_bytes())
    at %= len(raw)
    raw[at : at + span] = random.Random(seed).randbytes(span)[: len(raw) - at]
    target = tmp_path_factory.getbasetemp() / "overwritten.mcap"
    target.write_bytes(bytes(raw))
    log, got = _read(target)
    everything = [(t, d) for c in chunks for _, t, d in c.messages]
    untouched = [c for c in chunks if c.end <= at or c.start >= at + span]
    kept = [(t, d) for c in untouched for _, t, d in c.messages]
    assert _subsequence(kept, got), f"overwrite at {at}+{span}: an untouched chunk was lost"
    assert _subsequence(got, everything), f"overwrite at {at}+{span}: read what was not there"
    assert len(everything) - len(got) <= log.loss.messages or not log.loss.exact
    if log.summary is not None:  # the index counts exactly what was lost
        assert log.loss.messages == len(everything) - len(got), log.loss.as_dict()
    tail = summarise(target)["loss"]["tail"]
    assert not tail.startswith("cut at"), f"overwrite at {at}+{span} is not a cut: {tail}"
    assert _recovered_by_the_mcap_library(target, tmp_path_factory.getbasetemp()) == got
