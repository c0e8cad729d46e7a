"""Damaged recordings through the user's commands: info, recover and verify say what was lost.

Real files: simulated episodes written as the world writes its step records (``write_sim_log``),
then damaged the way disks and copies damage files. What each chunk held comes from the
official ``mcap`` library (``replay_fixtures.chunks_of``), not from the reader under test.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from replay_fixtures import (
    ChunkContents,
    act_payload,
    chunks_of,
    declared_outside_chunks,
    step_payload,
)

from agents.cli.replay import main as replay_main
from bus import codec, keys, messages
from configs.record import RecordConfig
from configs.run import load_config
from replay.damage import DamageKind
from replay.dataset import DatasetCounts, load
from replay.errors import ReplayError
from replay.info import render, summarise
from replay.reader import MAGIC, McapLog
from replay.recover import recover
from replay.sim_log import write_sim_log
from replay.sink import McapSink

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "demo.toml"
EPISODES = 6


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Six 12-step episodes in some 40 chunks of about two step records each."""
    cfg = load_config(CONFIG, ["bus.run=dmg", "env.horizon=12", "record.chunk_size=4096"])
    path = tmp_path_factory.mktemp("damage") / "run.mcap"
    write_sim_log(path, cfg, episodes=EPISODES, seed=3)
    return path


@pytest.fixture(scope="module")
def chunks(recording: Path) -> list[ChunkContents]:
    return chunks_of(recording)


def _episodes_in(chunk: ChunkContents) -> set[int]:
    out = set()
    for _, topic, data in chunk.messages:
        if keys.is_step(topic):
            step = codec.decode(data, key=topic)
            assert isinstance(step, messages.Step)
            out.add(step.episode)
    return out


def _flip(raw: bytearray, chunk: ChunkContents, n: int = 50, seed: int = 0) -> None:
    """``n`` random bytes changed inside the chunk's compressed records (its length intact)."""
    rng = random.Random(seed)
    for _ in range(n):
        raw[rng.randrange(chunk.records, chunk.end)] ^= rng.randrange(1, 256)


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, dict]:
    status = replay_main([*argv, "--json"])
    return status, json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_a_damaged_chunk_costs_its_messages_and_episodes_and_nothing_else(
    recording: Path,
    chunks: list[ChunkContents],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    hit = chunks[len(chunks) // 2]
    raw = bytearray(recording.read_bytes())
    _flip(raw, hit)
    damaged, fixed = tmp_path / "damaged.mcap", tmp_path / "fixed.mcap"
    damaged.write_bytes(bytes(raw))
    total = sum(len(c.messages) for c in chunks)
    lost = len(hit.messages)

    status, info = _cli(capsys, "info", str(damaged))
    loss = info["loss"]
    assert status == 0 and not info["complete"]
    assert (loss["damaged_spans"], loss["chunks_lost"], loss["messages_lost"]) == (1, 1, lost)
    assert loss["messages_lost_exact"] and loss["messages_in_file"] == total
    assert loss["topics_lost"] == {keys.step("dmg"): lost}
    assert len(loss["time_ranges_lost_ns"]) == 1 and loss["cut_at"] is None
    assert loss["tail"].startswith("none: the file ends with its summary"), loss["tail"]
    assert info["damage"]["offset"] == hit.start and info["damage"]["kind"] == "damaged"
    text = render(info)
    assert "DAMAGED in the middle" in text and "every other record was read" in text, text
    assert "last flush" not in text and "CUT" not in text, text

    status, rec = _cli(capsys, "recover", str(damaged), "-o", str(fixed))
    assert status == 0 and rec["kept"] == total - lost and rec["lost_messages"] == lost
    assert rec["lost_exact"] and rec["lost_chunks"] == 1 and rec["cut_at"] is None
    assert McapLog(fixed).metadata_dict("hamrl.recovery")["messages_lost"] == str(lost)

    status, ver = _cli(capsys, "verify", str(fixed))
    touched = _episodes_in(hit)
    assert status == 0 and ver["ok"] and ver["mismatch_count"] == 0
    assert ver["episodes"] == EPISODES - len(touched)
    assert {u["episode"] for u in ver["unreadable"]} == touched, ver["unreadable"]
    assert all("read" in u["why"] for u in ver["unreadable"])


def test_verify_names_an_episode_lost_whole(
    recording: Path, chunks: list[ChunkContents], tmp_path: Path
) -> None:
    raw = bytearray(recording.read_bytes())
    hit = [c for c in chunks if 3 in _episodes_in(c)]
    for c in hit:
        _flip(raw, c)
    damaged, fixed = tmp_path / "damaged.mcap", tmp_path / "fixed.mcap"
    damaged.write_bytes(bytes(raw))
    recover(damaged, fixed)
    from replay.verify import verify

    report = verify([fixed])
    touched = set().union(*(_episodes_in(c) for c in hit))
    named = {u["episode"]: u["why"] for u in report.unreadable}
    assert report.ok and set(named) == touched and report.episodes == EPISODES - len(touched)
    assert named[3] == "no step read", named
    assert "dmg/3 (no step read)" in report.line(), report.line()


def test_a_cut_and_an_unreadable_end_are_told_apart(recording: Path, tmp_path: Path) -> None:
    raw = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(raw[: len(raw) // 2])
    tail = summarise(cut)["loss"]["tail"]
    assert tail.startswith("cut at byte") and "after it is lost" in tail, tail
    assert "cut at byte" in recover(cut, tmp_path / "c.mcap").line()

    for name, end in (("noise", random.Random(1).randbytes(len(raw) // 3)), ("zeros", None)):
        ruined = bytearray(raw)
        ruined[-len(raw) // 3 :] = end if end is not None else bytes(len(raw) // 3)
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(bytes(ruined))
        report = summarise(path)
        tail = report["loss"]["tail"]
        assert tail.startswith("unreadable from byte"), f"{name}: {tail}"
        assert "what those bytes held is lost" in tail, tail
        assert "UNREADABLE from byte" in render(report)
        line = recover(path, tmp_path / f"{name}.fixed.mcap").line()
        assert "unreadable from byte" in line and "after the last flush" not in line, line


def test_without_a_summary_the_message_indexes_count_a_lost_chunk(
    recording: Path, chunks: list[ChunkContents], tmp_path: Path
) -> None:
    raw = bytearray(recording.read_bytes())
    start = int.from_bytes(raw[-len(MAGIC) - 20 : -len(MAGIC) - 12], "little")
    hit = chunks[5]
    _flip(raw, hit)
    path = tmp_path / "killed.mcap"
    path.write_bytes(bytes(raw[:start]))  # as a recorder killed after its last flush leaves it
    log = McapLog(path)
    got = log.scan()
    loss = log.loss
    assert got == sum(len(c.messages) for c in chunks) - len(hit.messages)
    assert [d.kind for d in log.damages] == [DamageKind.DAMAGED, DamageKind.NO_SUMMARY]
    assert loss.messages == len(hit.messages) and loss.chunks == 1 and not loss.exact
    assert summarise(path)["loss"]["tail"].startswith("none: all data was read")
    counts = DatasetCounts()
    data = load([path], counts)
    assert counts.lost_messages == len(hit.messages) and counts.lost_chunks == 1
    assert len(data) == counts.transitions > 0


def test_a_damaged_summary_or_magic_costs_nothing(recording: Path, tmp_path: Path) -> None:
    raw = recording.read_bytes()
    total = McapLog(recording).scan()
    start = int.from_bytes(raw[-len(MAGIC) - 20 : -len(MAGIC) - 12], "little")
    summary = bytearray(raw)
    summary[start + 40] ^= 0xFF  # inside the summary: its CRC no longer matches
    magic = bytearray(raw)
    magic[:4] = b"JUNK"
    for name, data, kind in (
        ("summary", summary, DamageKind.NO_SUMMARY),
        ("magic", magic, DamageKind.DAMAGED),
    ):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(bytes(data))
        log = McapLog(path)
        assert log.scan() == total, name
        assert [d.kind for d in log.damages] == [kind], log.damages
        assert log.loss.messages == 0 and log.loss.chunks == 0
    log = McapLog(tmp_path / "summary.mcap")
    log.scan()
    assert log.summary is None and "CRC" in (log.summary_problem or ""), log.summary_problem
    bad = tmp_path / "text.mcap"
    bad.write_bytes(b"JUNK" + raw[4:8] + bytes(64))  # neither a footer nor a header: not MCAP
    with pytest.raises(ReplayError, match="is not an MCAP file"):
        McapLog(bad).scan()


def test_a_killed_recorders_file_names_its_channels_after_the_chunk_declaring_them_is_lost(
    tmp_path: Path,
) -> None:
    path = tmp_path / "rec.mcap"
    sink = McapSink(path, RecordConfig(chunk_size=4096), {})
    for i in range(400):
        key = keys.step("dmg") if i % 10 == 9 else keys.act("dmg", i % 3)
        data = step_payload(i, "dmg") if i % 10 == 9 else act_payload(i, uav=i % 3)
        sink.write(key, 10**9 + i, 10**9 + i, i, data)
        if i % 40 == 39:  # the recorder's timed flush
            sink.flush({"received": i + 1, "written": i + 1, "dropped": 0}, 10**9 + i)
    sink.close({"received": "400", "written": "400", "dropped": "0"})
    chunks = chunks_of(path)
    copies = declared_outside_chunks(path)
    first = chunks[0]
    assert first.declares and first.declares <= set(copies), "each channel is declared again"
    raw = bytearray(path.read_bytes())
    _flip(raw, first)
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(bytes(raw[: int.from_bytes(raw[-28:-20], "little")]))  # no summary
    log = McapLog(killed)
    got = [(m.topic, m.data) for m in log.messages()]
    repeated = max(copies[cid] for cid in first.declares)
    after = [(t, d) for c in chunks if c.start > repeated for _, t, d in c.messages]
    assert got[-len(after) :] == after, "every chunk after the repeated declarations is read"
    before = sum(len(c.messages) for c in chunks[1:] if c.start < repeated)
    assert log.loss.undeclared == before and log.loss.chunks == 1, log.loss.as_dict()
