"""What a recording holds: duration, per-topic counts, bytes, rates, ages, bandwidth and losses."""

from __future__ import annotations

import contextlib
import json
import math
from array import array
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from bus import keys
from replay.errors import ReplayError
from replay.reader import McapLog
from replay.sink import STATS_TOPIC

RECORDER_META = "hamrl.recorder"


def _quantiles_ms(ages_ns: array) -> dict[str, float]:
    if not ages_ns:
        return {}
    a = np.frombuffer(ages_ns, dtype=np.int64).astype(np.float64) / 1e6
    return {
        "mean": round(float(a.mean()), 3),
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
    }


def _gaps(seqs: array) -> int:
    """Sequence numbers missing between a topic's first and last (per topic, one sender)."""
    if len(seqs) < 2:
        return 0
    s = np.unique(np.frombuffer(seqs, dtype=np.int64))
    return int(s[-1] - s[0] + 1 - len(s))


def _step_ages(data: bytes, topic: str, sink: array) -> bool:
    from bus import codec

    try:
        step = codec.decode(data, key=topic)
    except Exception:  # a bad step record is counted as undecodable, never a crash
        return False
    ages = getattr(step, "msg_age", None)
    if ages is not None:
        sink.extend(int(x) for x in np.asarray(ages).reshape(-1))
    return True


def summarise(path: str | Path, *, bin_s: float = 1.0, progress: bool = False) -> dict[str, Any]:
    """The ``replay info`` report of one file as plain data (the ``--json`` output)."""
    if not bin_s > 0:
        raise ReplayError(f"--bin {bin_s!r} is not allowed: expected seconds > 0")
    log = McapLog(path)
    per_topic: dict[str, dict[str, Any]] = {}
    ages: dict[str, array] = defaultdict(lambda: array("q"))
    seqs: dict[str, array] = defaultdict(lambda: array("q"))
    link_bins: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    step_ages = array("q")
    bad_steps = 0
    last_step_ns: int | None = None
    silence = (0, 0, 0)  # (ns, from, to): the longest wait between two step records received
    last_stats: dict[str, Any] | None = None
    first = last = None
    bar = tqdm(total=log.size, unit="B", unit_scale=True, disable=not progress, desc="reading")
    log.on_progress = lambda offset: bar.update(offset - bar.n)
    for m in log.messages():
        if m.topic == STATS_TOPIC:
            with contextlib.suppress(ValueError):
                last_stats = json.loads(m.data)
            continue
        if first is None:
            first = m.log_time
        last = m.log_time
        row = per_topic.get(m.topic)
        if row is None:
            row = per_topic[m.topic] = {"count": 0, "bytes": 0, "first_ns": m.log_time}
        row["count"] += 1
        row["bytes"] += len(m.data)
        row["last_ns"] = m.log_time
        ages[m.topic].append(m.log_time - m.publish_time)
        seqs[m.topic].append(m.sequence)
        link_bins[keys.link_class(m.topic)][int((m.log_time - first) // (bin_s * 1e9))] += len(
            m.data
        )
        if keys.is_step(m.topic):
            if last_step_ns is not None and m.log_time - last_step_ns > silence[0]:
                silence = (m.log_time - last_step_ns, last_step_ns, m.log_time)
            last_step_ns = m.log_time
            if not _step_ages(m.data, m.topic, step_ages):
                bad_steps += 1
    bar.close()
    duration_s = (last - first) / 1e9 if first is not None and last is not None else 0.0
    topics = {}
    for topic, row in sorted(per_topic.items()):
        span = max(duration_s, 1e-9)
        topics[topic] = {
            "count": row["count"],
            "bytes": row["bytes"],
            "rate_hz": round(row["count"] / span, 3) if duration_s else 0.0,
            "bytes_per_s": round(row["bytes"] / span, 1) if duration_s else 0.0,
            "sequence_gaps": _gaps(seqs[topic]),
            "age_ms": _quantiles_ms(ages[topic]),
        }
    n_bins = int(duration_s // bin_s) + 1 if first is not None else 0
    bandwidth = {
        cls: [round(bins.get(i, 0) / bin_s, 1) for i in range(n_bins)]
        for cls, bins in sorted(link_bins.items())
    }
    final = log.metadata_dict(RECORDER_META)
    recorder = _recorder_counts(final, last_stats)
    messages = sum(t["count"] for t in topics.values())
    report: dict[str, Any] = {
        "file": str(log.path),
        "bytes": log.size,
        "complete": not log.truncated,
        "damage": None if log.damage is None else _first_damage(log),
        "library": log.library,
        "profile": log.profile,
        "start_ns": first,
        "end_ns": last,
        "duration_s": round(duration_s, 6),
        "messages": messages,
        "chunks": log.chunks,
        "topics": topics,
        "bandwidth_bytes_per_s": {"bin_s": bin_s, **bandwidth},
        "step_msg_age": _step_age_summary(step_ages),
        "step_silence": {}
        if not silence[0]
        else {"longest_s": round(silence[0] / 1e9, 6), "from_ns": silence[1], "to_ns": silence[2]},
        "undecodable_steps": bad_steps,
        "sequence_gaps": sum(t["sequence_gaps"] for t in topics.values()),
        "recorder": recorder,
        "loss": _loss(log, recorder, messages, first),
        "metadata": {name: data for name, data in log.metadata if name != RECORDER_META},
    }
    return report


def _step_age_summary(step_ages: array) -> dict[str, float]:
    if not step_ages:
        return {}
    a = np.frombuffer(step_ages, dtype=np.int64)
    return {"mean": round(float(a.mean()), 3), "max": int(a.max()), "count": int(a.size)}


def _recorder_counts(
    final: dict[str, str] | None, last_stats: dict[str, Any] | None
) -> dict[str, Any] | None:
    if final is not None:
        try:
            return {"source": "final", **{k: int(v) for k, v in final.items()}}
        except ValueError:
            return {"source": "final", **final}
    if last_stats is not None:
        return {"source": "last flush", **last_stats}
    return None


def _first_damage(log: McapLog) -> dict[str, Any]:
    """The first unreadable span (``damage`` of ``--json``; ``loss.spans`` lists them all)."""
    first = log.damage
    assert first is not None
    return {
        "kind": str(first.kind),
        "offset": first.offset,
        "reason": first.reason,
        "data_complete": first.data_complete,
        "unread_bytes": sum(d.bytes for d in log.damages),
    }


def _loss(
    log: McapLog, recorder: dict[str, Any] | None, messages: int, origin_ns: int | None
) -> dict[str, Any]:
    """What is known to be lost, and how: queue drops, damaged spans, a cut tail, gaps upstream.

    ``middle`` says what damage inside the file cost (reading went on after it); ``tail`` says
    how the file ends. ``messages`` counts bus messages read (the recorder's stats excluded).
    """
    dropped = int(recorder.get("dropped", 0)) if recorder else 0
    unwritten = int(recorder.get("unwritten", 0)) if recorder else 0
    loss = log.loss
    out: dict[str, Any] = {"dropped_by_recorder": dropped, "unwritten_by_recorder": unwritten}
    out.update(loss.as_dict())
    lost_times = [start for start, _ in loss.time_ranges()]
    origin = min([t for t in (origin_ns, *lost_times) if t is not None], default=None)
    out["middle"] = loss.middle_line(origin) or "none"
    middle_bus = loss.undeclared + sum(
        count
        for d in loss.damaged
        for cid, count in d.channels.items()
        if log.topic_of(cid) != STATS_TOPIC
    )
    missing = loss.no_summary
    end = loss.cut or loss.unreadable_end
    if unwritten and end is None:
        out["tail"] = (
            f"{unwritten} message(s) received when a write failed (disk full or file size "
            "limit) and everything after them are lost; the file ends at its last flush"
        )
    elif end is None and missing is None:
        out["tail"] = "none: the file ends with its summary and footer"
    elif end is None:
        assert missing is not None
        out["tail"] = (
            f"none: all data was read, only the summary or footer is missing ({missing.reason})"
        )
    else:
        written = int(recorder.get("written", 0)) if recorder else None
        received = int(recorder.get("received", 0)) if recorder else None
        out["messages_written_at_last_flush"] = written
        out["messages_received_at_last_flush"] = received
        here = "here" if not middle_bus else "here or counted in the damaged spans"
        if end is loss.cut:
            where = f"cut at byte {end.offset}"
            interval = log.metadata_dict("hamrl.recording") or {}
            after = (
                "what arrived after it is lost (at most flush_interval_s="
                f"{interval.get('flush_interval_s', '?')} s of traffic plus the queue)"
            )
        else:
            where = f"unreadable from byte {end.offset} to the end ({end.bytes} bytes, no footer)"
            after = "what those bytes held is lost"
        if written is None:
            out["tail"] = f"{where}: the file holds no recorder counts; {after}"
        elif messages + middle_bus >= written:
            out["tail"] = (
                f"{where}: every message written up to the last flush read is {here}; {after}"
            )
        else:
            out["tail"] = (
                f"{where}: {written - messages - middle_bus} message(s) written before the last "
                f"flush read are missing; {after}"
            )
    return out


def _fmt_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def _state_lines(report: dict[str, Any]) -> list[str]:
    """What a damaged, cut or summary-less file lost, a line each (damage inside it first)."""
    loss, lines = report["loss"], []
    if loss["damaged_spans"]:
        lines.append(f"state:       DAMAGED in the middle: {loss['middle']}")
    cut = next((s for s in loss["spans"] if s["kind"] == "cut"), None)
    if cut is not None:
        lines.append(f"state:       CUT at byte {cut['offset']}: {cut['reason']}")
        lines.append(
            f"             read everything before it; {cut['bytes']} bytes after it unreadable"
        )
    end = next((s for s in loss["spans"] if s["kind"] == "unreadable end"), None)
    if end is not None:
        lines.append(
            f"state:       UNREADABLE from byte {end['offset']} to the end: {end['reason']}"
        )
        lines.append(f"             no footer; {end['bytes']} bytes whose contents are lost")
    missing = next((s for s in loss["spans"] if s["kind"] == "no summary"), None)
    if missing is not None and cut is None and end is None:
        lines.append(f"state:       no summary: {missing['reason']}; every data record was read")
    return lines


def render(report: dict[str, Any]) -> str:
    """The human-readable ``replay info`` text of a ``summarise`` report."""
    lines = [f"file:        {report['file']} ({_fmt_bytes(report['bytes'])})"]
    if report["complete"] and report["loss"]["unwritten_by_recorder"]:
        lines.append("state:       ended early by a failed write (footer present, no summary)")
    elif report["complete"]:
        lines.append("state:       complete (summary and footer present)")
    else:
        lines.extend(_state_lines(report))
    lines.append(
        f"duration:    {report['duration_s']:.3f} s   messages: {report['messages']}   "
        f"chunks: {report['chunks']}"
    )
    rec = report["recorder"]
    if rec:
        lines.append(
            f"recorder:    received {rec.get('received')}, written {rec.get('written')}, "
            f"dropped {rec.get('dropped')} ({rec['source']} counts)"
        )
    loss = report["loss"]
    lines.append(
        f"loss:        queue drops {loss['dropped_by_recorder']}, unwritten "
        f"{loss['unwritten_by_recorder']}; tail: {loss['tail']}; "
        f"sequence gaps {report['sequence_gaps']}"
    )
    if loss["chunks_lost"] or loss["messages_lost"]:
        of = f" of {loss['messages_in_file']}" if loss["messages_in_file"] is not None else ""
        how = "from the chunk index" if loss["messages_lost_exact"] else "a lower bound"
        lines.append(
            f"lost:        {loss['chunks_lost']} chunk(s), {loss['messages_lost']}{of} messages "
            f"({how}) on {len(loss['topics_lost'])} topic(s); "
            f"{loss['messages_on_undeclared_channels']} on channels declared in a lost chunk"
        )
    width = max((len(t) for t in report["topics"]), default=5)
    lines.append("")
    lines.append(
        f"{'topic':<{width}}  {'count':>8} {'bytes':>10} {'Hz':>9} {'B/s':>10} "
        f"{'gaps':>5} {'age p50 ms':>10} {'p99':>8}"
    )
    for topic, t in report["topics"].items():
        age = t["age_ms"]
        lines.append(
            f"{topic:<{width}}  {t['count']:>8} {_fmt_bytes(t['bytes']):>10} {t['rate_hz']:>9.2f} "
            f"{_fmt_bytes(t['bytes_per_s']):>10} {t['sequence_gaps']:>5} "
            f"{age.get('p50', math.nan):>10.3f} {age.get('p99', math.nan):>8.3f}"
        )
    bw = report["bandwidth_bytes_per_s"]
    lines.append("")
    lines.append(f"bandwidth per link class (bytes/s, {bw['bin_s']} s bins):")
    for cls, series in bw.items():
        if cls == "bin_s" or not series:
            continue
        mean = sum(series) / len(series)
        lines.append(
            f"  {cls:<6} mean {_fmt_bytes(mean)}/s, peak {_fmt_bytes(max(series))}/s, "
            f"bins {len(series)}"
        )
    if report["step_msg_age"]:
        sa = report["step_msg_age"]
        lines.append(f"group message age in steps: mean {sa['mean']}, max {sa['max']}")
    if report["step_silence"]:
        gap, start = report["step_silence"], report["start_ns"]
        lines.append(
            f"step records: longest silence {gap['longest_s']:.3f} s, from "
            f"+{(gap['from_ns'] - start) / 1e9:.3f} s to +{(gap['to_ns'] - start) / 1e9:.3f} s "
            "(receive time)"
        )
    return "\n".join(lines)
