"""Zenoh JSON payloads: every schema round-trips, every bad payload is a PayloadError naming the field."""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import payloads
from protocols.acoustic import BeaconDeployed, BeaconTx, UsblPing
from protocols.payloads import PayloadError
from protocols.telemetry import GatewayStatus, NavEstimate, Truth

ALL_SCHEMAS = (BeaconTx, UsblPing, BeaconDeployed, NavEstimate, GatewayStatus, Truth)

# --------------------------------------------------------------------------
# valid examples

EXAMPLES: dict[type, Any] = {
    BeaconTx: BeaconTx(beacon_id=3, lat=43.2, lon=5.3, depth=60.0, tx_time=120.0, seq=7),
    UsblPing: UsblPing(beacon_id=3, beacon_lat=43.2, beacon_lon=5.3, beacon_depth=60.0,
                       tx_time=120.0, rx_time=120.08, azimuth=-1.2, elevation=0.3, quality=0.9),
    BeaconDeployed: BeaconDeployed(beacon_id=1, lat=-12.5, lon=-170.25, depth=55.5, time=33.0),
    NavEstimate: NavEstimate(time=10.0, x=1.5, y=-2.5, theta=3.0,
                             covariance=(1.0, 0.1, 0.0, 0.1, 2.0, 0.0, 0.0, 0.0, 0.01),
                             lat=43.2, lon=5.3, depth=30.0, compass_bias=0.01, health="ok"),
    GatewayStatus: GatewayStatus(time=1.0, counters={"frames": 10, "rejects": 0},
                                 links={"can": True, "zenoh": "up"}, mission={"progress": 0.25}),
    Truth: Truth(time=1.0, x=2.0, y=3.0, depth=30.0, theta=-0.5, speed=2.5, compass_bias=0.02),
}


def _body(message: Any) -> dict[str, Any]:
    return json.loads(payloads.encode(message))


def _bytes(body: dict[str, Any]) -> bytes:
    return json.dumps(body).encode()


def _decode_error(body: dict[str, Any] | bytes, cls: type) -> str:
    raw = body if isinstance(body, bytes) else _bytes(body)
    with pytest.raises(PayloadError) as info:
        payloads.decode(raw, cls)
    return str(info.value)


# --------------------------------------------------------------------------
# round trip


@pytest.mark.parametrize("cls", ALL_SCHEMAS, ids=lambda c: c.__name__)
def test_round_trip_of_every_schema(cls: type) -> None:
    message = EXAMPLES[cls]
    data = payloads.encode(message)
    assert json.loads(data)["schema"] == cls.SCHEMA
    assert payloads.decode(data, cls) == message
    # encoding is compact and deterministic
    assert payloads.encode(payloads.decode(data, cls)) == data


def test_every_schema_is_covered() -> None:
    assert {c.SCHEMA for c in ALL_SCHEMAS} == {c.SCHEMA for c in EXAMPLES}
    assert len({c.SCHEMA for c in ALL_SCHEMAS}) == len(ALL_SCHEMAS)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
lat_st = st.floats(-90.0, 90.0)
lon_st = st.floats(-180.0, 180.0)
depth_st = st.floats(-50.0, 11_000.0)
scalar = st.one_of(st.integers(-(2**53), 2**53), finite, st.text(max_size=8), st.booleans())
scalar_dict = st.dictionaries(st.text(max_size=8), scalar, max_size=5)


@st.composite
def usbl_pings(draw: st.DrawFn) -> UsblPing:
    tx = draw(st.floats(-1e6, 1e6))
    owtt = draw(st.floats(1e-3, 19.0))
    return UsblPing(
        beacon_id=draw(st.integers(0, 2**31)), beacon_lat=draw(lat_st), beacon_lon=draw(lon_st),
        beacon_depth=draw(depth_st), tx_time=tx, rx_time=tx + owtt,
        azimuth=draw(st.floats(-math.pi, math.pi)), elevation=draw(st.floats(-math.pi / 2, math.pi / 2)),
        quality=draw(st.floats(0.0, 1.0)),
    )


random_messages = st.one_of(
    st.builds(BeaconTx, beacon_id=st.integers(0, 2**40), lat=lat_st, lon=lon_st, depth=depth_st,
              tx_time=finite, seq=st.integers(-(2**40), 2**40)),
    usbl_pings(),
    st.builds(BeaconDeployed, beacon_id=st.integers(-5, 2**40), lat=lat_st, lon=lon_st, depth=depth_st,
              time=finite),
    st.builds(NavEstimate, time=finite, x=finite, y=finite, theta=st.floats(-math.pi, math.pi),
              covariance=st.tuples(*[finite] * 9), lat=lat_st, lon=lon_st, depth=finite,
              compass_bias=finite, health=st.text(max_size=12)),
    st.builds(GatewayStatus, time=finite, counters=scalar_dict, links=scalar_dict, mission=scalar_dict),
    st.builds(Truth, time=finite, x=finite, y=finite, depth=finite, theta=finite, speed=finite,
              compass_bias=finite),
)


@settings(max_examples=300, deadline=None)
@given(random_messages)
def test_round_trip_property(message: Any) -> None:
    cls = type(message)
    decoded = payloads.decode(payloads.encode(message), cls)
    assert decoded == message
    assert type(decoded) is cls


def test_int_accepted_for_float_and_becomes_float() -> None:
    body = _body(EXAMPLES[Truth])
    body["x"] = 7
    decoded = payloads.decode(_bytes(body), Truth)
    assert decoded.x == 7.0 and isinstance(decoded.x, float)


# --------------------------------------------------------------------------
# rejections


@pytest.mark.parametrize("raw", [b"", b"{", b"not json", b"\xff\xfe\x00garbage", b"{'schema': 1}"])
def test_not_json(raw: bytes) -> None:
    message = _decode_error(raw, UsblPing)
    assert "not JSON" in message and UsblPing.SCHEMA in message


@pytest.mark.parametrize("raw", [b"[1, 2]", b"3", b'"auvgw.usbl_ping/1"', b"null", b"true"])
def test_not_an_object(raw: bytes) -> None:
    message = _decode_error(raw, UsblPing)
    assert "object" in message


@pytest.mark.parametrize("schema", ["auvgw.usbl_ping/2", "auvgw.beacon_tx/1", "", 1, None])
def test_wrong_schema(schema: Any) -> None:
    body = _body(EXAMPLES[UsblPing])
    body["schema"] = schema
    assert "'schema'" in _decode_error(body, UsblPing)


def test_missing_schema() -> None:
    body = _body(EXAMPLES[UsblPing])
    del body["schema"]
    assert "'schema'" in _decode_error(body, UsblPing)


def test_payload_of_another_schema_is_rejected() -> None:
    message = _decode_error(payloads.encode(EXAMPLES[BeaconTx]), UsblPing)
    assert "'schema'" in message and "auvgw.beacon_tx/1" in message


@pytest.mark.parametrize("cls", ALL_SCHEMAS, ids=lambda c: c.__name__)
def test_missing_field(cls: type) -> None:
    for name in asdict(EXAMPLES[cls]):
        body = _body(EXAMPLES[cls])
        del body[name]
        message = _decode_error(body, cls)
        assert "missing" in message and f"'{name}'" in message


@pytest.mark.parametrize("cls", ALL_SCHEMAS, ids=lambda c: c.__name__)
def test_unknown_field(cls: type) -> None:
    body = _body(EXAMPLES[cls])
    body["bogus_field"] = 1
    message = _decode_error(body, cls)
    assert "unknown" in message and "bogus_field" in message


@pytest.mark.parametrize(
    ("cls", "name", "value", "expect"),
    [
        (UsblPing, "azimuth", "1.0", "must be a number"),
        (UsblPing, "rx_time", None, "must be a number"),
        (UsblPing, "quality", [0.5], "must be a number"),
        (UsblPing, "beacon_lat", True, "must be a number"),
        (UsblPing, "beacon_id", True, "must be an integer"),
        (UsblPing, "beacon_id", False, "must be an integer"),
        (UsblPing, "beacon_id", 3.0, "must be an integer"),
        (UsblPing, "beacon_id", "3", "must be an integer"),
        (BeaconTx, "seq", True, "must be an integer"),
        (NavEstimate, "health", 1, "must be a str"),
        (NavEstimate, "covariance", "1,2,3", "must be a list"),
        (NavEstimate, "covariance", {"a": 1}, "must be a list"),
        (GatewayStatus, "counters", [1, 2], "must be an object"),
        (GatewayStatus, "links", "up", "must be an object"),
    ],
)
def test_wrong_type(cls: type, name: str, value: Any, expect: str) -> None:
    body = _body(EXAMPLES[cls])
    body[name] = value
    message = _decode_error(body, cls)
    assert f"'{name}'" in message and expect in message


def test_wrong_type_inside_a_list_names_the_element() -> None:
    body = _body(EXAMPLES[NavEstimate])
    body["covariance"][4] = "x"
    assert "'covariance[4]'" in _decode_error(body, NavEstimate)


def test_non_scalar_inside_a_dict_names_the_key() -> None:
    body = _body(EXAMPLES[GatewayStatus])
    body["counters"]["nested"] = {"a": 1}
    message = _decode_error(body, GatewayStatus)
    assert "'counters'" in message and "nested" in message


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
@pytest.mark.parametrize("name", ["azimuth", "rx_time", "beacon_depth", "quality"])
def test_non_finite_numbers(token: str, name: str) -> None:
    text = payloads.encode(EXAMPLES[UsblPing]).decode()
    body = json.loads(text)
    # splice the non-JSON token in by hand (json.dumps would refuse it)
    placeholder = "__placeholder__"
    body[name] = placeholder
    raw = json.dumps(body).replace(f'"{placeholder}"', token).encode()
    message = _decode_error(raw, UsblPing)
    assert f"'{name}'" in message and "finite" in message


def test_non_finite_inside_a_list_names_the_element() -> None:
    body = _body(EXAMPLES[NavEstimate])
    body["covariance"][0] = "__p__"
    raw = json.dumps(body).replace('"__p__"', "NaN").encode()
    message = _decode_error(raw, NavEstimate)
    assert "'covariance[0]'" in message and "finite" in message


@pytest.mark.parametrize("token", ["NaN", "Infinity"])
def test_non_finite_inside_a_dict_is_rejected(token: str) -> None:
    body = _body(EXAMPLES[GatewayStatus])
    body["counters"]["rate"] = "__p__"
    raw = json.dumps(body).replace('"__p__"', token).encode()
    message = _decode_error(raw, GatewayStatus)
    assert "'counters'" in message and "rate" in message


@pytest.mark.parametrize(
    ("cls", "name", "value", "expect"),
    [
        (UsblPing, "quality", 1.0001, "quality"),
        (UsblPing, "quality", -0.1, "quality"),
        (UsblPing, "beacon_lat", 90.5, "lat"),
        (UsblPing, "beacon_lat", -91.0, "lat"),
        (UsblPing, "beacon_lon", 180.1, "lon"),
        (UsblPing, "beacon_depth", 11_001.0, "depth"),
        (UsblPing, "azimuth", math.pi + 1e-6, "azimuth"),
        (UsblPing, "azimuth", -4.0, "azimuth"),
        (UsblPing, "elevation", 1.6, "elevation"),
        (BeaconTx, "lat", 95.0, "lat"),
        (BeaconTx, "beacon_id", -1, "beacon_id"),
        (BeaconDeployed, "lon", -181.0, "lon"),
        (NavEstimate, "theta", 3.2, "theta"),
        (NavEstimate, "covariance", [1.0, 0.0, 0.0, 1.0], "covariance"),
    ],
)
def test_out_of_range(cls: type, name: str, value: Any, expect: str) -> None:
    body = _body(EXAMPLES[cls])
    body[name] = value
    message = _decode_error(body, cls)
    assert expect in message and cls.SCHEMA in message


@pytest.mark.parametrize("owtt", [-0.01, 0.0, 20.0, 25.0])
def test_travel_time_out_of_range(owtt: float) -> None:
    body = _body(EXAMPLES[UsblPing])
    body["rx_time"] = body["tx_time"] + owtt
    message = _decode_error(body, UsblPing)
    assert "travel time" in message


def test_range_limits_are_inclusive() -> None:
    body = _body(EXAMPLES[UsblPing])
    body.update(beacon_lat=90.0, beacon_lon=-180.0, azimuth=math.pi, elevation=-math.pi / 2, quality=1.0)
    ping = payloads.decode(_bytes(body), UsblPing)
    assert ping.beacon_lat == 90.0 and ping.azimuth == math.pi and ping.quality == 1.0


# --------------------------------------------------------------------------
# nothing but PayloadError, whatever arrives


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_payload_error(raw: bytes) -> None:
    for cls in ALL_SCHEMAS:
        try:
            result = payloads.decode(raw, cls)
        except PayloadError:
            continue
        assert type(result) is cls


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=6),
    lambda children: st.lists(children, max_size=4)
    | st.dictionaries(st.text(max_size=4), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=500, deadline=None)
@given(cls=st.sampled_from(ALL_SCHEMAS), data=st.data())
def test_any_json_value_in_any_field_raises_only_payload_error(cls: type, data: st.DataObject) -> None:
    body = _body(EXAMPLES[cls])
    name = data.draw(st.sampled_from([*body, "extra"]))
    body[name] = data.draw(json_values)
    raw = json.dumps(body, allow_nan=True).encode()
    try:
        result = payloads.decode(raw, cls)
    except PayloadError:
        return
    assert type(result) is cls


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=60), st.integers(0, 200))
def test_corrupted_valid_payload_raises_only_payload_error(junk: bytes, at: int) -> None:
    raw = payloads.encode(EXAMPLES[UsblPing])
    at = min(at, len(raw))
    corrupted = raw[:at] + junk + raw[at + len(junk) // 2:]
    try:
        result = payloads.decode(corrupted, UsblPing)
    except PayloadError:
        return
    assert isinstance(result, UsblPing)


def test_huge_integer_in_a_float_field_is_a_payload_error() -> None:
    raw = payloads.encode(EXAMPLES[UsblPing]).decode()
    body = json.loads(raw)
    body["beacon_lat"] = "__p__"
    raw_bytes = json.dumps(body).replace('"__p__"', "1" * 400).encode()
    message = _decode_error(raw_bytes, UsblPing)
    assert "'beacon_lat'" in message


def test_integer_over_the_digit_limit_is_a_payload_error() -> None:
    raw = b'{"schema":"auvgw.usbl_ping/1","beacon_id":' + b"1" * 5000 + b"}"
    # a plain ValueError is not enough: the gateway catches PayloadError only
    with pytest.raises(PayloadError):
        payloads.decode(raw, UsblPing)


def test_deeply_nested_json_is_a_payload_error() -> None:
    with pytest.raises(PayloadError):
        payloads.decode(b"[" * 100_000, UsblPing)
