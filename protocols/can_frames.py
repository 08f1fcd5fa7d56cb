"""Encode and decode the sensor frames of ``auv_nav.dbc`` (IMU, DVL, depth).

This module is a pure codec in the style of h11: bytes in, frozen dataclasses
out, and back. It opens no bus, imports no python-can and reads no clock; the
CAN link adapter in ``links`` owns the bus and stamps each decoded
frame with its receive time mapped onto mission time.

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
    "ANGLE_SCALE",
    "DBC_PATH",
    "DEPTH_ID",
    "DEPTH_SCALE",
    "DVL_VELOCITY_ID",
    "FIGURE_OF_MERIT_SCALE",
    "FRAME_LENGTH",
    "FRAME_NAMES",
    "IMU_ATTITUDE_ID",
    "IMU_RATE_ID",
    "RATE_SCALE",
    "VELOCITY_SCALE",
    "Depth",
    "DvlVelocity",
    "FrameDecodeError",
    "FrameEncodeError",
    "ImuAttitude",
    "ImuRate",
    "SensorFrame",
    "SequenceTracker",
    "decode",
    "encode",
]

DBC_PATH: Final[Path] = Path(__file__).with_name("auv_nav.dbc")
"""The CAN database these frames are described in, for cantools and CAN tools."""

IMU_RATE_ID: Final = 0x100
IMU_ATTITUDE_ID: Final = 0x101
DVL_VELOCITY_ID: Final = 0x120
DEPTH_ID: Final = 0x130

FRAME_NAMES: Final[Mapping[int, str]] = MappingProxyType(
    {
        IMU_RATE_ID: "IMU_RATE",
        IMU_ATTITUDE_ID: "IMU_ATTITUDE",
        DVL_VELOCITY_ID: "DVL_VELOCITY",
        DEPTH_ID: "DEPTH",
    }
)
"""Arbitration id -> DBC message name, for every frame this module knows."""

FRAME_LENGTH: Final = 8
"""Every frame is a full classic CAN payload (DLC 8)."""

RATE_SCALE: Final = 1e-4
"""rad/s per LSB of the IMU rates."""
ANGLE_SCALE: Final = 1e-4
"""rad per LSB of heading, roll and pitch."""
VELOCITY_SCALE: Final = 1e-3
"""m/s per LSB of the DVL velocities."""
FIGURE_OF_MERIT_SCALE: Final = 0.005
"""m/s per LSB of the DVL figure of merit (6 bits: 0 .. 0.315 m/s)."""
DEPTH_SCALE: Final = 1e-3
"""m per LSB of depth."""

_INT16_MIN: Final = -(1 << 15)
_INT16_MAX: Final = (1 << 15) - 1
_INT32_MIN: Final = -(1 << 31)
_INT32_MAX: Final = (1 << 31) - 1
_FOM_MAX_RAW: Final = (1 << 6) - 1
_SEQ_MAX: Final = 255

# round(pi / 1e-4) = 31416, i.e. 3.1416 rad: the largest raw heading within
# half a scale step of pi. Anything beyond is not a wrapped heading.
_HEADING_MAX_RAW: Final = round(math.pi / ANGLE_SCALE)

# Byte layouts (little-endian, no padding), matching auv_nav.dbc bit for bit.
_IMU_STRUCT: Final = struct.Struct("<hhhBx")  # three int16, seq u8, reserved
_DVL_STRUCT: Final = struct.Struct("<hhhBB")  # vx vy vz, flags|fom<<2, seq
_DEPTH_STRUCT: Final = struct.Struct("<iB3x")  # depth int32, seq u8, reserved

_BOTTOM_LOCK_BIT: Final = 0x01
_VELOCITY_VALID_BIT: Final = 0x02
_FOM_SHIFT: Final = 2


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
    seq: int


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
    seq: int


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
    figure_of_merit: float
    seq: int

    @property
    def usable(self) -> bool:
        """Whether the velocity may be fused: bottom lock and a valid solution."""
        return self.bottom_lock and self.velocity_valid


@dataclass(frozen=True, slots=True)
class Depth:
    """Depth below the surface (m, positive down = NED z), frame ``DEPTH`` (0x130)."""

    depth: float
    seq: int


SensorFrame: TypeAlias = ImuRate | ImuAttitude | DvlVelocity | Depth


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


def _check_seq(arbitration_id: int, seq: int) -> int:
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= _SEQ_MAX:
        raise FrameEncodeError(
            f"{_frame_label(arbitration_id)}: seq = {seq!r} is not an integer in 0..255; "
            "wrap the counter modulo 256"
        )
    return seq


def _encode_rate(frame: ImuRate) -> bytes:
    fid = IMU_RATE_ID
    return _IMU_STRUCT.pack(
        _to_raw(fid, "yaw_rate", frame.yaw_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "pitch_rate", frame.pitch_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "roll_rate", frame.roll_rate, RATE_SCALE, "rad/s", _INT16_MIN, _INT16_MAX),
        _check_seq(fid, frame.seq),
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
        _check_seq(fid, frame.seq),
    )


def _encode_dvl(frame: DvlVelocity) -> bytes:
    fid = DVL_VELOCITY_ID
    fom = _to_raw(
        fid, "figure_of_merit", frame.figure_of_merit, FIGURE_OF_MERIT_SCALE, "m/s", 0, _FOM_MAX_RAW
    )
    flags = (
        (_BOTTOM_LOCK_BIT if frame.bottom_lock else 0)
        | (_VELOCITY_VALID_BIT if frame.velocity_valid else 0)
        | (fom << _FOM_SHIFT)
    )
    return _DVL_STRUCT.pack(
        _to_raw(fid, "vx", frame.vx, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "vy", frame.vy, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        _to_raw(fid, "vz", frame.vz, VELOCITY_SCALE, "m/s", _INT16_MIN, _INT16_MAX),
        flags,
        _check_seq(fid, frame.seq),
    )


def _encode_depth(frame: Depth) -> bytes:
    fid = DEPTH_ID
    return _DEPTH_STRUCT.pack(
        _to_raw(fid, "depth", frame.depth, DEPTH_SCALE, "m", _INT32_MIN, _INT32_MAX),
        _check_seq(fid, frame.seq),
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
    if isinstance(frame, Depth):
        return DEPTH_ID, _encode_depth(frame)
    raise TypeError(
        f"cannot encode {type(frame).__name__}: expected ImuRate, ImuAttitude, DvlVelocity or Depth"
    )


# --------------------------------------------------------------------------
# decode


def _decode_rate(data: bytes) -> ImuRate:
    yaw, pitch, roll, seq = _IMU_STRUCT.unpack(data)
    return ImuRate(
        yaw_rate=yaw * RATE_SCALE,
        pitch_rate=pitch * RATE_SCALE,
        roll_rate=roll * RATE_SCALE,
        seq=seq,
    )


def _decode_attitude(data: bytes) -> ImuAttitude:
    heading, roll, pitch, seq = _IMU_STRUCT.unpack(data)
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
        seq=seq,
    )


def _decode_dvl(data: bytes) -> DvlVelocity:
    vx, vy, vz, flags, seq = _DVL_STRUCT.unpack(data)
    return DvlVelocity(
        vx=vx * VELOCITY_SCALE,
        vy=vy * VELOCITY_SCALE,
        vz=vz * VELOCITY_SCALE,
        bottom_lock=bool(flags & _BOTTOM_LOCK_BIT),
        velocity_valid=bool(flags & _VELOCITY_VALID_BIT),
        figure_of_merit=(flags >> _FOM_SHIFT) * FIGURE_OF_MERIT_SCALE,
        seq=seq,
    )


def _decode_depth(data: bytes) -> Depth:
    depth, seq = _DEPTH_STRUCT.unpack(data)
    return Depth(depth=depth * DEPTH_SCALE, seq=seq)


_DECODERS: Final[Mapping[int, Callable[[bytes], SensorFrame]]] = MappingProxyType(
    {
        IMU_RATE_ID: _decode_rate,
        IMU_ATTITUDE_ID: _decode_attitude,
        DVL_VELOCITY_ID: _decode_dvl,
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


# --------------------------------------------------------------------------
# lost-frame accounting


class SequenceTracker:
    """Counts frames lost on the bus from the 8-bit sequence counter of each id.

    Pure bookkeeping: the caller feeds it the id and sequence of every frame
    it receives, in receive order. A counter only tells the gap modulo 256, so
    a run of 256 lost frames is invisible, and a repeated or reordered frame
    reads as a large loss (classic CAN neither repeats nor reorders frames of
    one id, so on a healthy bus neither happens).
    """

    __slots__ = ("_last", "_lost", "_lost_total")

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self._lost: dict[int, int] = {}
        self._lost_total = 0

    def observe(self, arbitration_id: int, seq: int) -> int:
        """Record a received frame; return how many frames of its id were lost.

        That is the mod-256 gap to the previous frame of the same id minus
        one, and 0 for the first frame of an id.
        """
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq <= _SEQ_MAX:
            raise ValueError(f"sequence {seq!r} of id 0x{arbitration_id:X} is not in 0..255")
        previous = self._last.get(arbitration_id)
        self._last[arbitration_id] = seq
        lost = 0 if previous is None else (seq - previous - 1) % (_SEQ_MAX + 1)
        self._lost[arbitration_id] = self._lost.get(arbitration_id, 0) + lost
        self._lost_total += lost
        return lost

    @property
    def lost_total(self) -> int:
        """Frames lost over all ids since construction."""
        return self._lost_total

    @property
    def lost_by_id(self) -> Mapping[int, int]:
        """Frames lost per arbitration id (a snapshot; ids seen so far)."""
        return MappingProxyType(dict(self._lost))

    def lost(self, arbitration_id: int) -> int:
        """Frames lost of one arbitration id (0 if never seen)."""
        return self._lost.get(arbitration_id, 0)
