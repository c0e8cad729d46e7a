"""MCAP sink, defensive reader, truncation sweep and recovery (no bus needed)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from bus import keys
from replay.config import RecordConfig
from replay.errors import ReplayError
from replay.info import summarise
from replay.reader import McapLog
from replay.recover import recover
from replay.sink import STATS_TOPIC, McapSink, split_path
from replay.testing import act_payload, step_payload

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


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_damaged_bytes_raise_nothing_but_replay_error(tmp_path_factory, data) -> None:  # type: ignore[no-untyped-def]
    base = tmp_path_factory.getbasetemp() / "damage.mcap"
    if not base.exists():
        _write(base, 60, RecordConfig(chunk_size=1024), 10)
    raw = bytearray(base.read_bytes())
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(raw) - 1))
        raw[pos] = data.draw(st.integers(0, 255))
    raw = raw[: data.draw(st.integers(0, len(raw)))]
    target = base.with_name("damaged.mcap")
    target.write_bytes(bytes(raw))
    try:
        log = McapLog(target)
        for m in log.messages():
            assert isinstance(m.data, bytes)
        summarise(target)
    except ReplayError:
        pass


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
