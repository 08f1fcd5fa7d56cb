"""The CAN codec agrees with auv_nav.dbc (read by cantools) and rejects bad frames."""

from __future__ import annotations

import dataclasses
import math
import struct
from typing import Any

import cantools
import pytest
from cantools.database.can import Database
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.can_frames import (
    ALTITUDE_SCALE,
    ANGLE_SCALE,
    DBC_PATH,
    DEPTH_ID,
    DEPTH_SCALE,
    DVL_STATUS_ID,
    DVL_VELOCITY_ID,
    FIGURE_OF_MERIT_SCALE,
    FRAME_LENGTH,
    FRAME_NAMES,
    IMU_ATTITUDE_ID,
    IMU_RATE_ID,
    RATE_SCALE,
    SAMPLE_COUNT_MODULUS,
    VELOCITY_SCALE,
    Depth,
    DvlStatus,
    DvlVelocity,
    FrameDecodeError,
    FrameEncodeError,
    ImuAttitude,
    ImuRate,
    SensorFrame,
    decode,
    encode,
)

INT16 = (-(1 << 15), (1 << 15) - 1)
INT32 = (-(1 << 31), (1 << 31) - 1)
HEADING_RAW_MAX = 31416  # round(pi / 1e-4)


@pytest.fixture(scope="module")
def db() -> Database:
    database = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert isinstance(database, Database)
    return database


def _close(actual: float, expected: float, scale: float) -> bool:
    """Within half a quantisation step, plus float slack for value / scale * scale."""
    return abs(actual - expected) <= scale * (0.5 + 1e-6) + 1e-12 * abs(expected)


def _scaled(raw_range: tuple[int, int], scale: float) -> st.SearchStrategy[float]:
    low, high = raw_range
    return st.floats(min_value=low * scale, max_value=high * scale, allow_nan=False)


counts16 = st.integers(0, (1 << 16) - 1)
counts14 = st.integers(0, (1 << 14) - 1)
rates = _scaled(INT16, RATE_SCALE)
angles = _scaled(INT16, ANGLE_SCALE)
headings = st.floats(min_value=-math.pi, max_value=math.pi)
velocities = _scaled(INT16, VELOCITY_SCALE)
foms = _scaled((0, (1 << 16) - 1), FIGURE_OF_MERIT_SCALE)
altitudes = st.none() | _scaled((0, (1 << 16) - 2), ALTITUDE_SCALE)
depths = _scaled(INT32, DEPTH_SCALE)

imu_rates = st.builds(ImuRate, rates, rates, rates, counts16)
imu_attitudes = st.builds(ImuAttitude, headings, angles, angles, counts16)
dvl_velocities = st.builds(
    DvlVelocity, velocities, velocities, velocities, st.booleans(), st.booleans(), counts14
)
dvl_statuses = st.builds(DvlStatus, foms, altitudes, counts14)
depth_frames = st.builds(Depth, depths, counts16)
sensor_frames: st.SearchStrategy[SensorFrame] = st.one_of(
    imu_rates, imu_attitudes, dvl_velocities, dvl_statuses, depth_frames
)


def _as_signals(frame: SensorFrame) -> tuple[str, dict[str, tuple[float, float]]]:
    """DBC message name and signal name -> (value, scale) of our frame."""
    match frame:
        case ImuRate():
            return "IMU_RATE", {
                "YawRate": (frame.yaw_rate, RATE_SCALE),
                "PitchRate": (frame.pitch_rate, RATE_SCALE),
                "RollRate": (frame.roll_rate, RATE_SCALE),
                "SampleCount": (frame.sample_count, 1),
            }
        case ImuAttitude():
            return "IMU_ATTITUDE", {
                "Heading": (frame.heading, ANGLE_SCALE),
                "Roll": (frame.roll, ANGLE_SCALE),
                "Pitch": (frame.pitch, ANGLE_SCALE),
                "SampleCount": (frame.sample_count, 1),
            }
        case DvlVelocity():
            return "DVL_VELOCITY", {
                "Vx": (frame.vx, VELOCITY_SCALE),
                "Vy": (frame.vy, VELOCITY_SCALE),
                "Vz": (frame.vz, VELOCITY_SCALE),
                "BottomLock": (int(frame.bottom_lock), 1),
                "VelocityValid": (int(frame.velocity_valid), 1),
                "SampleCount": (frame.sample_count, 1),
            }
        case DvlStatus():
            altitude = (1 << 16) - 1 if frame.altitude is None else frame.altitude / ALTITUDE_SCALE
            return "DVL_STATUS", {
                "FigureOfMerit": (frame.figure_of_merit, FIGURE_OF_MERIT_SCALE),
                "Altitude": (altitude * ALTITUDE_SCALE, ALTITUDE_SCALE),
                "SampleCount": (frame.sample_count, 1),
            }
        case Depth():
            return "DEPTH", {"Depth": (frame.depth, DEPTH_SCALE), "SampleCount": (frame.sample_count, 1)}
    raise AssertionError(frame)


def _assert_frames_close(actual: SensorFrame, expected: SensorFrame) -> None:
    assert type(actual) is type(expected)
    _, got = _as_signals(actual)
    _, want = _as_signals(expected)
    for name, (value, scale) in want.items():
        assert _close(got[name][0], value, scale), (name, got[name][0], value)


# --------------------------------------------------------------------------
# the DBC itself


def test_dbc_describes_the_five_frames(db: Database) -> None:
    assert DBC_PATH.is_file()
    assert {m.frame_id: m.name for m in db.messages} == dict(FRAME_NAMES)
    senders = {
        IMU_RATE_ID: "IMU",
        IMU_ATTITUDE_ID: "IMU",
        DVL_VELOCITY_ID: "DVL",
        DVL_STATUS_ID: "DVL",
        DEPTH_ID: "DEPTH",
    }
    for message in db.messages:
        assert message.length == FRAME_LENGTH
        assert not message.is_extended_frame
        assert message.frame_id < 0x800
        assert message.senders == [senders[message.frame_id]]
        assert message.comment
        for signal in message.signals:
            assert signal.byte_order == "little_endian", signal.name
            assert signal.receivers == ["GATEWAY"], signal.name
            assert signal.comment, signal.name


def test_dbc_units_and_dvl_bottom_lock_comment(db: Database) -> None:
    units = {
        "IMU_RATE": {"YawRate": "rad/s", "PitchRate": "rad/s", "RollRate": "rad/s"},
        "IMU_ATTITUDE": {"Heading": "rad", "Roll": "rad", "Pitch": "rad"},
        "DVL_VELOCITY": {"Vx": "m/s", "Vy": "m/s", "Vz": "m/s"},
        "DVL_STATUS": {"FigureOfMerit": "m/s", "Altitude": "m"},
        "DEPTH": {"Depth": "m"},
    }
    for message_name, signal_units in units.items():
        message = db.get_message_by_name(message_name)
        for signal_name, unit in signal_units.items():
            assert message.get_signal_by_name(signal_name).unit == unit
    dvl = db.get_message_by_name("DVL_VELOCITY")
    assert sum(s.length for s in dvl.signals) == 64
    comment = dvl.get_signal_by_name("BottomLock").comment
    assert comment is not None and "zero velocity" in comment


# --------------------------------------------------------------------------
# agreement with cantools, both directions


@settings(deadline=None)
@given(sensor_frames)
def test_what_we_encode_cantools_decodes(db: Database, frame: SensorFrame) -> None:
    arbitration_id, payload = encode(frame)
    assert isinstance(payload, bytes) and len(payload) == FRAME_LENGTH
    name, signals = _as_signals(frame)
    message = db.get_message_by_frame_id(arbitration_id)
    assert message.name == name
    decoded = message.decode(payload, decode_choices=False)
    assert isinstance(decoded, dict)
    assert set(decoded) == set(signals)
    for signal_name, (value, scale) in signals.items():
        got = decoded[signal_name]
        assert isinstance(got, int | float), (signal_name, got)
        assert _close(got, value, scale), (signal_name, decoded, value)


def _cantools_values(message_name: str) -> st.SearchStrategy[dict[str, Any]]:
    def signal(low: float, high: float) -> st.SearchStrategy[float]:
        return st.floats(min_value=low, max_value=high, allow_nan=False)

    rate = signal(-3.2768, 3.2767)
    velocity = signal(-32.768, 32.767)
    bit = st.integers(0, 1)
    fields: dict[str, dict[str, st.SearchStrategy[Any]]] = {
        "IMU_RATE": {"YawRate": rate, "PitchRate": rate, "RollRate": rate, "SampleCount": counts16},
        "IMU_ATTITUDE": {
            "Heading": signal(-3.1416, 3.1416),
            "Roll": rate,
            "Pitch": rate,
            "SampleCount": counts16,
        },
        "DVL_VELOCITY": {
            "Vx": velocity,
            "Vy": velocity,
            "Vz": velocity,
            "BottomLock": bit,
            "VelocityValid": bit,
            "SampleCount": counts14,
        },
        "DVL_STATUS": {"FigureOfMerit": signal(0.0, 65.535), "Altitude": signal(0.0, 655.35),
                       "SampleCount": counts14},
        "DEPTH": {"Depth": signal(-2147483.648, 2147483.647), "SampleCount": counts16},
    }
    return st.fixed_dictionaries(fields[message_name])


@settings(deadline=None)
@given(st.data(), st.sampled_from(sorted(FRAME_NAMES.values())))
def test_what_cantools_encodes_we_decode(db: Database, data: st.DataObject, name: str) -> None:
    message = db.get_message_by_name(name)
    values = data.draw(_cantools_values(name))
    payload = message.encode(values, strict=True)
    frame = decode(message.frame_id, payload)
    frame_name, signals = _as_signals(frame)
    assert frame_name == name
    for signal_name, value in values.items():
        got, scale = signals[signal_name]
        assert _close(got, value, scale), (signal_name, got, value)
    # Same layout bit for bit: re-encoding our decode reproduces cantools' bytes.
    assert encode(frame) == (message.frame_id, bytes(payload))


@given(sensor_frames)
def test_decode_inverts_encode_within_half_a_step(frame: SensorFrame) -> None:
    arbitration_id, payload = encode(frame)
    decoded = decode(arbitration_id, payload)
    _assert_frames_close(decoded, frame)
    # Quantisation is idempotent: a decoded frame encodes to the same bytes.
    assert encode(decoded) == (arbitration_id, payload)


@given(st.sampled_from(sorted(FRAME_NAMES)), st.binary(min_size=8, max_size=8))
def test_any_payload_decodes_finite_or_raises(arbitration_id: int, payload: bytes) -> None:
    try:
        frame = decode(arbitration_id, payload)
    except FrameDecodeError as exc:
        assert arbitration_id == IMU_ATTITUDE_ID and "heading" in str(exc)
        return
    _, signals = _as_signals(frame)
    assert all(math.isfinite(value) for value, _ in signals.values())
    if isinstance(frame, ImuAttitude):
        assert -math.pi <= frame.heading <= math.pi


def test_decode_accepts_bytearray_and_ignores_reserved_bits() -> None:
    _, depth_payload = encode(Depth(12.5, 3))
    assert depth_payload[4:6] == b"\x00\x00"
    dirty_depth = bytearray(depth_payload)
    dirty_depth[4:6] = b"\xaa\xbb"
    assert decode(DEPTH_ID, memoryview(bytes(dirty_depth))) == Depth(12.5, 3)
    _, status = encode(DvlStatus(0.01, None, 3))
    dirty_status = bytearray(status)
    dirty_status[4:6] = b"\xff\xff"
    dirty_status[6] |= 0b11  # the two reserved bits below the counter
    assert decode(DVL_STATUS_ID, dirty_status) == DvlStatus(0.01, None, 3)


def test_encode_rounds_to_the_scale() -> None:
    _, payload = encode(ImuRate(0.12344, -0.00006, 0.0, 65535))
    assert struct.unpack("<hhhH", payload) == (1234, -1, 0, 65535)
    _, payload = encode(DvlVelocity(1.0004, 0.0, -0.0016, True, False, 9))
    assert struct.unpack("<hhhH", payload) == (1000, 0, -2, 0b1 | (9 << 2))
    _, payload = encode(DvlStatus(0.0126, 3.456, 9))
    assert struct.unpack("<HHHH", payload) == (13, 346, 0, 9 << 2)


def test_dvl_usable_requires_bottom_lock_and_valid() -> None:
    for lock in (False, True):
        for valid in (False, True):
            arbitration_id, payload = encode(DvlVelocity(0.0, 0.0, 0.0, lock, valid, 0))
            frame = decode(arbitration_id, payload)
            assert isinstance(frame, DvlVelocity)
            assert (frame.bottom_lock, frame.velocity_valid) == (lock, valid)
            assert frame.usable is (lock and valid)


# --------------------------------------------------------------------------
# malformed frames


@pytest.mark.parametrize("arbitration_id", sorted(FRAME_NAMES))
@pytest.mark.parametrize("length", [0, 1, 7, 9, 64])
def test_wrong_length_is_rejected(arbitration_id: int, length: int) -> None:
    with pytest.raises(FrameDecodeError) as info:
        decode(arbitration_id, bytes(length))
    message = str(info.value)
    assert FRAME_NAMES[arbitration_id] in message
    assert f"{length} bytes" in message and "expected 8" in message


@pytest.mark.parametrize("arbitration_id", [0x000, 0x102, 0x122, 0x7FF, 0x1FFFFFFF])
def test_unknown_id_is_rejected(arbitration_id: int) -> None:
    with pytest.raises(FrameDecodeError) as info:
        decode(arbitration_id, bytes(8))
    message = str(info.value)
    assert "unknown arbitration id" in message
    assert f"0x{arbitration_id:X}" in message
    assert "IMU_RATE" in message  # names what would have been accepted


@pytest.mark.parametrize("raw", [HEADING_RAW_MAX + 1, -HEADING_RAW_MAX - 1, INT16[1], INT16[0]])
def test_heading_outside_pi_is_rejected(raw: int) -> None:
    payload = struct.pack("<hhhH", raw, 0, 0, 1)
    with pytest.raises(FrameDecodeError) as info:
        decode(IMU_ATTITUDE_ID, payload)
    message = str(info.value)
    assert "IMU_ATTITUDE" in message and "heading" in message and "[-pi, pi]" in message


@pytest.mark.parametrize("raw", [HEADING_RAW_MAX, -HEADING_RAW_MAX])
def test_heading_half_a_step_beyond_pi_is_accepted_and_clamped(raw: int) -> None:
    frame = decode(IMU_ATTITUDE_ID, struct.pack("<hhhH", raw, 0, 0, 1))
    assert isinstance(frame, ImuAttitude)
    assert frame.heading == math.copysign(math.pi, raw)


# --------------------------------------------------------------------------
# values that do not fit


@pytest.mark.parametrize(
    ("frame", "field"),
    [
        (ImuRate(3.3, 0.0, 0.0, 0), "yaw_rate"),
        (ImuRate(0.0, -3.3, 0.0, 0), "pitch_rate"),
        (ImuRate(0.0, 0.0, math.nan, 0), "roll_rate"),
        (ImuRate(0.0, 0.0, 0.0, 1 << 16), "sample_count"),
        (ImuRate(0.0, 0.0, 0.0, -1), "sample_count"),
        (ImuAttitude(3.15, 0.0, 0.0, 0), "heading"),
        (ImuAttitude(-2 * math.pi, 0.0, 0.0, 0), "heading"),
        (ImuAttitude(math.inf, 0.0, 0.0, 0), "heading"),
        (ImuAttitude(0.0, 4.0, 0.0, 0), "roll"),
        (ImuAttitude(0.0, 0.0, -3.28, 0), "pitch"),
        (DvlVelocity(33.0, 0.0, 0.0, True, True, 0), "vx"),
        (DvlVelocity(0.0, -32.77, 0.0, True, True, 0), "vy"),
        (DvlVelocity(0.0, 0.0, -math.inf, True, True, 0), "vz"),
        (DvlVelocity(0.0, 0.0, 0.0, True, True, 1 << 14), "sample_count"),
        (DvlStatus(-0.003, None, 0), "figure_of_merit"),
        (DvlStatus(65.6, None, 0), "figure_of_merit"),
        (DvlStatus(0.01, 655.35, 0), "altitude"),  # all ones means "not available"
        (DvlStatus(0.01, -1.0, 0), "altitude"),
        (Depth(2.2e6, 0), "depth"),
        (Depth(-2.2e6, 0), "depth"),
        (Depth(math.nan, 0), "depth"),
    ],
)
def test_out_of_range_values_do_not_encode(frame: SensorFrame, field: str) -> None:
    with pytest.raises(FrameEncodeError) as info:
        encode(frame)
    message = str(info.value)
    assert field in message
    assert _as_signals(frame)[0] in message



# Signals whose range is their integer's full width: a frame with that one field set.
_FULL_WIDTH_SIGNALS: list[tuple[str, str, Any]] = [
    ("IMU_RATE", "YawRate", lambda v: ImuRate(v, 0.0, 0.0, 0)),
    ("DVL_VELOCITY", "Vx", lambda v: DvlVelocity(v, 0.0, 0.0, True, True, 0)),
    ("DVL_STATUS", "FigureOfMerit", lambda v: DvlStatus(v, None, 0)),
    ("DEPTH", "Depth", lambda v: Depth(v, 0)),
]


@pytest.mark.parametrize(("name", "signal", "make"), _FULL_WIDTH_SIGNALS)
def test_the_dbc_range_edges_encode_and_one_step_beyond_is_refused(
        db: Database, name: str, signal: str, make: Any) -> None:
    """The DBC's minimum and maximum (cantools) are sent exactly; one scale step beyond is a
    FrameEncodeError naming the field, not struct's own error from packing a raw that does not
    fit (which the drivers do not catch)."""
    sig = db.get_message_by_name(name).get_signal_by_name(signal)
    for edge, beyond in ((sig.minimum, sig.minimum - sig.scale), (sig.maximum, sig.maximum + sig.scale)):
        decoded = db.decode_message(name, encode(make(edge))[1])
        assert decoded[signal] == pytest.approx(edge, abs=sig.scale * 1e-3)
        with pytest.raises(FrameEncodeError, match=name):
            encode(make(beyond))


def test_heading_encode_error_says_to_wrap() -> None:
    with pytest.raises(FrameEncodeError, match=r"wrap the heading to \(-pi, pi\]"):
        encode(ImuAttitude(4.0, 0.0, 0.0, 0))


def test_encode_errors_are_value_errors_and_non_frames_are_type_errors() -> None:
    assert issubclass(FrameEncodeError, ValueError)
    assert issubclass(FrameDecodeError, ValueError)
    with pytest.raises(TypeError, match="cannot encode"):
        encode("not a frame")  # type: ignore[arg-type]


# --------------------------------------------------------------------------
# sample counters


@pytest.mark.parametrize("fid", sorted(FRAME_NAMES))
def test_the_counter_modulus_is_the_dbc_signal_width(db: Database, fid: int) -> None:
    signal = db.get_message_by_frame_id(fid).get_signal_by_name("SampleCount")
    assert SAMPLE_COUNT_MODULUS[fid] == 1 << signal.length


def test_the_dbc_gives_each_sensor_a_sample_period(db: Database) -> None:
    periods = {m.name: m.cycle_time for m in db.messages}
    assert periods == {"IMU_RATE": 100, "IMU_ATTITUDE": 100, "DVL_VELOCITY": 200, "DVL_STATUS": 200, "DEPTH": 1000}


def test_the_dvl_counter_sits_beside_its_flags() -> None:
    _, payload = encode(DvlVelocity(0.0, 0.0, 0.0, True, False, (1 << 14) - 1))
    assert payload[6:] == b"\xfd\xff"  # lock set, valid clear, 14 ones
    frame = decode(DVL_VELOCITY_ID, payload)
    assert isinstance(frame, DvlVelocity)
    assert (frame.bottom_lock, frame.velocity_valid, frame.sample_count) == (True, False, (1 << 14) - 1)


def test_a_dvl_status_without_altitude_round_trips() -> None:
    frame = decode(*encode(DvlStatus(0.025, None, 7)))
    assert frame == DvlStatus(0.025, None, 7)
    assert decode(DVL_STATUS_ID, encode(DvlStatus(0.0, 12.34, 7))[1]) == DvlStatus(0.0, 12.34, 7)


def test_decoded_frames_are_immutable() -> None:
    """Frames are values handed from the CAN thread to the filter: nothing may change one on the way."""
    frames: list[Any] = [ImuRate(0.1, 0.0, 0.0, 1), ImuAttitude(0.2, 0.0, 0.0, 1),
                         DvlVelocity(1.0, 0.0, 0.0, True, True, 1), DvlStatus(0.01, 20.0, 1), Depth(30.0, 1)]
    for frame in frames:
        field = dataclasses.fields(frame)[0].name
        with pytest.raises(AttributeError):
            setattr(frame, field, 0)
