"""Keys and codec: build/parse every key, round trip every message kind, bounded decoding."""

from __future__ import annotations

import contextlib
import dataclasses
import math

import msgpack
import numpy as np
import pytest
from fuzzing import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import codec, fields, keys, messages
from bus.errors import DecodeError, EncodeError, KeyExprError

RUN = "r1"


def sample_messages() -> list[messages.Message]:
    """One message of every kind, with non-trivial contents."""
    rng = np.random.default_rng(0)
    return [
        messages.Obs(
            uav=3,
            episode=1,
            t=7,
            obs=rng.normal(size=20).astype(np.float32),
            mask=rng.random(13) > 0.5,
        ),
        messages.Report(
            uav=3, group=1, episode=1, t=7, state=rng.normal(size=6).astype(np.float32)
        ),
        messages.GroupMsg.build(
            group=1, leader=3, episode=1, t=7, values=rng.normal(size=8).astype(np.float32), bits=5
        ),
        messages.Act(uav=3, episode=1, t=7, action=4),
        messages.Step(
            run=RUN,
            episode=1,
            seed=42,
            t=7,
            obs=rng.normal(size=(4, 5)).astype(np.float32),
            mask=np.ones((4, 5), bool),
            action=np.arange(4, dtype=np.int64),
            reward=-1.25,
            done=True,
            msg=rng.normal(size=(2, 8)).astype(np.float32),
            msg_age=np.array([0, 3]),
            metrics={"completed": 12.0, "cost": 3.5},
        ),
        messages.Weights(
            version=5,
            arrays={
                "w1": rng.normal(size=(3, 4)).astype(np.float32),
                "b1": np.zeros(4, np.float64),
            },
            hmac=b"\x01" * 32,
        ),
        messages.Ctl(
            command="episode",
            args={"seed": 3, "name": "x", "list": [1, 2.5, None], "nested": {"a": True}},
        ),
        messages.Stats(process="uav-3", per_key={"hamrl/v1/r1/uav/3/act": {"sent": 10}}),
    ]


def key_of(m: messages.Message) -> str:
    match m:
        case messages.Obs():
            return keys.obs(RUN, m.uav)
        case messages.Report():
            return keys.report(RUN, m.group, m.uav)
        case messages.GroupMsg():
            return keys.group_msg(RUN, m.group)
        case messages.Act():
            return keys.act(RUN, m.uav)
        case messages.Step():
            return keys.step(RUN)
        case messages.Weights():
            return keys.weights(RUN)
        case messages.Ctl():
            return keys.ctl(RUN, "episode")
        case messages.Stats():
            return keys.stats(RUN, m.process)
    raise AssertionError(m)


def test_every_key_builds_and_parses_back() -> None:
    cases = {
        keys.obs(RUN, 4): keys.Key(RUN, "obs", uav=4),
        keys.report(RUN, 2, 4): keys.Key(RUN, "report", group=2, uav=4),
        keys.group_msg(RUN, 2): keys.Key(RUN, "msg", group=2),
        keys.act(RUN, 4): keys.Key(RUN, "act", uav=4),
        keys.step(RUN): keys.Key(RUN, "step"),
        keys.weights(RUN): keys.Key(RUN, "weights"),
        keys.alive(RUN, "uav", "4"): keys.Key(RUN, "alive", role="uav", id="4"),
        keys.ctl(RUN, "stop"): keys.Key(RUN, "ctl", what="stop"),
        keys.stats(RUN, "world"): keys.Key(RUN, "stats", process="world"),
    }
    for key, want in cases.items():
        assert key.startswith(f"hamrl/v1/{RUN}/"), key
        assert keys.parse(key) == want, f"parse({key!r}) should give {want}"
    assert keys.run_prefix(RUN) == f"hamrl/v1/{RUN}/**"
    assert keys.link_class(keys.report(RUN, 0, 1)) == "intra"
    assert keys.link_class(keys.group_msg(RUN, 0)) == "inter"
    assert keys.link_class(keys.act(RUN, 1)) == "other"


def test_key_expressions_cover_the_keys_they_name() -> None:
    import zenoh

    cases = [
        (keys.all_world(RUN), [keys.obs(RUN, 3), keys.step(RUN)], [keys.act(RUN, 3)]),
        (keys.uav_reports(RUN, 4), [keys.report(RUN, 0, 4), keys.report(RUN, 2, 4)],
         [keys.report(RUN, 2, 5)]),
        (keys.role_alive(RUN, "uav"), [keys.alive(RUN, "uav", "4")],
         [keys.alive(RUN, "world", "4")]),
        (keys.id_alive(RUN, "uav-4"), [keys.alive(RUN, "uav", "uav-4")],
         [keys.alive(RUN, "uav", "4")]),
        (keys.every_run("world/step"), [keys.step(RUN), keys.step("other")], [keys.obs(RUN, 0)]),
    ]  # fmt: skip
    for expr, inside, outside in cases:
        ke = zenoh.KeyExpr(expr)
        assert all(ke.includes(zenoh.KeyExpr(k)) for k in inside), (expr, inside)
        assert not any(ke.includes(zenoh.KeyExpr(k)) for k in outside), (expr, outside)
    assert keys.with_run(keys.step(RUN), "other") == keys.step("other")
    assert keys.with_run("_recorder/stats", "other") == "_recorder/stats"
    assert keys.is_bus_key(keys.step(RUN)) and not keys.is_bus_key("_recorder/stats")
    assert keys.is_step(keys.step(RUN)) and not keys.is_step(keys.obs(RUN, 0))


@pytest.mark.parametrize(
    "bad",
    [
        "",
        "hamrl/@v2/r/world/step",
        "hamrl/v1/r/world/obs/x",
        "hamrl/v1/r/world/obs/01",
        "hamrl/v1/r/nope",
        "hamrl/v1/r/alive/a*/b",
        "other/v1/r/world/step",
    ],
)
def test_parse_rejects_foreign_keys(bad: str) -> None:
    with pytest.raises(KeyExprError):
        keys.parse(bad)


def test_builders_reject_bad_parts() -> None:
    with pytest.raises(KeyExprError, match="run="):
        keys.step("a/b")
    with pytest.raises(KeyExprError, match="uav="):
        keys.act(RUN, -1)
    with pytest.raises(KeyExprError, match="role="):
        keys.alive(RUN, "*", "1")


@pytest.mark.parametrize("message", sample_messages(), ids=lambda m: m.kind)
def test_round_trip_every_kind(message: messages.Message) -> None:
    payload = codec.encode(message, seq=9, sender="tester", ts=123)
    back = codec.decode(payload, key=key_of(message))
    assert type(back) is type(message)
    assert (back.seq, back.sender, back.ts) == (9, "tester", 123)
    for name in messages.SCHEMA[message.kind]:
        assert codec._equal_value(getattr(back, name[0]), getattr(message, name[0])), name[0]
    head = codec.decode_header(payload)
    assert head == codec.Header(2, message.kind, 9, "tester", 123)
    # an external session decodes it with plain msgpack: no ext types, arrays as maps
    plain = msgpack.unpackb(payload, raw=False)
    assert plain["v"] == 2 and plain["kind"] == message.kind and plain["seq"] == 9


def test_group_msg_values_survive_quantisation() -> None:
    values = np.linspace(-1, 1, 8, dtype=np.float32)
    msg = messages.GroupMsg.build(group=0, leader=0, episode=0, t=0, values=values, bits=8)
    back = codec.decode(codec.encode(msg))
    assert isinstance(back, messages.GroupMsg)
    step = 2.0 / 255
    assert np.max(np.abs(back.values() - values)) <= step / 2 + 1e-6
    raw = messages.GroupMsg.build(group=0, leader=0, episode=0, t=0, values=values, bits=32)
    np.testing.assert_array_equal(codec.decode(codec.encode(raw)).values(), values)  # type: ignore[attr-defined]


def _map(**over: object) -> bytes:
    base = msgpack.unpackb(codec.encode(messages.Act(uav=1, episode=0, t=0, action=2)))
    base.update(over)
    return msgpack.packb(base, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not msgpack"),
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "expected a map"),
        (msgpack.packb({1: 2}), "not msgpack"),  # strict_map_key
        (msgpack.packb(msgpack.ExtType(5, b"x")), "ext type"),
        (_map(v=3), "schema version"),
        (_map(v=True), "schema version"),
        (_map(v=1), "schema 2 in a schema 1"),  # a schema-1 act carries no logp
        (_map(kind="bogus"), "kind"),
        (_map(kind="obs"), "kind 'obs' on a 'act' key"),
        (_map(action=1.5), "action must be an integer"),
        (_map(extra=1), "unexpected"),
        (_map(uav=2), "uav=2 in the message, 1 in the key"),
        (b"\x80" * 5000, "exceeds the act limit"),
    ],
)
def test_decode_rejects_with_key_and_reason(payload: bytes, reason: str) -> None:
    key = keys.act(RUN, 1)
    with pytest.raises(DecodeError) as info:
        codec.decode(payload, key=key)
    assert key in str(info.value) and reason in str(info.value), str(info.value)


def _obs_with(arr: dict[str, object]) -> bytes:
    base = msgpack.unpackb(
        codec.encode(
            messages.Obs(uav=0, episode=0, t=0, obs=np.zeros(3, np.float32), mask=np.ones(4, bool))
        )
    )
    base["obs"] = arr
    return msgpack.packb(base, use_bin_type=True)


@pytest.mark.parametrize(
    ("arr", "reason"),
    [
        ({"dtype": "|O", "shape": [1], "data": b"\0" * 8}, "dtype"),
        ({"dtype": "<U4", "shape": [1], "data": b"\0" * 16}, "dtype"),
        ({"dtype": "<f4", "shape": [3], "data": b"\0" * 8}, "data bytes"),
        ({"dtype": "<f4", "shape": [-1], "data": b""}, "non-negative"),
        ({"dtype": "<f8", "shape": [1], "data": b"\0" * 8}, "expected float32"),
        ({"dtype": "<f4", "shape": [1, 1], "data": b"\0" * 4}, "dimension"),
        ({"dtype": "<f4", "shape": [1], "data": np.float32(np.nan).tobytes()}, "non-finite"),
    ],
)
def test_decode_checks_arrays(arr: dict[str, object], reason: str) -> None:
    with pytest.raises(DecodeError, match=reason):
        codec.decode(_obs_with(arr), key=keys.obs(RUN, 0))


def test_encode_rejects_bad_fields() -> None:
    with pytest.raises(EncodeError, match="reward"):
        codec.encode(
            messages.Step(
                run=RUN,
                episode=0,
                seed=0,
                t=0,
                obs=np.zeros((1, 1), np.float32),
                mask=np.ones((1, 2), bool),
                action=np.zeros(1, np.int64),
                reward=math.inf,
                done=False,
                msg=np.zeros((0, 0), np.float32),
                msg_age=np.zeros(0, np.int64),
            )
        )
    with pytest.raises(EncodeError, match="float32"):
        codec.encode(messages.Report(uav=0, group=0, episode=0, t=0, state=np.zeros(2)))
    with pytest.raises(EncodeError, match="only plain"):
        codec.encode(messages.Ctl(command="x", args={"f": object()}))


@settings(max_examples=examples(150))
@given(st.binary(max_size=2048))
def test_arbitrary_bytes_raise_only_decode_error(data: bytes) -> None:
    for key in (None, keys.step(RUN), keys.act(RUN, 0), keys.weights(RUN)):
        with contextlib.suppress(DecodeError):
            codec.decode(data, key=key)
        with contextlib.suppress(DecodeError):
            codec.decode_header(data)


plain_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63 - 1)
    | st.text(max_size=20)
    | st.floats(allow_nan=False, allow_infinity=False),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=10,
)
floats32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=examples(100))
@given(
    n=st.integers(0, 6),
    d=st.integers(0, 5),
    reward=st.floats(allow_nan=False, allow_infinity=False),
    done=st.booleans(),
    seq=st.integers(0, 2**63 - 1),
    sender=st.text(max_size=30),
    data=st.data(),
)
def test_step_round_trip_property(
    n: int, d: int, reward: float, done: bool, seq: int, sender: str, data: st.DataObject
) -> None:
    obs = np.array(
        data.draw(st.lists(floats32, min_size=n * d, max_size=n * d)), np.float32
    ).reshape(n, d)
    action = np.array(
        data.draw(st.lists(st.integers(0, n), min_size=n, max_size=n)), np.int64
    ).reshape(n)
    metrics = data.draw(
        st.dictionaries(
            st.text(max_size=10), st.floats(allow_nan=False, allow_infinity=False), max_size=3
        )
    )
    m = messages.Step(
        run=RUN,
        episode=1,
        seed=2,
        t=3,
        obs=obs,
        mask=np.ones((n, n + 1), bool),
        action=action,
        reward=reward,
        done=done,
        msg=np.zeros((0, 0), np.float32),
        msg_age=np.zeros(0, np.int64),
        metrics=metrics,
        seq=seq,
        sender=sender,
    )
    assert codec.equal(codec.decode(codec.encode(m), key=keys.step(RUN)), m)


@settings(max_examples=examples(100))
@given(
    command=st.text(max_size=20),
    args=st.dictionaries(st.text(max_size=8), plain_values, max_size=5),
)
def test_ctl_round_trip_property(command: str, args: dict[str, object]) -> None:
    m = messages.Ctl(command=command, args=args)
    assert codec.equal(codec.decode(codec.encode(m)), m)


_ARRAY_CASES = st.one_of(
    st.builds(
        lambda values, dtype, step, order: np.asarray(values).astype(
            np.dtype(dtype).newbyteorder(order)
        )[::step],
        st.lists(
            st.one_of(
                st.floats(allow_nan=True, allow_infinity=True, width=32),
                st.floats(-1e6, 1e6, width=32),
                st.sampled_from([3.0e38, -3.0e38, 1.9e19]),
            ),
            max_size=12,
        ),
        st.sampled_from(["f4", "f8", "f2", "i4", "u1", "?"]),
        st.sampled_from([1, 2]),
        st.sampled_from(["<", ">", "="]),
    ),
    st.builds(lambda n: np.zeros((n, 2), np.float32), st.integers(0, 3)),
    st.sampled_from([[1.0, 2.0], None, "x", 3]),
)


def _outcome(fn: object, value: object) -> object:
    try:
        return ("ok", fn(value, "f"))  # type: ignore[operator]
    except messages.FieldError as exc:
        return ("error", str(exc))


def _same_outcome(a: object, b: object) -> bool:
    if a[0] != b[0]:  # type: ignore[index]
        return False
    x, y = a[1], b[1]  # type: ignore[index]
    if isinstance(x, dict):
        return (
            x["dtype"] == y["dtype"]
            and x["shape"] == y["shape"]
            and bytes(x["data"]) == bytes(y["data"])
        )
    if isinstance(x, np.ndarray):
        return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
    return bool(x == y)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # casts and a . a of huge values
@settings(max_examples=examples(300))
@given(value=_ARRAY_CASES, rule=st.sampled_from(["f4", "b1"]))
def test_fast_array_checks_are_the_full_ones(value: object, rule: str) -> None:
    """The 1-D fields' fast pack/unpack accept and reject exactly what the full checks do."""
    pack, unpack = messages._arr(rule, 1)
    full_pack = lambda v, w: fields._pack_array(v, w, rule, 1)  # noqa: E731
    full_unpack = lambda v, w: fields._unpack_array(v, w, rule, 1)  # noqa: E731
    packed = _outcome(pack, value)
    assert _same_outcome(packed, _outcome(full_pack, value))
    wire = packed[1] if packed[0] == "ok" else None  # type: ignore[index]
    if isinstance(value, np.ndarray):  # the map as it arrives, also for arrays encode refuses
        wire = {"dtype": value.dtype.str, "shape": list(value.shape), "data": value.tobytes()}
    if isinstance(wire, dict):
        wire = {**wire, "data": bytes(wire["data"])}
        assert _same_outcome(_outcome(unpack, wire), _outcome(full_unpack, wire))


@pytest.mark.parametrize(
    "values", [[3.0e38, 3.0e38], [1.9e19], [np.inf], [np.nan, 1.0], [-np.inf, np.inf], []]
)
def test_finiteness_check_survives_overflow(values: list[float]) -> None:
    a = np.asarray(values, np.float32)
    with np.errstate(over="ignore"):  # a . a overflows for the huge finite values
        assert fields._finite(a) == bool(np.isfinite(a).all())


def _schema_1(message: messages.Message) -> bytes:
    """``message`` as a recorder of schema 1 wrote it: ``v`` 1, without the fields 2 added."""
    plain = msgpack.unpackb(codec.encode(message), raw=False)
    plain["v"] = 1
    for name in messages.ADDED_IN_2.get(message.kind, {}):
        del plain[name]
    return msgpack.packb(plain, use_bin_type=True)


@pytest.mark.parametrize("message", sample_messages(), ids=lambda m: m.kind)
def test_a_schema_1_message_still_reads_with_the_documented_defaults(
    message: messages.Message,
) -> None:
    payload = _schema_1(message)
    back = codec.decode(payload, key=key_of(message))
    assert type(back) is type(message) and codec.decode_header(payload).v == 1
    added = messages.ADDED_IN_2.get(message.kind, {})
    for name, _ in messages.SCHEMA[message.kind]:
        want = added[name] if name in added else getattr(message, name)
        assert codec._equal_value(getattr(back, name), want), name
    if message.kind == "act":
        assert back.version == messages.NOT_RECORDED  # type: ignore[attr-defined]


def test_schema_2_act_and_step_carry_what_learning_needs() -> None:
    act = messages.Act(uav=1, episode=0, t=3, action=2, logp=-0.25, explore=True, version=7)
    back = codec.decode(codec.encode(act), key=keys.act(RUN, 1))
    assert (back.logp, back.explore, back.version) == (-0.25, True, 7)  # type: ignore[attr-defined]
    n = 3
    step = messages.Step(
        run=RUN, episode=0, seed=1, t=0, obs=np.zeros((n, 4), np.float32),
        mask=np.ones((n, n + 1), bool), action=np.zeros(n, np.int64), reward=1.5, done=False,
        msg=np.zeros((0, 0), np.float32), msg_age=np.zeros(0, np.int64),
        rewards=np.array([1.0, 0.25, 0.25], np.float32),
        handoff=np.array([0.5, -0.5, 0], np.float32),
        logp=np.array([0.0, -1.0, -2.0], np.float32), explore=np.array([False, True, False]),
        version=np.array([4, 4, -1]),
    )  # fmt: skip
    got = codec.decode(codec.encode(step), key=keys.step(RUN))
    for name in messages.ADDED_IN_2["step"]:
        np.testing.assert_array_equal(getattr(got, name), getattr(step, name))
    short = dataclasses.replace(step, rewards=np.zeros(2, np.float32))
    with pytest.raises(EncodeError, match="rewards has 2 values: expected N=3"):
        codec.encode(short)
