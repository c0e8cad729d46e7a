"""Opening the Zenoh session of a replay process: ``bus.session`` when present, else a local one."""

from __future__ import annotations

import importlib
import json
from typing import Any

import zenoh

from bus.config import BusConfig


def zenoh_config(bus: BusConfig) -> zenoh.Config:
    """The Zenoh config of ``bus``: mode, endpoints, multicast scouting off, timestamps on."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(bus.mode))
    if bus.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    if bus.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(bus.listen)))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    if bus.timestamping and bus.mode != "router":
        conf.insert_json5("timestamping/enabled", "true")
    conf.insert_json5("transport/link/tx/lease", str(bus.lease_ms))
    return conf


def open_session(bus: BusConfig) -> Any:
    """An open Zenoh session for ``bus`` (close it, or use it in a ``with`` block)."""
    try:
        factory = importlib.import_module("bus.session")
    except ModuleNotFoundError:
        factory = None
    if factory is not None and hasattr(factory, "open_session"):
        return factory.open_session(bus)
    return zenoh.open(zenoh_config(bus))
