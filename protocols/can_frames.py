"""Encode and decode the sensor frames of ``auv_nav.dbc`` (IMU, DVL, depth).

This module is a pure codec in the style of h11: bytes in, frozen dataclasses
out, and back. It opens no bus, imports no python-can and reads no clock.

**Time of validity.** Every frame ends with the sensor's own sample counter
(``sample_count``), incremented once per sample at the sensor's configured
rate (the DBC's ``GenMsgCycleTime``) and wrapping modulo
:data:`SAMPLE_COUNT_MODULUS`. The counter, not the frame's arrival, says
when the sample was taken: the receiver (``gateway.nav.sensor_time``) turns
it into mission time, and counts lost frames from it over gaps of any
length. Arrival time alone is not a time of validity: frames reach a busy
process in bursts.

The byte layout is written with :mod:`struct` rather than read from the DBC at
run time so that decoding costs nothing at import and cannot depend on a file
being found; the unit tests check, in both directions, that this layout and
``auv_nav.dbc`` (read by cantools) agree.

All frames are classic CAN, 11-bit identifiers, DLC 8, little-endian. Bits the
DBC does not assign are reserved: :func:`encode` sends them as zero and
:func:`decode` ignores them, so a sender may later add signals there without
breaking older receivers.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Final, TypeAlias

__all__ = [
    "ALTITUDE_SCALE",
    "ANGLE_SCALE",
    "DBC_PATH",
    "DEPTH_ID",
    "DEPTH_SCALE",
    "DVL_STATUS_ID",
    "DVL_VELOCITY_ID",
    "FIGURE_OF_MERIT_SCALE",
    "FRAME_LENGTH",
    "FRAME_NAMES",
    "IMU_ATTITUDE_ID",
    "IMU_RATE_ID",
    "RATE_SCALE",
    "SAMPLE_COUNT_MODULUS",
    "VELOCITY_SCALE",
    "Depth",
    "DvlStatus",
    "DvlVelocity",
    "FrameDecodeError",
    "FrameEncodeError",
    "ImuAttitude",
    "ImuRate",
    "SensorFrame",
    "decode",
    "encode",
]

DBC_PATH: Final[Path] = Path(__file__).with_name("auv_nav.dbc")
"""The CAN database these frames are described in, for cantools and CAN tools."""

IMU_RATE_ID: Final = 0x100
IMU_ATTITUDE_ID: Final = 0x101
DVL_VELOCITY_ID: Final = 0x120
DVL_STATUS_ID: Final = 0x121
DEPTH_ID: Final = 0x130

FRAME_NAMES: Final[Mapping[int, str]] = MappingProxyType(
    {
        IMU_RATE_ID: "IMU_RATE",
        IMU_ATTITUDE_ID: "IMU_ATTITUDE",
        DVL_VELOCITY_ID: "DVL_VELOCITY",
        DVL_STATUS_ID: "DVL_STATUS",
        DEPTH_ID: "DEPTH",
    }
)
"""Arbitration id -> DBC message name, for every frame this module knows."""

_COUNT16: Final = 1 << 16
_COUNT14: Final = 1 << 14

SAMPLE_COUNT_MODULUS: Final[Mapping[int, int]] = MappingProxyType(
    {
        IMU_RATE_ID: _COUNT16,
        IMU_ATTITUDE_ID: _COUNT16,
        DVL_VELOCITY_ID: _COUNT14,
        DVL_STATUS_ID: _COUNT14,
        DEPTH_ID: _COUNT16,
    }
)
"""Arbitration id -> the modulus its ``sample_count`` wraps at (16 bits; 14 on the DVL, whose
frame also holds its two flags)."""

FRAME_LENGTH: Final = 8
"""Every frame is a full classic CAN payload (DLC 8)."""

RATE_SCALE: Final = 1e-4
"""rad/s per LSB of the IMU rates."""
ANGLE_SCALE: Final = 1e-4
"""rad per LSB of heading, roll and pitch."""
VELOCITY_SCALE: Final = 1e-3
"""m/s per LSB of the DVL velocities."""
FIGURE_OF_MERIT_SCALE: Final = 1e-3
"""m/s per LSB of the DVL figure of merit (16 bits: 0 .. 65.535 m/s)."""
ALTITUDE_SCALE: Final = 0.01
"""m per LSB of the DVL's altitude above the seabed (16 bits; all ones: not available)."""
DEPTH_SCALE: Final = 1e-3
"""m per LSB of depth."""

_INT16_MIN: Final = -(1 << 15)
_INT16_MAX: Final = (1 << 15) - 1
_INT32_MIN: Final = -(1 << 31)
_INT32_MAX: Final = (1 << 31) - 1
_UINT16_MAX: Final = (1 << 16) - 1
_ALTITUDE_NOT_AVAILABLE: Final = _UINT16_MAX

# round(pi / 1e-4) = 31416, i.e. 3.1416 rad: the largest raw heading within
# half a scale step of pi. Anything beyond is not a wrapped heading.
_HEADING_MAX_RAW: Final = round(math.pi / ANGLE_SCALE)

# Byte layouts (little-endian, no padding), matching auv_nav.dbc bit for bit.
_IMU_STRUCT: Final = struct.Struct("<hhhH")  # three int16, sample count u16
_DVL_STRUCT: Final = struct.Struct("<hhhH")  # vx vy vz, flags | count << 2
_DVL_STATUS_STRUCT: Final = struct.Struct("<HH2xH")  # fom u16, altitude u16, reserved, count << 2
_DEPTH_STRUCT: Final = struct.Struct("<i2xH")  # depth int32, reserved, sample count u16

_BOTTOM_LOCK_BIT: Final = 0x01
_VELOCITY_VALID_BIT: Final = 0x02
_DVL_COUNT_SHIFT: Final = 2


class FrameEncodeError(ValueError):
    """A frame holds a value that its CAN signal cannot represent."""


class FrameDecodeError(ValueError):
    """A received CAN frame is not a well-formed sensor frame."""


@dataclass(frozen=True, slots=True)
class ImuRate:
    """Body angular rates (rad/s) from the IMU, frame ``IMU_RATE`` (0x100).

    Axes are the body frame: x forward, y starboard, z down, so a positive
    ``yaw_rate`` turns the heading clockwise (north towards east).
    """

    yaw_rate: float
    pitch_rate: float
    roll_rate: float
    sample_count: int


@dataclass(frozen=True, slots=True)
class ImuAttitude:
    """IMU attitude (rad), frame ``IMU_ATTITUDE`` (0x101).

    ``heading`` is the compass heading, clockwise from north, wrapped to
    (-pi, pi] (the decoder returns it within [-pi, pi]; -pi and pi are the
    same direction).
    """

    heading: float
    roll: float
    pitch: float
    sample_count: int


@dataclass(frozen=True, slots=True)
class DvlVelocity:
    """DVL velocity over the seabed (m/s, body frame), frame ``DVL_VELOCITY`` (0x120).

    A DVL that has lost the seabed still sends frames, usually with zero
    velocity. Those zeros are not a measurement: fusing them as "stationary"
    is a classic DVL integration failure. Consumers must check :attr:`usable`
    and treat an unusable frame as a missing measurement.
    """

    vx: float
    vy: float
    vz: float
    bottom_lock: bool
    velocity_valid: bool
    sample_count: int

    @property
    def usable(self) -> bool:
        """Whether the velocity may be fused: bottom lock and a valid solution."""
        return self.bottom_lock and self.velocity_valid


@dataclass(frozen=True, slots=True)
class DvlStatus:
    """The DVL's quality report for one ping, frame ``DVL_STATUS`` (0x121).

    ``sample_count`` is that of the ``DVL_VELOCITY`` frame of the same ping.
    ``figure_of_merit`` is the instrument's estimate of the velocity error
    (one sigma, m/s); ``altitude`` the range to the seabed (m), ``None``
    when the DVL has none.
    """

    figure_of_merit: float
    altitude: float | None
    sample_count: int


@dataclass(frozen=True, slots=True)
class Depth:
    """Depth below the surface (m, positive down = NED z), frame ``DEPTH`` (0x130)."""

    depth: float
    sample_count: int


SensorFrame: TypeAlias = ImuRate | ImuAttitude | DvlVelocity | DvlStatus | Depth


# --------------------------------------------------------------------------
# encode


def _frame_label(arbitration_id: int) -> str:
    return f"{FRAME_NAMES[arbitration_id]} (0x{arbitration_id:03X})"


def _to_raw(
    arbitration_id: int,
    field: str,
    value: float,
    scale: float,
    unit: str,
    raw_min: int,
    raw_max: int,
) -> int:
    """Quantise ``value`` to its signal's integer, refusing what does not fit.

    Rounds to the nearest step, so the wire value is within half a scale step
    of ``value``. Saturating instead would silently send a wrong measurement.
    """
    label = _frame_label(arbitration_id)
    if not math.isfinite(value):
        raise FrameEncodeError(f"{label}: {field} is {value!r}; a finite number is required")
    raw = round(value / scale)
    if not raw_min <= raw <= raw_max:
        raise FrameEncodeError(
            f"{label}: {field} = {value!r} {unit} does not fit the signal, "
            f"which holds [{raw_min * scale:g}, {raw_max * scale:g}] {unit}"
        )
    return raw


def _check_count(arbitration_id: int, count: int) -> int:
    modulus = SAMPLE_COUNT_MODULUS[arbitration_id]
    if isinstance(count, bool) or not isinstance(count, int) or not 0 <= count < modulus:
        raise FrameEncodeError(
            f"{_frame_label(arbitration_id)}: sample_count = {count!r} is not an integer in "
            f"0..{modulus - 1}; wrap the counter modulo {modulus}"
        )
    return count


def _encode_rate(frame: ImuRate) -> bytes:
    fid = IMU_RATE_ID
    return _IMU_STRUCT.pack(
        _to_raw(fid, "yaw_rate", frame.yaw_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "pitch_rate", frame.pitch_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "roll_rate", frame.roll_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _check_count(fid, frame.sample_count),
    )


def _encode_attitude(frame: ImuAttitude) -> bytes:
    fid = IMU_ATTITUDE_ID
    try:
        heading = _to_raw(
            fid, "heading", frame.heading, ANGLE_SCALE, "rad", -_HEADING_MAX_RAW, _HEADING_MAX_RAW
        )
    except FrameEncodeError as exc:
        raise FrameEncodeError(f"{exc}; wrap the heading to (-pi, pi] before encoding") from None
    return _IMU_STRUCT.pack(
        heading,
        _to_raw(fid, "roll", frame.roll, ANGLE_SCALE, "rad", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "pitch", frame.pitch, ANGLE_SCALE, "rad", _INT16_MIN, _INT16_MAX),
        _check_count(fid, frame.sample_count),
    )


def _encode_dvl(frame: DvlVelocity) -> bytes:
    fid = DVL_VELOCITY_ID
    flags = (_BOTTOM_LOCK_BIT if frame.bottom_lock else 0) | (_VELOCITY_VALID_BIT if frame.velocity_valid else 0)
    return _DVL_STRUCT.pack(
        _to_raw(fid, "vx", frame.vx, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "vy", frame.vy, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "vz", frame.vz, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        flags | _check_count(fid, frame.sample_count) << _DVL_COUNT_SHIFT,
    )


def _encode_dvl_status(frame: DvlStatus) -> bytes:
    fid = DVL_STATUS_ID
    altitude = _ALTITUDE_NOT_AVAILABLE if frame.altitude is None else _to_raw(
        fid, "altitude", frame.altitude, ALTITUDE_SCALE, "m", 0, _UINT16_MAX - 1)
    return _DVL_STATUS_STRUCT.pack(
        _to_raw(fid, "figure_of_merit", frame.figure_of_merit, FIGURE_OF_MERIT_SCALE, "m/s", 0, _UINT16_MAX),
        altitude,
        _check_count(fid, frame.sample_count) << _DVL_COUNT_SHIFT,
    )


def _encode_depth(frame: Depth) -> bytes:
    fid = DEPTH_ID
    return _DEPTH_STRUCT.pack(
        _to_raw(fid, "depth", frame.depth, DEPTH_SCALE, "m", _INT32_MIN, _INT32_MAX),
        _check_count(fid, frame.sample_count),
    )


def encode(frame: SensorFrame) -> tuple[int, bytes]:
    """Return ``(arbitration_id, payload)`` for ``frame``; the payload is 8 bytes.

    Values are rounded to the nearest scale step. Raises
    :class:`FrameEncodeError` naming the frame and field when a value is not
    finite or does not fit its signal, and :class:`TypeError` for an object
    that is not a :data:`SensorFrame`.
    """
    if isinstance(frame, ImuRate):
        return IMU_RATE_ID, _encode_rate(frame)
    if isinstance(frame, ImuAttitude):
        return IMU_ATTITUDE_ID, _encode_attitude(frame)
    if isinstance(frame, DvlVelocity):
        return DVL_VELOCITY_ID, _encode_dvl(frame)
    if isinstance(frame, DvlStatus):
        return DVL_STATUS_ID, _encode_dvl_status(frame)
    if isinstance(frame, Depth):
        return DEPTH_ID, _encode_depth(frame)
    raise TypeError(
        f"cannot encode {type(frame).__name__}: expected ImuRate, ImuAttitude, DvlVelocity, DvlStatus or Depth"
    )


# --------------------------------------------------------------------------
# decode


def _decode_rate(data: bytes) -> ImuRate:
    yaw, pitch, roll, count = _IMU_STRUCT.unpack(data)
    return ImuRate(
        yaw_rate=yaw * RATE_SCALE,
        pitch_rate=pitch * RATE_SCALE,
        roll_rate=roll * RATE_SCALE,
        sample_count=count,
    )


def _decode_attitude(data: bytes) -> ImuAttitude:
    heading, roll, pitch, count = _IMU_STRUCT.unpack(data)
    if not -_HEADING_MAX_RAW <= heading <= _HEADING_MAX_RAW:
        raise FrameDecodeError(
            f"{_frame_label(IMU_ATTITUDE_ID)}: heading {heading * ANGLE_SCALE:.4f} rad "
            f"(raw {heading}) is outside [-pi, pi]; the sender must wrap heading to (-pi, pi]"
        )
    # Clamp the half step beyond +-pi so consumers can rely on |heading| <= pi.
    return ImuAttitude(
        heading=min(max(heading * ANGLE_SCALE, -math.pi), math.pi),
        roll=roll * ANGLE_SCALE,
        pitch=pitch * ANGLE_SCALE,
        sample_count=count,
    )


def _decode_dvl(data: bytes) -> DvlVelocity:
    vx, vy, vz, tail = _DVL_STRUCT.unpack(data)
    return DvlVelocity(
        vx=vx * VELOCITY_SCALE,
        vy=vy * VELOCITY_SCALE,
        vz=vz * VELOCITY_SCALE,
        bottom_lock=bool(tail & _BOTTOM_LOCK_BIT),
        velocity_valid=bool(tail & _VELOCITY_VALID_BIT),
        sample_count=tail >> _DVL_COUNT_SHIFT,
    )


def _decode_dvl_status(data: bytes) -> DvlStatus:
    fom, altitude, tail = _DVL_STATUS_STRUCT.unpack(data)
    return DvlStatus(
        figure_of_merit=fom * FIGURE_OF_MERIT_SCALE,
        altitude=None if altitude == _ALTITUDE_NOT_AVAILABLE else altitude * ALTITUDE_SCALE,
        sample_count=tail >> _DVL_COUNT_SHIFT,
    )


def _decode_depth(data: bytes) -> Depth:
    depth, count = _DEPTH_STRUCT.unpack(data)
    return Depth(depth=depth * DEPTH_SCALE, sample_count=count)


_DECODERS: Final[Mapping[int, Callable[[bytes], SensorFrame]]] = MappingProxyType(
    {
        IMU_RATE_ID: _decode_rate,
        IMU_ATTITUDE_ID: _decode_attitude,
        DVL_VELOCITY_ID: _decode_dvl,
        DVL_STATUS_ID: _decode_dvl_status,
        DEPTH_ID: _decode_depth,
    }
)


def decode(arbitration_id: int, data: bytes | bytearray | memoryview) -> SensorFrame:
    """Decode one received frame (python-can's ``Message.data`` is accepted as is).

    Raises :class:`FrameDecodeError` naming the frame and the problem for an
    unknown arbitration id, a payload that is not 8 bytes, or a heading
    outside [-pi, pi] (plus half a scale step). Every field comes from an
    integer, so a decoded frame never holds NaN or infinity.
    """
    decoder = _DECODERS.get(arbitration_id)
    if decoder is None:
        known = ", ".join(f"0x{fid:03X} {name}" for fid, name in FRAME_NAMES.items())
        raise FrameDecodeError(
            f"unknown arbitration id 0x{arbitration_id:X}: not a sensor frame of auv_nav.dbc "
            f"(known: {known})"
        )
    payload = bytes(data)
    if len(payload) != FRAME_LENGTH:
        raise FrameDecodeError(
            f"{_frame_label(arbitration_id)}: payload is {len(payload)} bytes, "
            f"expected {FRAME_LENGTH} (classic CAN, DLC 8)"
        )
    return decoder(payload)
