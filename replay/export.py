"""Export a recording: pandas tables (parquet, csv) and an MCAP copy with JSON messages."""

from __future__ import annotations

import base64
import dataclasses
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pandas as pd
from mcap.writer import CompressionType, Writer
from tqdm import tqdm

from bus import codec, keys, messages
from replay.errors import ReplayError
from replay.reader import McapLog
from replay.sink import STATS_TOPIC
from replay.views import SCHEMAS as VIEW_SCHEMAS
from replay.views import RunView

FORMATS = ("parquet", "csv", "json-mcap")
TABLES = ("steps", "episodes", "bandwidth", "messages")


def _kind(topic: str) -> str:
    try:
        return keys.kind_of(topic)
    except Exception:  # not a bus key (the recorder's stats, foreign channels)
        return "other"


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(value)).decode("ascii")
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def message_to_json(topic: str, data: bytes) -> tuple[dict[str, Any], bool]:
    """A recorded payload as a JSON object (arrays as nested lists, bytes as base64).

    Returns (object, decoded): a payload the codec rejects is exported as plain msgpack data
    with ``_undecodable`` naming the reason, or as base64 when it is not msgpack at all.
    """
    try:
        message = codec.decode(data, key=topic)
    except Exception as exc:  # every rejected payload is exported and counted, never fatal
        reason = str(exc)
        try:
            raw = msgpack.unpackb(data, raw=False, strict_map_key=False, timestamp=0)
            return {"_undecodable": reason, "data": _jsonable(raw)}, False
        except Exception:
            return {"_undecodable": reason, "base64": _jsonable(data)}, False
    out = {"kind": message.kind}
    out.update({f.name: _jsonable(getattr(message, f.name)) for f in dataclasses.fields(message)})
    return out, True


def _schema(kind: str) -> bytes:
    props: dict[str, Any] = {
        "kind": {"type": "string"},
        "seq": {"type": "integer"},
        "sender": {"type": "string"},
        "ts": {"type": "integer"},
    }
    for name, _ in messages.SCHEMA.get(kind, []):
        props[name] = {}
    return json.dumps({"type": "object", "title": f"hamrl {kind}", "properties": props}).encode()


def export_json_mcap(
    source: str | Path, output: str | Path, *, progress: bool = False
) -> dict[str, int]:
    """An MCAP copy of ``source`` with every message as JSON (``message_encoding = "json"``),
    plus the decoded view topics of ``replay.views`` (what ``hamrl view`` serves, same schemas)
    when the recording carries its run configuration."""
    log = McapLog(source)
    counts = {"messages": 0, "undecodable": 0, "view_messages": 0}
    view = _view_of(source)
    with open(output, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="hamrl-swarm replay export")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        view_channels = _register_views(writer) if view is not None else {}
        meta_done = 0
        for m in tqdm(log.messages(), unit="msg", disable=not progress, desc="json-mcap"):
            for name, data in log.metadata[meta_done:]:
                writer.add_metadata(name, data)
            meta_done = len(log.metadata)
            cid = channels.get(m.topic)
            if cid is None:
                kind = _kind(m.topic)
                sid = schemas.get(kind)
                if sid is None:
                    sid = schemas[kind] = writer.register_schema(
                        f"hamrl.{kind}", "jsonschema", _schema(kind)
                    )
                cid = channels[m.topic] = writer.register_channel(m.topic, "json", sid)
            if m.topic == STATS_TOPIC:
                body = m.data
            else:
                obj, ok = message_to_json(m.topic, m.data)
                counts["undecodable"] += not ok
                body = json.dumps(obj, allow_nan=False).encode()
            writer.add_message(cid, m.log_time, body, m.publish_time, m.sequence)
            counts["messages"] += 1
            if view is not None and m.topic != STATS_TOPIC:
                for vm in view.feed(m.topic, m.data, m.log_time):
                    text = json.dumps(vm.message, allow_nan=False).encode()
                    writer.add_message(view_channels[vm.topic], vm.log_time, text, vm.log_time)
                    counts["view_messages"] += 1
        for name, data in log.metadata[meta_done:]:
            writer.add_metadata(name, data)
        writer.finish()
    counts["lost_messages"] = log.loss.messages  # known lost to damage in the source
    return counts


def _view_of(source: str | Path) -> RunView | None:
    """The view of a recording made with its recorded config; None when it has none."""
    from replay.verify import recorded_config

    try:
        return RunView(recorded_config(source))
    except ReplayError:
        return None


def _register_views(writer: Writer) -> dict[str, int]:
    """One JSON channel per view topic, with the view's JSON schema."""
    out = {}
    for topic, schema in VIEW_SCHEMAS.items():
        sid = writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        out[topic] = writer.register_channel(topic, "json", sid)
    return out


def tables(
    source: str | Path, *, bin_s: float = 1.0, progress: bool = False
) -> dict[str, pd.DataFrame]:
    """The recording as tables: steps (a row per agent and step), episodes, bandwidth, messages."""
    log = McapLog(source)
    step_cols: dict[str, list[np.ndarray]] = defaultdict(list)
    episodes: list[dict[str, Any]] = []
    returns: dict[tuple[str, int], float] = defaultdict(float)
    lengths: dict[tuple[str, int], int] = defaultdict(int)
    msg_rows: dict[str, list[Any]] = defaultdict(list)
    bins: dict[tuple[int, str], list[int]] = defaultdict(lambda: [0, 0])
    first = None
    undecodable = 0
    for m in tqdm(log.messages(), unit="msg", disable=not progress, desc="tables"):
        if m.topic == STATS_TOPIC:
            continue
        first = m.log_time if first is None else first
        kind, link = _kind(m.topic), keys.link_class(m.topic)
        for name, value in (
            ("topic", m.topic),
            ("kind", kind),
            ("link", link),
            ("log_time_ns", m.log_time),
            ("publish_time_ns", m.publish_time),
            ("sequence", m.sequence),
            ("bytes", len(m.data)),
            ("age_ms", (m.log_time - m.publish_time) / 1e6),
        ):
            msg_rows[name].append(value)
        cell = bins[(int((m.log_time - first) // (bin_s * 1e9)), link)]
        cell[0] += 1
        cell[1] += len(m.data)
        if kind != "step":
            continue
        try:
            step = codec.decode(m.data, key=m.topic)
        except Exception:  # counted; a bad record never stops an export
            undecodable += 1
            continue
        assert isinstance(step, messages.Step)
        n = step.obs.shape[0]
        step_cols["run"].append(np.repeat(np.array([step.run], dtype=object), n))
        for name, value in (
            ("episode", step.episode),
            ("seed", step.seed),
            ("t", step.t),
            ("reward", step.reward),
            ("done", step.done),
            ("log_time_ns", m.log_time),
        ):
            step_cols[name].append(np.full(n, value))
        step_cols["agent"].append(np.arange(n))
        step_cols["action"].append(step.action.astype(np.int64))
        # schema 2 (a schema-1 record: NaN rewards and logp, version NOT_RECORDED)
        for name, fill in (("rewards", np.nan), ("handoff", np.nan), ("logp", np.nan)):
            value = getattr(step, name)
            step_cols[f"agent_{name}" if name == "rewards" else name].append(
                value.astype(np.float32) if value.size else np.full(n, fill, np.float32)
            )
        step_cols["explore"].append(step.explore if step.explore.size else np.zeros(n, bool))
        step_cols["version"].append(
            step.version if step.version.size else np.full(n, messages.NOT_RECORDED, np.int64)
        )
        step_cols["legal_actions"].append(step.mask.sum(axis=1))
        step_cols["mask"].append(_mask_strings(step.mask))
        step_cols["obs"].append(step.obs.astype(np.float32))
        ep = (step.run, step.episode)
        returns[ep] += step.reward
        lengths[ep] += 1
        if step.done:
            episodes.append(
                {
                    "run": step.run,
                    "episode": step.episode,
                    "seed": step.seed,
                    "steps": lengths[ep],
                    "return": returns[ep],
                    **step.metrics,
                }
            )
    steps = _steps_frame(step_cols)
    steps.attrs["undecodable_steps"] = undecodable
    steps.attrs["lost_messages"] = log.loss.messages
    bandwidth = pd.DataFrame(
        [
            {
                "t_s": b * bin_s,
                "link": link,
                "messages": c[0],
                "bytes": c[1],
                "bytes_per_s": c[1] / bin_s,
            }
            for (b, link), c in sorted(bins.items())
        ],
        columns=["t_s", "link", "messages", "bytes", "bytes_per_s"],
    )
    return {
        "steps": steps,
        "episodes": pd.DataFrame(episodes),
        "bandwidth": bandwidth,
        "messages": pd.DataFrame(msg_rows),
    }


def _mask_strings(mask: np.ndarray) -> np.ndarray:
    """Rows of a bool mask [n, k] as strings of 0/1 (vectorised through a bytes view)."""
    ascii_rows = np.ascontiguousarray(mask.astype(np.uint8) + ord("0"))
    return np.char.decode(ascii_rows.view(f"S{mask.shape[1]}").ravel(), "ascii").astype(object)


def _steps_frame(cols: dict[str, list[np.ndarray]]) -> pd.DataFrame:
    if not cols:
        return pd.DataFrame(columns=["run", "episode", "seed", "t", "agent", "action", "reward"])
    obs = np.concatenate(cols.pop("obs"))
    data: dict[str, Any] = {name: np.concatenate(parts) for name, parts in cols.items()}
    order = [
        "run",
        "episode",
        "seed",
        "t",
        "agent",
        "action",
        "reward",
        "done",
        "legal_actions",
        "mask",
        "agent_rewards",
        "handoff",
        "logp",
        "explore",
        "version",
        "log_time_ns",
    ]
    frame = pd.DataFrame({name: data[name] for name in order})
    obs_frame = pd.DataFrame(obs, columns=[f"obs_{i}" for i in range(obs.shape[1])])
    return pd.concat([frame, obs_frame], axis=1)


def export(
    source: str | Path, to: str, output: str | Path, *, bin_s: float = 1.0, progress: bool = False
) -> dict[str, Any]:
    """``replay export``: parquet or csv tables into directory ``output``, or a JSON MCAP file."""
    out = Path(output)
    match to:
        case "json-mcap":
            if out.is_dir():
                raise ReplayError(f"-o {str(out)!r} is a directory; json-mcap writes one file")
            counts = export_json_mcap(source, out, progress=progress)
            return {"format": to, "output": str(out), **counts}
        case "parquet" | "csv":
            if out.exists() and not out.is_dir():
                raise ReplayError(f"-o {str(out)!r} is a file; {to} writes a directory of tables")
            out.mkdir(parents=True, exist_ok=True)
            frames = tables(source, bin_s=bin_s, progress=progress)
            written = {}
            for name, frame in frames.items():
                path = out / f"{name}.{to}"
                if to == "parquet":
                    frame.to_parquet(path, index=False)
                else:
                    frame.to_csv(path, index=False)
                written[name] = len(frame)
            return {
                "format": to,
                "output": str(out),
                "rows": written,
                "undecodable_steps": frames["steps"].attrs.get("undecodable_steps", 0),
                "lost_messages": frames["steps"].attrs.get("lost_messages", 0),
            }
        case _:
            raise ReplayError(f"--to {to!r} is not allowed: expected one of {', '.join(FORMATS)}")
