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

MAVLink 2 signing (https://mavlink.io/en/guide/message_signing.html) is
pymavlink's own, switched on by giving the codec a :class:`MavlinkSigning`:
every packet it encodes carries the 13-byte signature (link id, 48-bit
timestamp, first 6 bytes of SHA-256 over key, packet and the two), and every
signed packet it decodes is checked. Two things differ from pymavlink's
defaults, on purpose:

* the signature is checked *before* the timestamp is recorded: pymavlink
  records a stream's timestamp first, so one forged packet with a timestamp
  far ahead would make every genuine packet after it look replayed;
* nothing unsigned is accepted except what the configuration names (by
  default RADIO_STATUS, which a SiK radio injects unsigned: ArduPilot's rule
  for a vehicle with a key), and a packet that is signed but fails its check
  is never let through as if it were unsigned.

The timestamp is in 10 us units since 2015-01-01 00:00 UTC and goes up by
at least one per packet, never back: the link hands the codec its wall clock
(:meth:`MavlinkCodec.set_time`) and the codec keeps the maximum of that, its
last timestamp plus one and the newest timestamp it verified from its peer.
Rejections are counted by reason (:meth:`MavlinkCodec.signing_stats`).

Note: the generated dialect itself honours ``MAV_IGNORE_CRC`` from the
environment when it is first imported; nothing here sets or reads it.
"""

from __future__ import annotations

import hashlib
import hmac
from dataclasses import dataclass, field
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # type: ignore[import-untyped,unused-ignore]

__all__ = ["AUTO_MODE", "SIGNING_EPOCH_UNIX_S", "MavMessage", "MavlinkCodec", "MavlinkSigning", "mavlink",
           "parse_signing_key", "signing_timestamp"]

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

#: 2015-01-01 00:00:00 UTC, the origin of MAVLink 2 signature timestamps.
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_KEY_BYTES = 32
#: A stream never heard before is accepted when its timestamp is at most this far behind
#: ours (one minute in 10 us units, the spec's and pymavlink's window).
NEW_STREAM_WINDOW = 6_000_000
_SIGNATURE_LEN = 6  # bytes of the truncated SHA-256 at the end of a signed packet
_TIMESTAMP_MAX = (1 << 48) - 1


def signing_timestamp(unix_s: float) -> int:
    """A wall-clock time (Unix seconds) as a MAVLink 2 signature timestamp: 10 us since 2015."""
    return min(max(int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000), 0), _TIMESTAMP_MAX)


def parse_signing_key(text: str) -> bytes:
    """A key file's text (64 hex digits on one line) as the 32-byte secret; ValueError says what is wrong."""
    body = text.strip()
    if "\n" in body:
        raise ValueError("must hold the key on one line (64 hex digits)")
    if len(body) != 2 * SIGNING_KEY_BYTES:
        raise ValueError(f"holds {len(body)} characters, a key is {2 * SIGNING_KEY_BYTES} hex digits "
                         f"({SIGNING_KEY_BYTES} bytes)")
    bad = next((i for i, c in enumerate(body) if c not in "0123456789abcdefABCDEF"), None)
    if bad is not None:
        raise ValueError(f"has {body[bad]!r} at position {bad + 1}, a key is hex digits only (0-9, a-f)")
    key = bytes.fromhex(body)
    if not any(key):
        # ArduPilot reads an all-zero key as "no key" and would accept anything
        raise ValueError("is all zeros, which autopilots read as signing switched off")
    return key


@dataclass(frozen=True, slots=True)
class MavlinkSigning:
    """The signing side of one link: the shared secret, our link id, what may come unsigned."""

    key: bytes = field(repr=False)  # never in a log line
    link_id: int = 0
    accept_unsigned: frozenset[int] = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

    def __post_init__(self) -> None:
        if len(self.key) != SIGNING_KEY_BYTES:
            raise ValueError(f"a MAVLink signing key is {SIGNING_KEY_BYTES} bytes, got {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"a MAVLink link id is 0..255, got {self.link_id}")


class _SigningMAVLink(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's parser with the checks in the right order and every rejection counted by reason."""

    def __init__(self, signing: MavlinkSigning, system_id: int, component_id: int) -> None:
        super().__init__(file=None, srcSystem=system_id, srcComponent=component_id)
        self.signing.secret_key = signing.key
        self.signing.link_id = signing.link_id
        self.signing.sign_outgoing = True
        self.signing.allow_unsigned_callback = self._allow_unsigned
        self.accept_unsigned = signing.accept_unsigned
        self.counts = {"signed_accepted": 0, "bad_signature": 0, "replayed": 0, "unsigned_rejected": 0,
                       "unsigned_accepted": 0}
        self._signature_failed = False

    def decode(self, msgbuf: bytearray) -> MavMessage:
        self._signature_failed = False
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        # pymavlink's hook, called for every packet with the signed flag
        key = self.signing.secret_key
        expected = hashlib.sha256(key + bytes(msgbuf[:-_SIGNATURE_LEN])).digest()[:_SIGNATURE_LEN]
        if not hmac.compare_digest(expected, bytes(msgbuf[-_SIGNATURE_LEN:])):
            return self._fail("bad_signature")
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-_SIGNATURE_LEN], "little")
        stream = (link_id, srcSystem, srcComponent)
        last = self.signing.stream_timestamps.get(stream)
        if (timestamp <= last) if last is not None else (timestamp + NEW_STREAM_WINDOW < self.signing.timestamp):
            return self._fail("replayed")
        self.signing.stream_timestamps[stream] = timestamp
        # what we send next is later than anything we verified (the spec's clock catch-up)
        self.signing.timestamp = max(self.signing.timestamp, timestamp)
        self.counts["signed_accepted"] += 1
        return True

    def _fail(self, reason: str) -> bool:
        self._signature_failed = True
        self.counts[reason] += 1
        return False

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        # pymavlink asks this both for unsigned packets and for signed ones that failed:
        # a failed signature is an attack or a wrong key, never "unsigned"
        if self._signature_failed:
            return False
        if msg_id in self.accept_unsigned:
            self.counts["unsigned_accepted"] += 1
            return True
        self.counts["unsigned_rejected"] += 1
        return False


class MavlinkCodec:
    """Encode and decode MAVLink 2 messages for one link.

    ``encode`` stamps each message with this codec's system id, component id
    and its own wrapping sequence number.  ``decode`` never raises on
    garbage: corrupt or truncated packets and stray bytes are skipped and
    counted in :attr:`bad_data`; packets with a message id the dialect does
    not know are skipped and counted in :attr:`unknown`.

    With ``signing``, every packet is signed and only verified ones (and the
    unsigned message ids ``signing.accept_unsigned`` names) are decoded; the
    others are dropped and counted in :meth:`signing_stats`, not in
    :attr:`bad_data`.
    """

    def __init__(self, system_id: int, component_id: int, signing: MavlinkSigning | None = None) -> None:
        if not 0 <= system_id <= 255 or not 0 <= component_id <= 255:
            raise ValueError(
                f"MAVLink ids must be 0..255, got system {system_id}, component {component_id}"
            )
        self.system_id = system_id
        self.component_id = component_id
        self.signing = signing
        self._mav: Any = (mavlink.MAVLink(file=None, srcSystem=system_id, srcComponent=component_id)
                          if signing is None else _SigningMAVLink(signing, system_id, component_id))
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

    @property
    def signing_timestamp(self) -> int:
        """The timestamp the next signed packet will carry (10 us units since 2015)."""
        timestamp: int = self._mav.signing.timestamp
        return timestamp

    def set_time(self, unix_s: float) -> None:
        """Tell the codec the wall clock; its signature timestamps never go back, whatever it says."""
        self._mav.signing.timestamp = max(self._mav.signing.timestamp, signing_timestamp(unix_s))

    def signing_stats(self) -> dict[str, int]:
        """Packets accepted and rejected by the signature check, by reason (empty when signing is off).

        ``signed_accepted``, ``bad_signature`` (wrong key or altered packet), ``replayed``
        (timestamp not newer than the stream's last, or a new stream over a minute old),
        ``unsigned_rejected``, ``unsigned_accepted`` (the ids ``accept_unsigned`` names).
        """
        return dict(self._mav.counts) if isinstance(self._mav, _SigningMAVLink) else {}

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
                # a signature rejection was counted by its reason in the parser; it is not noise
                if not (self.signing is not None and msg.reason == "Invalid signature"):
                    self.bad_data += 1
            elif kind.startswith(_UNKNOWN_PREFIX):
                self.unknown += 1
            else:
                messages.append(msg)
        return messages
