"""EvoLogics S2C USBL modem notifications (AT command interface), read passively, as ``auvgw.usbl_ping/1``.

Pure: lines in, events out; no socket, no clock.

Why this family
---------------
The AUV must stay silent: the receiver may only listen. EvoLogics S2C USBL
modems report, for every acoustic message they *receive*, the message itself
(``RECVIM``: an instant message, up to 64 bytes) and, when no two-way range
exists, the direction it came from (``USBLANGLES``), with the time the
measurement was taken on the modem's clock, which can be disciplined to UTC
(PPS/NTP) so the one-way travel time from a beacon that transmits on a known
clock is available. The AT interface is documented publicly and is plain
text lines over TCP (the modem's Ethernet port) or serial, so a driver can be
checked against the documentation. Blueprint SeaTrac's passive fixes
(``CID_XCVR_FIX``) would also do, but its binary-in-hex frames carry no
receive timestamp of the modem's own, which one-way ranging needs.

The notifications this module reads (fields as documented; ``\\r\\n`` ends a line)::

    RECVIM,<length>,<source>,<destination>,<flag>,<duration us>,<rssi>,<integrity>,<velocity>,<data>
    USBLANGLES,<current time>,<measurement time>,<remote address>,<lbearing>,<lelevation>,
               <bearing>,<elevation>,<roll>,<pitch>,<yaw>,<rssi>,<integrity>,<accuracy>

Times in seconds on the modem's clock, angles in radians. ``lbearing`` and
``lelevation`` are in the modem's own frame; the driver takes that frame as
the array frame of ``protocols/acoustic.py`` (x to the bow, y to starboard,
z down) turned by ``mounting_yaw_deg``. ``bearing``/``elevation`` are
compensated by the modem's own AHRS and are not used: the gateway has its
own attitude.

The beacons are ours, and their instant message says who they are and when
they sent (:func:`beacon_message`): ``AG1,<id>,<seq>,<tx_time>,<lat>,<lon>,<depth>``
(tx_time to 10 us, latitude and longitude to 1e-6 degree: 64 bytes at most).
A ping is a ``RECVIM`` and a ``USBLANGLES`` from the same source address,
in either order, one after the other (:class:`PingAssembler`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final, Literal, TypeAlias

from protocols.acoustic import UsblPing
from protocols.payloads import PayloadError

__all__ = [
    "BEACON_MAGIC",
    "DEFAULT_PORT",
    "Dropped",
    "PingAssembler",
    "RecvIm",
    "UsblAngles",
    "beacon_message",
    "encode_recvim",
    "encode_usblangles",
    "parse_line",
]

DEFAULT_PORT: Final = 9200
"""The S2C modem's TCP port for the AT interface."""
BEACON_MAGIC: Final = b"AG1"

Reason: TypeAlias = Literal["malformed", "wrong_type", "overlong", "foreign_message", "unpaired", "implausible"]


@dataclass(frozen=True, slots=True)
class Dropped:
    reason: Reason
    detail: str


@dataclass(frozen=True, slots=True)
class RecvIm:
    length: int
    source: int
    destination: int
    flag: str
    duration_us: int
    rssi: int
    integrity: int
    velocity: float
    data: bytes


@dataclass(frozen=True, slots=True)
class UsblAngles:
    current_time: float
    measurement_time: float
    remote_address: int
    lbearing: float
    lelevation: float
    bearing: float
    elevation: float
    roll: float
    pitch: float
    yaw: float
    rssi: int
    integrity: int
    accuracy: float


Event: TypeAlias = RecvIm | UsblAngles | Dropped


def _finite(text: bytes) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not finite")
    return value


def parse_line(line: bytes) -> Event:
    """One notification line (without its ``\\r\\n``); never raises."""
    keyword = line.split(b",", 1)[0]
    try:
        if keyword == b"RECVIM":
            parts = line.split(b",", 9)
            if len(parts) != 10:
                raise ValueError(f"{len(parts) - 1} fields, 9 expected")
            length = int(parts[1])
            data = parts[9]
            if len(data) != length:
                raise ValueError(f"data of {len(data)} bytes, the length field says {length}")
            return RecvIm(length, int(parts[2]), int(parts[3]), parts[4].decode("ascii"), int(parts[5]),
                          int(parts[6]), int(parts[7]), _finite(parts[8]), data)
        if keyword == b"USBLANGLES":
            parts = line.split(b",")
            if len(parts) != 14:
                raise ValueError(f"{len(parts) - 1} fields, 13 expected")
            f = [_finite(p) for p in parts[1:]]
            return UsblAngles(f[0], f[1], int(parts[3]), f[3], f[4], f[5], f[6], f[7], f[8], f[9],
                              int(parts[11]), int(parts[12]), f[12])
    except (ValueError, UnicodeDecodeError) as exc:
        return Dropped("malformed", f"{keyword.decode(errors='replace')}: {exc}")
    return Dropped("wrong_type", f"notification {keyword[:20].decode(errors='replace')!r}")


def beacon_message(beacon_id: int, seq: int, tx_time: float, lat: float, lon: float, depth: float) -> bytes:
    """What one of our beacons sends as its instant message (at most 64 bytes)."""
    data = f"{BEACON_MAGIC.decode()},{beacon_id},{seq},{tx_time:.5f},{lat:.6f},{lon:.6f},{depth:.2f}".encode()
    if len(data) > 64:
        raise ValueError(f"beacon message of {len(data)} bytes, an S2C instant message holds 64")
    return data


def _read_beacon(data: bytes) -> tuple[int, int, float, float, float, float]:
    parts = data.split(b",")
    if len(parts) != 7 or parts[0] != BEACON_MAGIC:
        raise ValueError("not one of our beacons")
    return int(parts[1]), int(parts[2]), _finite(parts[3]), _finite(parts[4]), _finite(parts[5]), _finite(parts[6])


def _wrap(angle: float) -> float:
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


@dataclass
class PingAssembler:
    """Pairs a ``RECVIM`` and a ``USBLANGLES`` of one source into a :class:`UsblPing`.

    ``clock_offset_s`` is added to the modem's measurement time to make it
    mission (Unix) time: 0 for a modem disciplined to UTC. ``quality`` is
    ``1 - accuracy / max_accuracy`` clipped to [0, 1].
    """

    clock_offset_s: float = 0.0
    mounting_yaw_deg: float = 0.0
    max_accuracy: float = 0.2
    _messages: dict[int, RecvIm] = field(default_factory=dict)
    _angles: dict[int, UsblAngles] = field(default_factory=dict)

    def receive(self, event: RecvIm | UsblAngles) -> UsblPing | Dropped | None:
        if isinstance(event, RecvIm):
            if event.source in self._messages:
                del self._messages[event.source]
                self._angles.pop(event.source, None)
                self._messages[event.source] = event
                return Dropped("unpaired", f"a message from {event.source} without its angles")
            angles = self._angles.pop(event.source, None)
            if angles is None:
                self._messages[event.source] = event
                return None
            return self._ping(event, angles)
        if event.remote_address in self._angles:
            self._angles[event.remote_address] = event
            return Dropped("unpaired", f"angles from {event.remote_address} without their message")
        message = self._messages.pop(event.remote_address, None)
        if message is None:
            self._angles[event.remote_address] = event
            return None
        return self._ping(message, event)

    def _ping(self, message: RecvIm, angles: UsblAngles) -> UsblPing | Dropped:
        try:
            beacon_id, _, tx_time, lat, lon, depth = _read_beacon(message.data)
        except ValueError as exc:
            return Dropped("foreign_message", f"from address {message.source}: {exc}")
        quality = min(max(1.0 - angles.accuracy / self.max_accuracy, 0.0), 1.0)
        try:
            return UsblPing(beacon_id, lat, lon, depth, tx_time, angles.measurement_time + self.clock_offset_s,
                            _wrap(angles.lbearing - math.radians(self.mounting_yaw_deg)), angles.lelevation,
                            quality)
        except (PayloadError, ValueError) as exc:
            return Dropped("implausible", str(exc))


# --------------------------------------------------------------------------
# what the modem writes (for the emulator)


def encode_recvim(source: int, destination: int, data: bytes, rssi: int = -60, integrity: int = 180,
                  duration_us: int = 200_000, velocity: float = 0.0) -> bytes:
    return (f"RECVIM,{len(data)},{source},{destination},ack,{duration_us},{rssi},{integrity},{velocity:.2f},"
            .encode() + data + b"\r\n")


def encode_usblangles(current_time: float, measurement_time: float, remote_address: int, lbearing: float,
                      lelevation: float, accuracy: float, rssi: int = -60, integrity: int = 180) -> bytes:
    fields = [f"{current_time:.6f}", f"{measurement_time:.6f}", str(remote_address), f"{lbearing:.6f}",
              f"{lelevation:.6f}", f"{lbearing:.6f}", f"{lelevation:.6f}", "0.00", "0.00", "0.00", str(rssi),
              str(integrity), f"{accuracy:.4f}"]
    return ("USBLANGLES," + ",".join(fields)).encode() + b"\r\n"
