"""The recorder as a process: session, liveliness token, signals, final counts (hamrl record)."""

from __future__ import annotations

import importlib.metadata
import json
import logging
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus import keys
from bus.session import open_session
from configs.run import RunConfig
from configs.schema import to_dict
from replay.recorder import Recorder, RecorderCounts
from replay.topics import TopicFilter

log = logging.getLogger(__name__)

CONFIG_META = "hamrl.config"
VERSIONS_META = "hamrl.versions"
BEHAVIOUR_META = "hamrl.behaviour"
"""What chose the recorded actions: ``policy`` (actor or a rule's name), for an actor its
``weights`` file and their ``sha256``, and ``epsilon`` (``swarm.epsilon``)."""


def versions() -> dict[str, str]:
    """Versions of Python and the packages a recording depends on."""
    out = {"python": platform.python_version()}
    for dist in ("hamrl-swarm", "eclipse-zenoh", "mcap", "msgpack", "numpy"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


def run_metadata(
    cfg: RunConfig, behaviour: dict[str, str] | None = None
) -> dict[str, dict[str, str]]:
    """MCAP metadata of a run: the resolved config (JSON per section), the versions and, where
    given, the behaviour (``BEHAVIOUR_META``)."""
    sections = {name: json.dumps(value, sort_keys=True) for name, value in to_dict(cfg).items()}
    meta = {CONFIG_META: sections, VERSIONS_META: versions()}
    if behaviour:
        meta[BEHAVIOUR_META] = {"epsilon": str(cfg.swarm.epsilon), **behaviour}
    return meta


def behaviour_of(policy: str, weights: str | None) -> dict[str, str]:
    """``BEHAVIOUR_META`` of a swarm whose UAVs run ``policy`` (with ``weights``, an actor)."""
    import hashlib

    out = {"policy": policy}
    if weights:
        out["weights"] = str(weights)
        out["sha256"] = hashlib.sha256(Path(weights).read_bytes()).hexdigest()
    return out


def run_recorder(
    cfg: RunConfig,
    output: str | Path,
    *,
    topics: TopicFilter | None = None,
    duration_s: float = 0.0,
    ready_file: str | Path | None = None,
    stop: threading.Event | None = None,
    behaviour: dict[str, str] | None = None,
) -> RecorderCounts:
    """Record until SIGINT/SIGTERM, ``stop`` or ``duration_s`` (0 = no limit); return the counts.

    Writes ``ready_file`` (if given) once subscribed, and holds the liveliness token
    ``alive/recorder/<pid>`` so a launcher can wait for the recorder before the world starts.
    """
    stop = stop or threading.Event()
    in_main = threading.current_thread() is threading.main_thread()
    previous = {}
    if in_main:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: stop.set())
    run = cfg.bus.run
    try:
        with open_session(cfg.bus) as session:
            token = session.liveliness().declare_token(
                keys.alive(run, "recorder", str(os.getpid()))
            )
            recorder = Recorder(
                session,
                output,
                run=run,
                cfg=cfg.record,
                topics=topics,
                metadata=run_metadata(cfg, behaviour),
            )
            recorder.start()
            if ready_file is not None:
                Path(ready_file).write_text(json.dumps({"pid": os.getpid(), "output": str(output)}))
            deadline = time.monotonic() + duration_s if duration_s > 0 else None
            while not stop.is_set():
                wait = 0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic()))
                if stop.wait(wait) or (deadline is not None and time.monotonic() >= deadline):
                    break
            counts = recorder.stop()
            token.undeclare()
            log.info("recorded to %s", ", ".join(map(str, recorder.files)))
            return counts
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def recorder_command(
    output: str | Path,
    *,
    run: str | None = None,
    config: str | Path | None = None,
    overrides: Sequence[str] = (),
    connect: Sequence[str] = (),
    topics: Sequence[str] = (),
    ready_file: str | Path | None = None,
    extra: Sequence[str] = (),
) -> list[str]:
    """The argv of a ``hamrl record`` process with this interpreter (what a launcher spawns)."""
    argv = [sys.executable, "-m", "agents.cli", "record", "-o", str(output)]
    if run:
        argv += ["--run", run]
    if config:
        argv += ["--config", str(config)]
    for item in overrides:
        argv += ["--set", item]
    for endpoint in connect:
        argv += ["--connect", endpoint]
    if topics:
        argv += ["--topics", *topics]
    if ready_file:
        argv += ["--ready-file", str(ready_file)]
    return argv + list(extra)


def spawn_recorder(argv: Sequence[str], **popen: Any) -> subprocess.Popen[bytes]:
    """Start a recorder process in its own session (signals to the launcher do not reach it)."""
    popen.setdefault("start_new_session", True)
    return subprocess.Popen(list(argv), **popen)
