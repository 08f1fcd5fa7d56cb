"""The EvoLogics S2C notifications (the documented field lists, rewritten as test data) and the pairing."""

from __future__ import annotations

import math

import pytest

from protocols import evologics_usbl as s2c
from protocols.acoustic import UsblPing

# A documented USBLANGLES layout: current time, measurement time, remote address, lbearing, lelevation,
# bearing, elevation, roll, pitch, yaw, rssi, integrity, accuracy
ANGLES = b"USBLANGLES,1700000010.250000,1700000010.125000,5,0.7854,0.2000,1.1000,0.1900,0.01,0.02,0.35,-54,190,0.0200"
MESSAGE = s2c.beacon_message(3, 12, 1700000009.9, 43.2001, 5.3002, 31.5)
RECVIM = b"RECVIM," + str(len(MESSAGE)).encode() + b",5,1,ack,180000,-54,190,0.12," + MESSAGE


def test_documented_notifications_are_read() -> None:
    angles = s2c.parse_line(ANGLES)
    assert isinstance(angles, s2c.UsblAngles)
    assert angles.remote_address == 5 and angles.measurement_time == 1700000010.125
    assert angles.lbearing == pytest.approx(0.7854) and angles.accuracy == pytest.approx(0.02)
    message = s2c.parse_line(RECVIM)
    assert isinstance(message, s2c.RecvIm) and message.source == 5 and message.data == MESSAGE


def test_a_message_with_commas_in_its_data_keeps_them() -> None:
    data = b"a,b,,c"
    event = s2c.parse_line(s2c.encode_recvim(7, 1, data).rstrip(b"\r\n"))
    assert isinstance(event, s2c.RecvIm) and event.data == data


@pytest.mark.parametrize("bad, reason", [
    (ANGLES[:40], "malformed"),  # truncated
    (ANGLES.replace(b"0.7854", b"nan"), "malformed"),
    (ANGLES.replace(b",5,", b",five,"), "malformed"),
    (RECVIM.replace(b"RECVIM,", b"RECVIM,99", 1), "malformed"),  # length disagrees with the data
    (b"RECVIM,3,5,1", "malformed"),
    (b"SENDEND,5,im,123456,180000", "wrong_type"),
    (b"\xff\xfe garbage", "wrong_type"),
])
def test_bad_lines_are_dropped_with_their_reason(bad: bytes, reason: str) -> None:
    event = s2c.parse_line(bad)
    assert isinstance(event, s2c.Dropped) and event.reason == reason, event


def pair(first: bytes, second: bytes, **kwargs: float) -> UsblPing | s2c.Dropped | None:
    assembler = s2c.PingAssembler(**kwargs)
    a, b = s2c.parse_line(first), s2c.parse_line(second)
    assert not isinstance(a, s2c.Dropped) and not isinstance(b, s2c.Dropped)
    assert assembler.receive(a) is None
    return assembler.receive(b)


@pytest.mark.parametrize("order", ["message first", "angles first"])
def test_a_message_and_its_angles_make_one_ping(order: str) -> None:
    first, second = (RECVIM, ANGLES) if order == "message first" else (ANGLES, RECVIM)
    ping = pair(first, second)
    assert isinstance(ping, UsblPing)
    assert ping.beacon_id == 3 and ping.tx_time == pytest.approx(1700000009.9, abs=1e-6)
    assert ping.rx_time == pytest.approx(1700000010.125, abs=1e-6)  # the measurement time, not the output time
    assert ping.azimuth == pytest.approx(0.7854) and ping.elevation == pytest.approx(0.2)  # local, not AHRS
    assert ping.quality == pytest.approx(0.9)
    assert (ping.beacon_lat, ping.beacon_lon, ping.beacon_depth) == pytest.approx((43.2001, 5.3002, 31.5))


def test_mounting_yaw_and_clock_offset_apply() -> None:
    ping = pair(RECVIM, ANGLES, clock_offset_s=0.5, mounting_yaw_deg=90.0)
    assert isinstance(ping, UsblPing)
    assert ping.rx_time == pytest.approx(1700000010.625, abs=1e-6)
    assert ping.azimuth == pytest.approx(0.7854 - math.pi / 2)


def test_a_foreign_message_and_an_implausible_travel_time_are_dropped() -> None:
    foreign = b"RECVIM,5,5,1,ack,180000,-54,190,0.12,hello"
    out = pair(foreign, ANGLES)
    assert isinstance(out, s2c.Dropped) and out.reason == "foreign_message"
    late = s2c.beacon_message(3, 12, 1700000010.5, 43.2001, 5.3002, 31.5)  # sent after it was heard
    out = pair(b"RECVIM," + str(len(late)).encode() + b",5,1,ack,1,-54,190,0.1," + late, ANGLES)
    assert isinstance(out, s2c.Dropped) and out.reason == "implausible"


def test_two_messages_without_angles_count_one_unpaired() -> None:
    assembler = s2c.PingAssembler()
    message = s2c.parse_line(RECVIM)
    assert isinstance(message, s2c.RecvIm)
    assert assembler.receive(message) is None
    again = assembler.receive(message)
    assert isinstance(again, s2c.Dropped) and again.reason == "unpaired"
    angles = s2c.parse_line(ANGLES)
    assert isinstance(angles, s2c.UsblAngles)
    assert isinstance(assembler.receive(angles), UsblPing)  # the newer message pairs


def test_our_beacon_message_fits_an_instant_message() -> None:
    assert len(s2c.beacon_message(4095, 65535, 1799999999.999999, -89.999999, -179.999999, 10999.99)) <= 64
