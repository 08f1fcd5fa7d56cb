"""MAVLink 2 codec: pymavlink used as a pure encoder/decoder, nothing more.

pymavlink's generated dialect module does framing, CRC and field packing
well; its ``mavutil`` layer mixes that with transports and picks the dialect
through an environment variable at import time.  This module keeps only the
codec, behind a small typed class, with the dialect chosen explicitly::

    from protocols.mavlink_codec import MavlinkCodec, mavlink

    codec = MavlinkCodec(system_id=1, component_id=191)
    data = codec.encode(mavlink.MAVLink_mission_count_message(2, 1, 3, 0))
    messages = peer_codec.decode(data)

There is no I/O and no clock here: the caller owns the socket and hands
datagrams (or stream chunks) to :meth:`MavlinkCodec.decode`.  One codec
instance per link: it carries that link's outgoing sequence number and the
parser state of its incoming byte stream (a packet split across two calls is
completed by the second one).

Note: the generated dialect itself honours ``MAV_IGNORE_CRC`` from the
environment when it is first imported; nothing here sets or reads it.
"""

from __future__ import annotations

from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # type: ignore[import-untyped,unused-ignore]

__all__ = ["AUTO_MODE", "MavMessage", "MavlinkCodec", "mavlink"]

#: ArduPilot's AUTO flight mode (``custom_mode``) per vehicle type: ArduSub for the
#: AUV, Rover for the boat. Every mode number of the system comes from here.
AUTO_MODE: dict[int, int] = {
    mavlink.MAV_TYPE_SUBMARINE: mavlink.SUB_MODE_AUTO,
    mavlink.MAV_TYPE_SURFACE_BOAT: mavlink.ROVER_MODE_AUTO,
}

#: A pymavlink message object (``mavlink.MAVLink_message`` or a subclass).
#: pymavlink ships no type information, so this is deliberately ``Any``.
MavMessage: TypeAlias = Any

_BAD_DATA = "BAD_DATA"
_UNKNOWN_PREFIX = "UNKNOWN_"


class MavlinkCodec:
    """Encode and decode MAVLink 2 messages for one link.

    ``encode`` stamps each message with this codec's system id, component id
    and its own wrapping sequence number.  ``decode`` never raises on
    garbage: corrupt or truncated packets and stray bytes are skipped and
    counted in :attr:`bad_data`; packets with a message id the dialect does
    not know are skipped and counted in :attr:`unknown`.
    """

    def __init__(self, system_id: int, component_id: int) -> None:
        if not 0 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(
                f"MAVLink ids must be 0..255, got system {system_id}, component {component_id}"
            )
        self.system_id = system_id
        self.component_id = component_id
        self._mav: Any = mavlink.MAVLink(file=None, srcSystem=system_id, srcComponent=component_id)
        # Bad bytes become BAD_DATA messages instead of exceptions.
        self._mav.robust_parsing = True
        #: Number of corrupt packets / runs of stray bytes skipped by decode.
        self.bad_data = 0
        #: Number of well-framed packets with a message id not in the dialect.
        self.unknown = 0

    @property
    def sequence(self) -> int:
        """Sequence number the next encoded packet will carry (0..255)."""
        seq: int = self._mav.seq
        return seq

    def encode(self, msg: MavMessage) -> bytes:
        """Pack ``msg`` as one MAVLink 2 packet from this codec's ids."""
        buf = bytes(msg.pack(self._mav))
        # MAVLink.send() would do this bookkeeping, but it also writes to a file.
        self._mav.seq = (self._mav.seq + 1) % 256
        self._mav.total_packets_sent += 1
        self._mav.total_bytes_sent += len(buf)
        return buf

    def decode(self, data: bytes) -> list[MavMessage]:
        """Return the complete, valid messages found in ``data``.

        Incomplete trailing bytes are kept for the next call.
        """
        try:
            parsed = self._mav.parse_buffer(data)
        except mavlink.MAVError:
            # Not expected with robust parsing; drop the stream state to
            # resynchronise on the next packet rather than raise.
            self.bad_data += 1
            self._mav.buf = bytearray()
            self._mav.buf_index = 0
            self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            return []
        messages: list[MavMessage] = []
        for msg in parsed or ():
            kind: str = msg.get_type()
            if kind == _BAD_DATA:
                self.bad_data += 1
            elif kind.startswith(_UNKNOWN_PREFIX):
                self.unknown += 1
            else:
                messages.append(msg)
        return messages
