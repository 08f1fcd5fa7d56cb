"""MAVLink 2 signing in the codec: what is signed, what is refused, and why (protocols/mavlink_codec.py).

In memory, codec to codec: a signed sender, a signed receiver with the same
key, and each way a packet can be wrong (unsigned, another key, an altered
signature, a replay, a timestamp from the past), each rejection counted by
its reason and none reaching the caller.
"""

from __future__ import annotations

import pytest

from protocols.mavlink_codec import (
    NEW_STREAM_WINDOW,
    SIGNING_EPOCH_UNIX_S,
    MavlinkCodec,
    MavlinkSigning,
    mavlink,
    parse_signing_key,
    signing_timestamp,
)

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
GCS, VEHICLE = (255, 190), (1, 1)
NOW = 1_750_000_000.0  # a Unix time in 2025


def arm() -> object:
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)


def signed(ids: tuple[int, int] = GCS, key: bytes = KEY, now: float = NOW) -> MavlinkCodec:
    codec = MavlinkCodec(*ids, signing=MavlinkSigning(key))
    codec.set_time(now)
    return codec


def stats(codec: MavlinkCodec) -> dict[str, int]:
    return {k: v for k, v in codec.signing_stats().items() if v}


def test_a_signed_packet_carries_the_signature_block_and_decodes() -> None:
    sender, receiver = signed(), signed(VEHICLE)
    data = sender.encode(arm())
    plain = MavlinkCodec(*GCS).encode(arm())
    assert data[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(data) == len(plain) + 13
    assert int.from_bytes(data[-12:-6], "little") == signing_timestamp(NOW)
    (msg,) = receiver.decode(data)
    assert msg.get_type() == "COMMAND_LONG" and msg.param1 == 1.0 and msg.get_signed()
    assert stats(receiver) == {"signed_accepted": 1}


def test_the_timestamp_counts_10_us_since_2015_and_never_goes_back() -> None:
    assert signing_timestamp(SIGNING_EPOCH_UNIX_S + 1.0) == 100_000
    codec = signed(now=SIGNING_EPOCH_UNIX_S + 1.0)
    stamps = [int.from_bytes(codec.encode(arm())[-12:-6], "little") for _ in range(3)]
    assert stamps == [100_000, 100_001, 100_002]  # one up per packet within the same 10 us
    codec.set_time(SIGNING_EPOCH_UNIX_S)  # the wall clock stepped back by a second
    assert codec.signing_timestamp == 100_003
    codec.set_time(SIGNING_EPOCH_UNIX_S + 2.0)
    assert codec.signing_timestamp == 200_000


def test_a_verified_peer_moves_our_timestamp_forward() -> None:
    ahead, receiver = signed(now=NOW + 30.0), signed(VEHICLE)
    receiver.decode(ahead.encode(arm()))
    # what we send next is not older than what we verified (our clock was 30 s behind)
    assert receiver.signing_timestamp == signing_timestamp(NOW + 30.0)


@pytest.mark.parametrize("kind", ["COMMAND_LONG", "MISSION_COUNT", "HEARTBEAT"])
def test_an_unsigned_message_is_refused_and_counted(kind: str) -> None:
    msg = {"COMMAND_LONG": arm(), "MISSION_COUNT": mavlink.MAVLink_mission_count_message(1, 1, 3, 0),
           "HEARTBEAT": mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)}[kind]
    receiver = signed(VEHICLE)
    assert receiver.decode(MavlinkCodec(*GCS).encode(msg)) == []
    assert stats(receiver) == {"unsigned_rejected": 1}
    assert receiver.bad_data == 0  # an attack is counted as such, not as line noise


def test_a_mavlink1_packet_is_unsigned_and_refused() -> None:
    v1 = mavlink.MAVLink(None, *GCS)
    receiver = signed(VEHICLE)
    assert receiver.decode(arm().pack(v1, force_mavlink1=True)) == []  # type: ignore[attr-defined]
    assert stats(receiver) == {"unsigned_rejected": 1}


def test_only_radio_status_may_come_unsigned_as_on_ardupilot() -> None:
    radio = MavlinkCodec(3, mavlink.MAV_COMP_ID_TELEMETRY_RADIO)
    receiver = signed(VEHICLE)
    (msg,) = receiver.decode(radio.encode(mavlink.MAVLink_radio_status_message(200, 180, 80, 10, 12, 0, 0)))
    assert msg.get_type() == "RADIO_STATUS"
    strict = MavlinkCodec(*VEHICLE, signing=MavlinkSigning(KEY, accept_unsigned=frozenset()))
    assert strict.decode(radio.encode(mavlink.MAVLink_radio_status_message(200, 180, 80, 10, 12, 0, 0))) == []
    assert stats(receiver) == {"unsigned_accepted": 1} and stats(strict) == {"unsigned_rejected": 1}


def test_another_key_is_a_bad_signature() -> None:
    receiver = signed(VEHICLE)
    assert receiver.decode(signed(key=OTHER_KEY).encode(arm())) == []
    assert stats(receiver) == {"bad_signature": 1}


def test_a_signed_radio_status_with_a_bad_signature_is_not_let_through_as_unsigned() -> None:
    forger = signed((3, mavlink.MAV_COMP_ID_TELEMETRY_RADIO), key=OTHER_KEY)
    receiver = signed(VEHICLE)
    assert receiver.decode(forger.encode(mavlink.MAVLink_radio_status_message(1, 1, 1, 1, 1, 0, 0))) == []
    assert stats(receiver) == {"bad_signature": 1}


def test_an_altered_signature_is_refused() -> None:
    data = bytearray(signed().encode(arm()))
    data[-1] ^= 0x01
    receiver = signed(VEHICLE)
    assert receiver.decode(bytes(data)) == []
    assert stats(receiver) == {"bad_signature": 1}


def test_a_replayed_packet_is_refused() -> None:
    sender, receiver = signed(), signed(VEHICLE)
    data = sender.encode(arm())
    assert len(receiver.decode(data)) == 1
    assert receiver.decode(data) == []
    assert len(receiver.decode(sender.encode(arm()))) == 1  # the sender's next packet still passes
    assert stats(receiver) == {"signed_accepted": 2, "replayed": 1}


def test_an_older_timestamp_on_a_known_stream_is_refused() -> None:
    receiver = signed(VEHICLE)
    receiver.decode(signed(now=NOW).encode(arm()))
    # the same system, component and link id, signed correctly but with a clock one second behind
    assert receiver.decode(signed(now=NOW - 1.0).encode(arm())) == []
    assert stats(receiver) == {"signed_accepted": 1, "replayed": 1}


def test_a_new_stream_is_accepted_within_a_minute_of_our_clock_only() -> None:
    receiver = signed(VEHICLE)
    receiver.encode(arm())  # our own timestamp: NOW
    window_s = NEW_STREAM_WINDOW / 100_000
    assert receiver.decode(signed((250, 1), now=NOW - window_s - 1.0).encode(arm())) == []
    assert len(receiver.decode(signed((251, 1), now=NOW - window_s + 1.0).encode(arm()))) == 1
    assert stats(receiver) == {"signed_accepted": 1, "replayed": 1}


def test_a_forged_packet_from_the_future_does_not_lock_out_the_real_sender() -> None:
    """pymavlink records a stream's timestamp before checking the signature; this codec does not."""
    receiver = signed(VEHICLE)
    forged = signed(key=OTHER_KEY, now=NOW + 3600.0).encode(arm())  # same ids, an hour ahead
    assert receiver.decode(forged) == []
    assert len(receiver.decode(signed().encode(arm()))) == 1
    assert stats(receiver) == {"signed_accepted": 1, "bad_signature": 1}


def test_without_a_key_signed_packets_still_decode_as_today() -> None:
    plain = MavlinkCodec(*VEHICLE)
    (msg,) = plain.decode(signed().encode(arm()))
    assert msg.get_type() == "COMMAND_LONG"
    assert plain.signing_stats() == {}


def test_a_key_is_never_in_a_repr() -> None:
    assert KEY.hex() not in repr(MavlinkSigning(KEY)) and str(list(KEY)) not in repr(MavlinkSigning(KEY))


@pytest.mark.parametrize("text, problem", [
    ("ab" * 31, "62 characters"), ("ab" * 33, "66 characters"), ("zz" + "ab" * 31, "'z' at position 1"),
    ("ab" * 16 + "\n" + "ab" * 16, "one line"), ("00" * 32, "all zeros"), ("", "0 characters"),
])
def test_a_bad_key_text_says_what_is_wrong(text: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem):
        parse_signing_key(text)


def test_a_key_file_may_be_upper_case_and_end_in_a_newline() -> None:
    assert parse_signing_key(KEY.hex().upper() + "\n") == KEY
