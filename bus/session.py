"""Zenoh sessions from ``BusConfig`` and a router hosted in a Python session on a loopback port."""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from collections.abc import Mapping
from typing import Any

import zenoh

from bus.errors import BusError
from bus.tls import scheme, tls_section
from configs.bus import BusConfig

log = logging.getLogger(__name__)


def zenoh_config(
    cfg: BusConfig,
    *,
    mode: str | None = None,
    listen: tuple[str, ...] | list[str] | None = None,
    connect: tuple[str, ...] | list[str] | None = None,
    user: str | None = None,
    password: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """A ``zenoh.Config`` for ``cfg`` (arguments override its fields; ``extra`` is merged in).

    Multicast scouting is off unless ``cfg.multicast_scouting``; timestamps are on in every mode
    when ``cfg.timestamping``; the lease is ``cfg.lease_ms``; shared memory only when
    ``cfg.shared_memory``. The password of ``user`` comes from
    ``password`` or else the environment variable ``cfg.password_env``.
    """
    the_mode = mode or cfg.mode
    data: dict[str, Any] = {
        "mode": the_mode,
        "scouting": {"multicast": {"enabled": cfg.multicast_scouting}, "gossip": {"enabled": True}},
        "timestamping": {"enabled": cfg.timestamping},
        "transport": {
            "link": {"tx": {"lease": cfg.lease_ms}},
            "shared_memory": {"enabled": cfg.shared_memory},
        },
    }
    the_listen = list(cfg.listen if listen is None else listen)
    the_connect = list(cfg.connect if connect is None else connect)
    if the_listen:
        data["listen"] = {"endpoints": the_listen}
    if the_connect:
        data["connect"] = {"endpoints": the_connect}
    the_user = cfg.user if user is None else user
    if the_user:
        the_password = password if password is not None else os.environ.get(cfg.password_env)
        if not the_password:
            raise BusError(
                f"bus.user={the_user!r} needs a password: set the environment variable "
                f"{cfg.password_env} (bus.password_env)"
            )
        data["transport"]["auth"] = {"usrpwd": {"user": the_user, "password": the_password}}
    tls = tls_section(cfg, the_mode)
    if tls is not None:
        data["transport"]["link"].update(tls)
    if extra:
        _merge(data, extra)
    try:
        return zenoh.Config.from_json5(json.dumps(data))
    except zenoh.ZError as exc:
        raise BusError(f"invalid Zenoh configuration: {exc}") from None


def _merge(into: dict[str, Any], extra: Mapping[str, Any]) -> None:
    for key, value in extra.items():
        if isinstance(value, Mapping) and isinstance(into.get(key), dict):
            _merge(into[key], value)
        else:
            into[key] = value


def open_session(cfg: BusConfig, **overrides: Any) -> zenoh.Session:
    """Open a Zenoh session for ``cfg`` (use it in a ``with`` block; it closes on exit).

    Raises ``BusError`` naming the endpoints when it cannot connect (e.g. a refused password).
    """
    conf = zenoh_config(cfg, **overrides)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        where = overrides.get("connect") or cfg.connect or overrides.get("listen") or cfg.listen
        raise BusError(f"cannot open a Zenoh session on {list(where)}: {exc}") from None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (bind to port 0 and ask the kernel)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def wait_port(host: str, port: int, timeout_s: float = 5.0) -> bool:
    """True once something accepts TCP connections on ``host:port`` (within ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.02)
    return False


class Router:
    """A Zenoh router hosted in this Python process, listening on a loopback port.

    ``with Router(cfg) as router: ... router.endpoint`` (``tcp/127.0.0.1:<port>``, or
    ``tls/...`` when ``cfg.tls_ca`` is set). A port of 0
    picks a free one (retried if another process takes it first). ``extra`` adds Zenoh config,
    e.g. ``bus.security.router_security(...)`` for authentication and access control.
    """

    def __init__(
        self,
        cfg: BusConfig | None = None,
        *,
        port: int | None = None,
        host: str = "127.0.0.1",
        extra: Mapping[str, Any] | None = None,
        attempts: int = 5,
    ) -> None:
        self.cfg = cfg or BusConfig()
        want = self.cfg.router_port if port is None else port
        last: Exception | None = None
        for _ in range(attempts if want == 0 else 1):
            the_port = want or free_port(host)
            endpoint = f"{scheme(self.cfg)}/{host}:{the_port}"
            try:
                self.session = open_session(
                    self.cfg, mode="router", listen=[endpoint], connect=[], user="", extra=extra
                )
            except BusError as exc:
                last = exc
                continue
            self.port = the_port
            self.endpoint = endpoint
            log.info("router listening on %s", endpoint)
            return
        raise BusError(f"cannot host a router on {host} port {want or 'any'}: {last}")

    def close(self) -> None:
        """Close the router's session (idempotent)."""
        if not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def host_router(port: int = 0, cfg: BusConfig | None = None, **kwargs: Any) -> Router:
    """Host a router on a loopback port (0 = a free one); returns it (``router.endpoint``)."""
    return Router(cfg, port=port, **kwargs)


def client_config(cfg: BusConfig, endpoint: str) -> BusConfig:
    """``cfg`` as a client of the router at ``endpoint`` (what the launcher hands its children)."""
    import dataclasses

    return dataclasses.replace(cfg, mode="client", connect=(endpoint,), listen=())
