"""Typed bus messages and their field schemas: what a valid message of each kind holds.

Every message is a frozen dataclass with the header fields ``seq``, ``sender`` and ``ts`` (the
sender's ``time.time_ns()``) and its kind's fields. ``SCHEMA`` lists, per kind, each field with its
checks on the way out and in (plain msgpack values; numpy arrays as maps
``{"dtype": "<f4", "shape": [..], "data": bytes}``); ``bus.codec`` puts them on the wire.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from bus import quant
from bus.fields import (  # noqa: F401 (the checks are part of this module's surface)
    _BOOL,
    _BYTES,
    _FLOAT,
    _INT,
    _STR,
    ALLOWED_DTYPES,
    MAX_DICT,
    MAX_NDIM,
    MAX_STR,
    Check,
    FieldError,
    _arr,
    _bool,
    _bytes,
    _dict,
    _float,
    _pack_array,
    _plain,
    _same,
    _unpack_array,
    check_int,
    check_str,
)

_EMPTY_F4 = np.zeros(0, np.float32)
_EMPTY_B1 = np.zeros(0, np.bool_)
_EMPTY_I8 = np.zeros(0, np.int64)
for _a in (_EMPTY_F4, _EMPTY_B1, _EMPTY_I8):
    _a.setflags(write=False)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Header fields every message carries; ``kind`` is the class's."""

    kind: ClassVar[str] = ""
    seq: int = 0
    sender: str = ""
    ts: int = 0


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Obs(Message):
    """World -> UAV: the UAV's flat observation (own state and risk) and its action mask."""

    kind: ClassVar[str] = "obs"
    uav: int
    episode: int
    t: int
    obs: np.ndarray  # float32 [D]
    mask: np.ndarray  # bool [N + 1]


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Report(Message):
    """UAV -> its group mates: its own state."""

    kind: ClassVar[str] = "report"
    uav: int
    group: int
    episode: int
    t: int
    state: np.ndarray  # float32 [S]


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class GroupMsg(Message):
    """Leader -> all groups: ``n`` values quantised to ``bits`` (see ``bus.quant``)."""

    kind: ClassVar[str] = "msg"
    group: int
    leader: int
    episode: int
    t: int
    bits: int
    n: int
    lo: float
    hi: float
    codes: bytes  # packed codes, quant.payload_bytes(n, bits) long

    @classmethod
    def build(
        cls, *, group: int, leader: int, episode: int, t: int, values: np.ndarray, bits: int
    ) -> GroupMsg:
        """Quantise ``values [d]`` to ``bits`` and pack them into a message."""
        x = np.asarray(values, np.float32).reshape(-1)
        b = quant.check_bits(bits)
        if x.shape[0] == 0:
            codes, lo, hi = np.zeros(0, np.uint64), 0.0, 0.0
        else:
            codes, lo, hi = quant.quantise_one(x, b)
        return cls(group=group, leader=leader, episode=episode, t=t, bits=bits,
                   n=int(x.shape[0]), lo=lo, hi=hi, codes=quant.pack_codes(codes, b))  # fmt: skip

    def values(self) -> np.ndarray:
        """The dequantised values ``[n]`` float32, as every receiver sees them."""
        codes = quant.unpack_codes(self.codes, self.n, self.bits)
        return quant.dequantise(codes, self.lo, self.hi, self.bits)


NOT_RECORDED = -1
"""``version`` of an action no behaviour chose with a known probability: a log of schema 1
(which carries no probabilities), or the world's standby for an act missing at the deadline."""


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Act(Message):
    """UAV -> world: its action ``0..N`` for step ``t``, with what off-policy learning needs:
    the behaviour's log-probability of it, whether it was an exploration draw, and the version
    of the weights that chose it (0 for a rule or the starting weights; ``NOT_RECORDED``: unknown,
    and then ``logp`` means nothing)."""

    kind: ClassVar[str] = "act"
    uav: int
    episode: int
    t: int
    action: int
    logp: float = 0.0
    explore: bool = False
    version: int = NOT_RECORDED


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Step(Message):
    """World -> learner and recorder: the joint transition of one step."""

    kind: ClassVar[str] = "step"
    run: str
    episode: int
    seed: int
    t: int
    obs: np.ndarray  # float32 [N, D]
    mask: np.ndarray  # bool [N, N + 1]
    action: np.ndarray  # int [N]
    reward: float
    done: bool
    msg: np.ndarray  # float32 [M, d_msg] as delivered ([0, 0] when none)
    msg_age: np.ndarray  # int [M]
    metrics: dict[str, float] = dataclasses.field(default_factory=dict)
    # schema 2; a schema-1 record reads these as empty arrays [0] ("not recorded")
    rewards: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], own part
    handoff: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], credit
    logp: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_F4)  # f32 [N], behaviour's
    explore: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_B1)  # bool [N]
    version: np.ndarray = dataclasses.field(default_factory=lambda: _EMPTY_I8)  # int [N]


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Weights(Message):
    """Learner -> UAVs: actor weights by name, versioned and signed (``bus.security``)."""

    kind: ClassVar[str] = "weights"
    version: int
    arrays: dict[str, np.ndarray]
    hmac: bytes = b""


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Ctl(Message):
    """Control: a command (start, stop, episode, ...) with plain arguments."""

    kind: ClassVar[str] = "ctl"
    command: str
    args: dict[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class Stats(Message):
    """A process's bus statistics: per key, counters name -> count."""

    kind: ClassVar[str] = "stats"
    process: str
    per_key: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)


MESSAGE_TYPES: dict[str, type[Message]] = {
    c.kind: c for c in (Obs, Report, GroupMsg, Act, Step, Weights, Ctl, Stats)
}
KINDS = tuple(MESSAGE_TYPES)


_METRICS = _same(lambda v, w: _dict(v, w, _float))
_PLAIN = _same(lambda v, w: _dict(v, w, _plain))
_COUNTS = _same(lambda v, w: _dict(v, w, lambda x, w2: _dict(x, w2, check_int)))
_ARRAYS = (
    lambda v, w: _dict(v, w, lambda x, w2: _pack_array(x, w2, "num", None)),
    lambda v, w: _dict(v, w, lambda x, w2: _unpack_array(x, w2, "num", None)),
)

# kind -> [(field, (pack check, unpack check))]
SCHEMA: dict[str, list[tuple[str, tuple[Check, Check]]]] = {
    "obs": [
        ("uav", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("obs", _arr("f4", 1)),
        ("mask", _arr("b1", 1)),
    ],
    "report": [
        ("uav", _INT),
        ("group", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("state", _arr("f4", 1)),
    ],
    "msg": [
        ("group", _INT),
        ("leader", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("bits", _INT),
        ("n", _INT),
        ("lo", _FLOAT),
        ("hi", _FLOAT),
        ("codes", _BYTES),
    ],
    "act": [
        ("uav", _INT),
        ("episode", _INT),
        ("t", _INT),
        ("action", _INT),
        ("logp", _FLOAT),
        ("explore", _BOOL),
        ("version", _INT),
    ],
    "step": [
        ("run", _STR),
        ("episode", _INT),
        ("seed", _INT),
        ("t", _INT),
        ("obs", _arr("f4", 2)),
        ("mask", _arr("b1", 2)),
        ("action", _arr("int", 1)),
        ("reward", _FLOAT),
        ("done", _BOOL),
        ("msg", _arr("f4", 2)),
        ("msg_age", _arr("int", 1)),
        ("metrics", _METRICS),
        ("rewards", _arr("f4", 1)),
        ("handoff", _arr("f4", 1)),
        ("logp", _arr("f4", 1)),
        ("explore", _arr("b1", 1)),
        ("version", _arr("int", 1)),
    ],
    "weights": [("version", _INT), ("arrays", _ARRAYS), ("hmac", _BYTES)],
    "ctl": [("command", _STR), ("args", _PLAIN)],
    "stats": [("process", _STR), ("per_key", _COUNTS)],
}


ADDED_IN_2: dict[str, dict[str, Any]] = {
    "act": {"logp": 0.0, "explore": False, "version": NOT_RECORDED},
    "step": {
        "rewards": _EMPTY_F4,
        "handoff": _EMPTY_F4,
        "logp": _EMPTY_F4,
        "explore": _EMPTY_B1,
        "version": _EMPTY_I8,
    },
}
"""The fields schema 2 added, per kind, with the values a schema-1 message reads as."""


def validate(kind: str, m: Mapping[str, Any]) -> None:
    """Cross-field checks of a ``msg`` or ``step`` message after the per-field ones."""
    if kind == "msg":
        if not 1 <= m["bits"] <= 32:
            raise FieldError(f"bits={m['bits']} is not allowed: expected 1..32")
        if not 0 <= m["n"] <= 65536:
            raise FieldError(f"n={m['n']} is not allowed: expected 0..65536")
        if len(m["codes"]) != quant.payload_bytes(m["n"], m["bits"]):
            raise FieldError(
                f"codes has {len(m['codes'])} bytes, {m['n']} values of {m['bits']} bits "
                f"need {quant.payload_bytes(m['n'], m['bits'])}"
            )
    elif kind == "step":
        n = m["obs"].shape[0]
        if m["mask"].shape[0] != n or m["action"].shape[0] != n:
            raise FieldError(
                f"obs, mask and action must share N: shapes {list(m['obs'].shape)}, "
                f"{list(m['mask'].shape)}, {list(m['action'].shape)}"
            )
        for name in ADDED_IN_2["step"]:
            if m[name].shape[0] not in (0, n):
                raise FieldError(f"{name} has {m[name].shape[0]} values: expected N={n} (or 0)")
        if m["msg"].shape[0] != m["msg_age"].shape[0] and m["msg"].size:
            raise FieldError(
                f"msg {list(m['msg'].shape)} and msg_age {list(m['msg_age'].shape)} must share M"
            )
