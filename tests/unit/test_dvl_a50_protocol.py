"""The A50 codec against the vendor's documented messages (rewritten as test data), bad lines included."""

from __future__ import annotations

import json

import pytest

from protocols import dvl_a50
from protocols.can_frames import DVL_VELOCITY_ID, SAMPLE_COUNT_MODULUS, decode, encode

# The facts of the documentation's TCP velocity report example (values rounded, layout ours)
DOC_REPORT = {
    "time": 106.39, "vx": -3.71e-05, "vy": 5.70e-05, "vz": 2.50e-05, "fom": 0.00016,
    "covariance": [[2.45e-08, -3.39e-09, -1.67e-09], [-3.39e-09, 1.47e-08, 4.04e-10],
                   [-1.67e-09, 4.04e-10, 1.60e-09]],
    "altitude": 0.495,
    "transducers": [{"id": i, "velocity": 1e-4, "distance": 0.55, "rssi": -30.5, "nsd": -88.7, "beam_valid": True}
                    for i in range(4)],
    "velocity_valid": True, "status": 0, "format": "json_v3", "type": "velocity",
    "time_of_validity": 1638191471563017, "time_of_transmission": 1638191471752336,
}
DOC_POSITION = {"ts": 49056.809, "x": 12.44, "y": 64.62, "z": 1.77, "std": 0.00196, "roll": 0.62, "pitch": 0.62,
                "yaw": 0.62, "type": "position_local", "status": 0, "format": "json_v2"}
DOC_CONFIG_RESPONSE = {"response_to": "get_config", "success": True, "error_message": "",
                       "result": {"speed_of_sound": 1475, "acoustic_enabled": True, "dark_mode": False,
                                  "mounting_rotation_offset": 20}, "format": "json_v3", "type": "response"}


def line(obj: object) -> bytes:
    return json.dumps(obj).encode()


def report(tov_us: int, valid: bool = True, vx: float = 1.0) -> dvl_a50.VelocityReport:
    ident = ((1e-4, 0.0, 0.0), (0.0, 1e-4, 0.0), (0.0, 0.0, 1e-4))
    return dvl_a50.VelocityReport(vx, -0.2, 0.05, 0.01, ident, 12.5, valid, 0, tov_us, tov_us + 150_000)


def test_the_documented_velocity_report_is_read() -> None:
    event = dvl_a50.parse_line(line(DOC_REPORT))
    assert isinstance(event, dvl_a50.VelocityReport)
    assert event.vx == pytest.approx(-3.71e-05) and event.altitude == pytest.approx(0.495)
    assert event.velocity_valid and event.status == 0
    assert event.time_of_validity_us == 1638191471563017
    assert event.covariance[0][1] == pytest.approx(-3.39e-09)


def test_the_documented_position_and_response_are_read() -> None:
    position = dvl_a50.parse_line(line(DOC_POSITION))
    assert isinstance(position, dvl_a50.DeadReckoning) and position.x == pytest.approx(12.44)
    response = dvl_a50.parse_line(line(DOC_CONFIG_RESPONSE))
    assert isinstance(response, dvl_a50.CommandResponse)
    assert response.response_to == "get_config" and response.result["speed_of_sound"] == 1475


def test_encode_velocity_round_trips() -> None:
    r = report(1_700_000_000_123_456)
    encoded = dvl_a50.encode_velocity(r)
    assert encoded.endswith(b"\n") and encoded.count(b"\n") == 1
    assert dvl_a50.parse_line(encoded.rstrip(b"\n")) == r


@pytest.mark.parametrize("bad, reason", [
    (b"{\"type\": \"velocity\", \"vx\": 0.1", "malformed"),  # truncated
    (b"\x00\xff garbage \xfe", "malformed"),
    (b"[1, 2, 3]", "malformed"),
    (line({**DOC_REPORT, "vx": "fast"}), "malformed"),
    (line({**DOC_REPORT, "velocity_valid": 1}), "malformed"),  # 1 is not true
    (line({k: v for k, v in DOC_REPORT.items() if k != "time_of_validity"}), "malformed"),
    (line({**DOC_REPORT, "covariance": [[1.0, 0.0], [0.0, 1.0]]}), "malformed"),
    (line({**DOC_REPORT, "type": "velocity_v9"}), "wrong_type"),
    (b"NaN", "malformed"),
])
def test_bad_lines_are_dropped_with_their_reason(bad: bytes, reason: str) -> None:
    event = dvl_a50.parse_line(bad)
    assert isinstance(event, dvl_a50.Dropped) and event.reason == reason


def test_framer_keeps_a_partial_line_and_reset_counts_it() -> None:
    framer = dvl_a50.LineFramer()
    whole = dvl_a50.encode_velocity(report(10_000_000))
    assert framer.receive(whole[:20]) == []
    assert framer.receive(whole[20:] + whole[:7]) == [whole.rstrip(b"\n")]
    assert framer.reset() == 7
    assert framer.receive(b"\r\n\n") == []  # blank lines are not lines


def test_framer_drops_an_overlong_line_once_and_resumes() -> None:
    framer = dvl_a50.LineFramer(max_line=100)
    out = framer.receive(b"x" * 150)
    assert [type(o) for o in out] == [dvl_a50.Dropped]
    assert framer.receive(b"y" * 150) == []
    assert framer.receive(b"tail\n{\"a\": 1}\n") == [b"{\"a\": 1}"]


def test_counter_is_the_time_of_validity_over_the_period_modulo_the_dbc() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2)
    tov = 1_638_191_471_563_017
    ping = mapping.receive(report(tov), 0.0)
    assert isinstance(ping, dvl_a50.Ping)
    expected = round(tov / 200_000) % SAMPLE_COUNT_MODULUS[DVL_VELOCITY_ID]
    assert ping.velocity.sample_count == ping.status.sample_count == expected
    assert ping.velocity.usable and ping.velocity.vx == 1.0 and ping.status.altitude == 12.5
    # an irregular ping 0.5 s later skips slots: the count follows the time, not the number of pings
    later = mapping.receive(report(tov + 500_000), 0.5)
    assert isinstance(later, dvl_a50.Ping)
    assert (later.velocity.sample_count - expected) % SAMPLE_COUNT_MODULUS[DVL_VELOCITY_ID] == 2
    arbitration_id, data = encode(later.velocity)
    assert decode(arbitration_id, data) == later.velocity


def test_counter_counts_from_the_configured_epoch() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2, epoch_us=1_700_000_000_000_000)
    ping = mapping.receive(report(1_700_000_000_000_000 + 3_000_000), 0.0)
    assert isinstance(ping, dvl_a50.Ping) and ping.velocity.sample_count == 15


def test_an_invalid_report_is_never_a_velocity() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2)
    ping = mapping.receive(report(10_000_000, valid=False, vx=0.0), 0.0)
    assert isinstance(ping, dvl_a50.Ping)
    assert not ping.velocity.usable and not ping.velocity.bottom_lock and not ping.velocity.velocity_valid
    # also when the DVL put a number in the invalid report
    odd = mapping.receive(report(10_200_000, valid=False, vx=0.7), 0.2)
    assert isinstance(odd, dvl_a50.Ping) and not odd.velocity.usable and odd.velocity.vx == 0.0


def test_a_second_ping_in_one_slot_is_dropped() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2)
    assert isinstance(mapping.receive(report(10_000_000), 0.0), dvl_a50.Ping)
    same = mapping.receive(report(10_050_000), 0.05)
    assert isinstance(same, dvl_a50.Dropped) and same.reason == "same_slot"
    assert isinstance(mapping.receive(report(10_200_000), 0.2), dvl_a50.Ping)


def test_a_clock_jump_costs_one_report_and_becomes_the_reference() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2, jump_tolerance_s=1.0)
    assert isinstance(mapping.receive(report(10_000_000), 100.0), dvl_a50.Ping)
    jumped = mapping.receive(report(3_610_200_000), 100.2)  # the DVL's clock stepped an hour forward
    assert isinstance(jumped, dvl_a50.Dropped) and jumped.reason == "clock_jump"
    after = mapping.receive(report(3_610_400_000), 100.4)
    assert isinstance(after, dvl_a50.Ping)
    assert after.velocity.sample_count == round(3_610_400_000 / 200_000) % SAMPLE_COUNT_MODULUS[DVL_VELOCITY_ID]
    backwards = mapping.receive(report(3_610_000_000), 100.6)
    assert isinstance(backwards, dvl_a50.Dropped) and backwards.reason == "clock_jump"


def test_a_velocity_beyond_the_signal_is_dropped_not_clipped() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2)
    out = mapping.receive(report(10_000_000, vx=40.0), 0.0)
    assert isinstance(out, dvl_a50.Dropped) and out.reason == "out_of_range"


def test_altitude_minus_one_is_not_available() -> None:
    mapping = dvl_a50.CounterMapping(period_s=0.2)
    r = dvl_a50.VelocityReport(0.0, 0.0, 0.0, 2.707, ((0.0,) * 3,) * 3, -1.0, False, 1, 10_000_000, 10_100_000)
    ping = mapping.receive(r, 0.0)
    assert isinstance(ping, dvl_a50.Ping) and ping.status.altitude is None


def test_commands_round_trip() -> None:
    assert dvl_a50.parse_command(dvl_a50.command_line("get_config")) == ("get_config", {})
    assert dvl_a50.parse_command(dvl_a50.command_line("set_config", speed_of_sound=1480)) == (
        "set_config", {"speed_of_sound": 1480})
    assert dvl_a50.parse_command(b"{\"not\": 1}") is None
