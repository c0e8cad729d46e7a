"""What a swarm launch refuses before it starts anything: sizes, ports in use, a clashing live run.

Each refusal is one ``ConfigError`` line naming the limit (the CLI prints it, no traceback):

- ``env.n_uavs`` above ``MAX_UAV_PROCESSES`` (one process and one router link per UAV; beyond a
  few hundred one router on one host cannot keep lock step), more processes' memory than the host
  has available (``UAV_PROCESS_BYTES`` each plus ``FIXED_BYTES``), or more open files than
  ``RLIMIT_NOFILE`` allows (``FILES_PER_UAV`` each plus ``FIXED_FILES``);
- a TCP port the launcher's router must listen on (``bus.router_port``, ``--listen``) in use;
- behind ``--connect``, a live run with the same run id: answered by its launcher's
  ``ctl/config`` queryable (schema, codec version, ``d_msg``, ``bits``, sizes) or seen by the
  liveliness tokens of its processes;
- a process started by hand (``hamrl proc uav|learner --connect``) that joins a live run whose
  launcher answers with other settings (``check_join``): its messages would not decode there or
  would mean something else.
"""

from __future__ import annotations

import contextlib
import json
import logging
import resource
import socket
import threading
from typing import Any

import zenoh

from bus import codec, keys
from bus.errors import BusError
from bus.session import open_session
from configs.errors import ConfigError
from configs.run import RunConfig

log = logging.getLogger(__name__)

MAX_UAV_PROCESSES = 500
"""Most UAV processes one launch starts (the paper's setting is 50; 50 run at ~20 steps/s here)."""
UAV_PROCESS_BYTES = 80 * 1024 * 1024
"""Memory budgeted per UAV process (measured: 50 MB RSS at most, docs/swarm.md)."""
FIXED_BYTES = 1536 * 1024 * 1024
"""Memory budgeted for the launcher, router, world, learner (torch) and recorder together."""
FILES_PER_UAV = 4
"""Open files per UAV: its log file, its pipe and the router's sockets to it."""
FIXED_FILES = 64
"""Open files of the launcher and its router besides those (Zenoh's own, the other logs)."""
QUERY_TIMEOUT_S = 1.0


def _mem_available() -> int | None:
    with contextlib.suppress(OSError, ValueError, StopIteration):
        with open("/proc/meminfo") as f:
            line = next(x for x in f if x.startswith("MemAvailable:"))
        return int(line.split()[1]) * 1024
    return None


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def check_sizes(cfg: RunConfig) -> None:
    """Refuse a swarm this host cannot start: process count, memory, open files."""
    n = cfg.env.n_uavs
    if n > MAX_UAV_PROCESSES:
        raise ConfigError(
            f"env.n_uavs={n} is not allowed for a process swarm: at most {MAX_UAV_PROCESSES} UAV "
            f"processes per launch (one process and router link each); use `hamrl sim` or "
            f"`hamrl train` for larger in-process runs"
        )
    need = n * UAV_PROCESS_BYTES + FIXED_BYTES
    free = _mem_available()
    if free is not None and need > free:
        raise ConfigError(
            f"env.n_uavs={n} needs about {_gib(need)} of memory ({UAV_PROCESS_BYTES >> 20} MiB per "
            f"UAV process + {_gib(FIXED_BYTES)}), only {_gib(free)} is available: at most "
            f"{max(0, (free - FIXED_BYTES) // UAV_PROCESS_BYTES)} UAVs on this host"
        )
    files = n * FILES_PER_UAV + FIXED_FILES
    soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    if soft != resource.RLIM_INFINITY and files > soft:
        most = max(0, (soft - FIXED_FILES) // FILES_PER_UAV)
        raise ConfigError(
            f"env.n_uavs={n} needs about {files} open files, the limit is {soft}: raise it "
            f"(ulimit -n {files}) or launch at most {most} UAVs"
        )


def _tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    proto, _, address = endpoint.partition("/")
    if proto not in ("tcp", "tls"):
        return None
    host, _, port = address.split("#", 1)[0].rpartition(":")
    with contextlib.suppress(ValueError):
        return host.strip("[]"), int(port)
    return None


def check_ports(cfg: RunConfig) -> None:
    """Refuse a fixed router port or a ``--listen`` endpoint another process already holds."""
    port = cfg.bus.router_port
    wanted = [(f"bus.router_port={port}", f"tcp/127.0.0.1:{port}", " or 0 for a free one")]
    wanted = wanted if port else []
    wanted += [(f"--listen {e}", e, "") for e in cfg.bus.listen]
    for what, endpoint, hint in wanted:
        where = _tcp_host_port(endpoint)
        if where is None or where[1] == 0:
            continue
        family = socket.AF_INET6 if ":" in where[0] else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh binds
            try:
                sock.bind(where)
            except OSError as exc:
                raise ConfigError(
                    f"{what}: {endpoint} cannot be listened on ({exc.strerror}; another swarm "
                    f"or router?): pick another port{hint}"
                ) from None


def check_launch(cfg: RunConfig) -> None:
    """Every check, before anything starts: sizes, ports, a live run behind ``--connect``."""
    check_sizes(cfg)
    check_ports(cfg)
    check_no_live_run(cfg)


def run_info(cfg: RunConfig) -> dict[str, Any]:
    """What another launch compares against: the schema, the codec and the message format."""
    return {
        "run": cfg.bus.run,
        "schema": keys.SCHEMA,
        "codec": codec.VERSION,
        "d_msg": cfg.budget.d_msg,
        "bits": cfg.budget.bits,
        "n_uavs": cfg.env.n_uavs,
        "n_groups": cfg.env.n_groups,
    }


class RunInfoServer:
    """Answers ``ctl/config`` queries with ``run_info`` from its own thread (not a callback).

    It lives as long as the session: closing the session undeclares the queryable, which ends
    the thread's loop.
    """

    def __init__(self, session: zenoh.Session, cfg: RunConfig) -> None:
        self.key = keys.ctl(cfg.bus.run, "config")
        self.payload = json.dumps(run_info(cfg)).encode()
        self.queryable = session.declare_queryable(self.key)
        self.thread = threading.Thread(target=self._serve, name="run-info", daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        with contextlib.suppress(Exception):  # the handler ends when the queryable is undeclared
            for query in self.queryable.handler:
                with contextlib.suppress(Exception):  # a querier gone before the reply
                    query.reply(self.key, self.payload)


def _differences(theirs: dict[str, Any], ours: dict[str, Any]) -> list[str]:
    names = {"schema": "schema", "codec": "codec version", "d_msg": "budget.d_msg"}
    names |= {"bits": "budget.bits", "n_uavs": "env.n_uavs", "n_groups": "env.n_groups"}
    return [
        f"{label} {theirs.get(k)!r} there, {ours[k]!r} here"
        for k, label in names.items()
        if theirs.get(k) != ours[k]
    ]


def check_no_live_run(cfg: RunConfig) -> None:
    """Behind ``--connect``, refuse a run id that is already live (and say how it differs)."""
    if not cfg.bus.connect:
        return
    try:
        session = open_session(cfg.bus, mode="client", listen=[])
    except BusError as exc:  # the launcher's router retries in the background; so may we
        log.warning("not checked for a live run behind --connect: %s", exc)
        return
    with session:
        _check_live(session, cfg)


def check_join(cfg: RunConfig, role: str) -> None:
    """Behind ``--connect``, refuse to join a live run whose launcher has other settings."""
    if not cfg.bus.connect:
        return
    try:
        session = open_session(cfg.bus, mode="client", listen=[])
    except BusError as exc:  # the process itself will report what is wrong with the link
        log.warning("not checked against a live run behind --connect: %s", exc)
        return
    with session:
        run, ours = cfg.bus.run, run_info(cfg)
        for theirs in _run_infos(session, run):
            diff = _differences(theirs, ours)
            if diff:
                raise ConfigError(
                    f"run {run!r} behind {', '.join(cfg.bus.connect)} runs other settings"
                    f" ({'; '.join(diff)}): start this {role} with the run's configuration"
                )


def _run_infos(session: zenoh.Session, run: str) -> list[dict[str, Any]]:
    """What the launchers of ``run`` answer on ``ctl/config`` (a foreign reply reads as {})."""
    out: list[dict[str, Any]] = []
    for reply in session.get(keys.any_schema(keys.ctl(run, "config")), timeout=QUERY_TIMEOUT_S):
        if reply.ok is None:
            continue
        try:
            theirs = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            theirs = {}
        out.append(theirs if isinstance(theirs, dict) else {})
    return out


def _process(alive_key: str) -> str:
    """``role-id`` of a liveliness key (the key itself when it does not parse)."""
    try:
        parsed = keys.parse(alive_key)
    except keys.KeyExprError:
        return alive_key
    return f"{parsed.role}-{parsed.id}"


def _check_live(session: zenoh.Session, cfg: RunConfig) -> None:
    run, ours = cfg.bus.run, run_info(cfg)
    where = ", ".join(cfg.bus.connect)
    mixing = "a second world on one run would mix their traffic; use another --run"
    for theirs in _run_infos(session, run):
        diff = _differences(theirs, ours)
        differs = f" ({'; '.join(diff)})" if diff else " (with the same settings)"
        raise ConfigError(f"run {run!r} is already live behind {where}{differs}: {mixing}")
    tokens = session.liveliness().get(keys.any_schema(keys.all_alive(run)), timeout=QUERY_TIMEOUT_S)
    live = sorted({_process(str(r.ok.key_expr)) for r in tokens if r.ok})
    if live:
        shown = ", ".join(live[:4]) + (", ..." if len(live) > 4 else "")
        raise ConfigError(
            f"run {run!r} already has live processes behind {where} ({shown}): {mixing}"
        )
