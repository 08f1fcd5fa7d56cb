"""The MAVLink mission protocol, both ends, as sans-IO state machines.

This follows https://mavlink.io/en/services/mission.html and the way
QGroundControl (client) and ArduPilot (vehicle) behave on the wire:

* upload:   MISSION_COUNT -> MISSION_REQUEST_INT(seq) -> MISSION_ITEM_INT(seq)
            ... for every seq ... -> MISSION_ACK
* download: MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT(seq)
            -> MISSION_ITEM_INT(seq) ... -> MISSION_ACK (sent by the client)
* clear:    MISSION_CLEAR_ALL -> MISSION_ACK

Every message carries ``mission_type`` (MAV_MISSION_TYPE_MISSION, _FENCE,
_RALLY); the three kinds of plan are stored and transferred independently.

Design (h11 style)
------------------
There is no I/O and no clock in this module.  The caller feeds decoded
pymavlink messages to ``receive(msg, now)``, calls ``poll(now)`` when
``deadline`` has passed, and sends whatever message objects come back (with
:class:`protocols.mavlink_codec.MavlinkCodec`).  ``now`` is any monotonic time
in seconds chosen by the caller.

* :class:`MissionSender` is the client end (a GCS, our gateway).  It runs one
  operation at a time (upload, download or clear) and reports the result in
  :attr:`MissionSender.outcome` as a :class:`MissionOutcome`.
* :class:`MissionReceiver` is the vehicle end.  It keeps one plan per
  mission type in :attr:`MissionReceiver.missions`, serves downloads, and
  reports what changed through :meth:`MissionReceiver.take_events`.

How a message is handled is decided by a transition table per end, keyed by
(state, message type) for the sender and by message type for the receiver;
each entry is one small method.  Anything not in a table is ignored, which
is what makes stale and foreign traffic harmless.

Timeouts and retries
--------------------
Every message that needs an answer arms one :class:`_Retry`: the message,
its timeout, and a description of the awaited answer.  The spec's values
are the defaults (:class:`RetryPolicy`): 1.5 s for the answer to
MISSION_COUNT / MISSION_REQUEST_LIST / MISSION_CLEAR_ALL, 0.25 s per item,
5 retries.  When the timer expires the message is sent again; after the
fifth retry the operation ends with an error naming what never came, e.g.
``"upload to 1/1: no MISSION_REQUEST for item 3 after 5 retries"``.  Only
progress (a request for another item, an item stored) re-arms a timer with
fresh retries; repeated or out-of-sequence traffic is answered but does not
extend the deadline, so a peer repeating itself cannot stall an operation.

During an upload the sender, on its timer, re-sends the item it last sent;
the vehicle re-requests the item it is waiting for on its own timer.  Either
recovers a lost request or a lost item.  A lost final MISSION_ACK is
recovered because the vehicle answers a re-sent last item of the upload it
has just accepted with MISSION_ACK(ACCEPTED) again.

Duplicates
----------
Items that arrive out of sequence are dropped and the expected item is
requested again at once (spec).  An exact repeat of the item just stored is
dropped silently instead: re-requesting on it would answer every duplicated
packet with one more request, and the extra exchange would then repeat for
every later item.  The requesting end's timer already covers the case
where that repeat means "your request was lost".  A MISSION_ACK(ACCEPTED)
that arrives before the sender has sent the last item is stale (from an
earlier transfer) and ignored.  (Without the newer opaque plan ids, an
ACCEPTED delayed past the end of one upload and the start of the next
cannot be told from the real one; the protocol itself has that limit.)

Vehicle semantics
-----------------
A new mission replaces the stored one only when the upload is complete;
a failed or cancelled upload leaves the previous mission untouched.  An
upload of a mission type from a second peer while one is running is denied
(MAV_MISSION_DENIED) without disturbing the first; a new MISSION_COUNT from
the same peer restarts its upload (as ArduPilot does).  MISSION_COUNT with
count 0 clears.  In ArduPilot item 0 of a flight plan is the home position;
these state machines do not special-case it: the vehicle application puts
home into ``missions[MAV_MISSION_TYPE_MISSION][0]`` and interprets it, and a
client uploads or downloads item 0 like any other.

The client can abandon an operation with :meth:`MissionSender.cancel`, which
sends MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED); the vehicle then drops
the upload from that peer.

Not supported: the deprecated MISSION_ITEM (float coordinates) as an item
message (MISSION_REQUEST is accepted and answered with MISSION_ITEM_INT),
partial lists, and opaque plan ids (the dialect's MISSION_ACK has none).
"""

from __future__ import annotations

import enum
import math
import operator
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final, TypeAlias

from protocols.mavlink_codec import MavMessage, mavlink

__all__ = [
    "MAV_MISSION_TYPE_ALL",
    "MAV_MISSION_TYPE_FENCE",
    "MAV_MISSION_TYPE_MISSION",
    "MAV_MISSION_TYPE_RALLY",
    "MISSION_TYPES",
    "MissionCleared",
    "MissionError",
    "MissionItem",
    "MissionOutcome",
    "MissionReceiver",
    "MissionSender",
    "MissionStored",
    "ReceiverEvent",
    "RetryPolicy",
    "UploadFailed",
    "mission_result_name",
]

MAV_MISSION_TYPE_MISSION: Final[int] = int(mavlink.MAV_MISSION_TYPE_MISSION)
MAV_MISSION_TYPE_FENCE: Final[int] = int(mavlink.MAV_MISSION_TYPE_FENCE)
MAV_MISSION_TYPE_RALLY: Final[int] = int(mavlink.MAV_MISSION_TYPE_RALLY)
MAV_MISSION_TYPE_ALL: Final[int] = int(mavlink.MAV_MISSION_TYPE_ALL)
#: The mission types a plan can be stored for (ALL is only valid in CLEAR_ALL).
MISSION_TYPES: Final[tuple[int, ...]] = (
    MAV_MISSION_TYPE_MISSION,
    MAV_MISSION_TYPE_FENCE,
    MAV_MISSION_TYPE_RALLY,
)

_ACCEPTED: Final[int] = int(mavlink.MAV_MISSION_ACCEPTED)
_UNSUPPORTED: Final[int] = int(mavlink.MAV_MISSION_UNSUPPORTED)
_NO_SPACE: Final[int] = int(mavlink.MAV_MISSION_NO_SPACE)
_INVALID_SEQUENCE: Final[int] = int(mavlink.MAV_MISSION_INVALID_SEQUENCE)
_DENIED: Final[int] = int(mavlink.MAV_MISSION_DENIED)
_CANCELLED: Final[int] = int(mavlink.MAV_MISSION_OPERATION_CANCELLED)

_MAX_COUNT: Final[int] = 65535  # MISSION_COUNT.count is a uint16


class MissionError(Exception):
    """A mission operation was asked for something the protocol cannot do."""


def mission_result_name(result: int) -> str:
    """``MAV_MISSION_RESULT`` enum name of ``result`` (e.g. ``MAV_MISSION_DENIED``)."""
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(result)
    return str(entry.name) if entry is not None else f"MAV_MISSION_RESULT({result})"


def _mission_type_name(mission_type: int) -> str:
    entry = mavlink.enums["MAV_MISSION_TYPE"].get(mission_type)
    return str(entry.name) if entry is not None else f"MAV_MISSION_TYPE({mission_type})"


# --------------------------------------------------------------------------
# Mission items
# --------------------------------------------------------------------------

_FLOAT32: Final = struct.Struct("<f")
#: The one NaN every NaN field is mapped to (see MissionItem).
_NAN: Final[float] = float("nan")

#: Integer fields and the range of their MAVLink wire type.
_INT_FIELDS: Final[dict[str, tuple[int, int]]] = {
    "seq": (0, 0xFFFF),
    "frame": (0, 0xFF),
    "command": (0, 0xFFFF),
    "current": (0, 0xFF),
    "autocontinue": (0, 0xFF),
    "x": (-(2**31), 2**31 - 1),
    "y": (-(2**31), 2**31 - 1),
    "mission_type": (0, 0xFF),
}
_FLOAT_FIELDS: Final[tuple[str, ...]] = ("param1", "param2", "param3", "param4", "z")


def _as_float32(name: str, value: float) -> float:
    number = float(value)
    if math.isnan(number):
        return _NAN
    try:
        result: float = _FLOAT32.unpack(_FLOAT32.pack(number))[0]
    except OverflowError:
        raise ValueError(
            f"MissionItem.{name} = {value!r} does not fit a float32 MAVLink field"
        ) from None
    return result


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One MISSION_ITEM_INT, without its addressing.

    The constructor checks every integer against its MAVLink field width and
    rounds ``param1..param4`` and ``z`` to float32, the precision they have on
    the wire, so an item compares equal to itself after an upload and a
    download.  Every NaN (MAVLink's "no change" for some params) becomes the
    same NaN object, so items holding NaN compare equal too (tuple
    comparison, which dataclass equality uses, checks identity first).
    ``x``/``y`` are the raw int32 fields (degrees * 1e7 in global frames).
    """

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MAV_MISSION_TYPE_MISSION

    def __post_init__(self) -> None:
        for name, (low, high) in _INT_FIELDS.items():
            value = operator.index(getattr(self, name))
            if not low <= value <= high:
                raise ValueError(
                    f"MissionItem.{name} = {value} is outside {low}..{high},"
                    " the range of its MAVLink field"
                )
            object.__setattr__(self, name, value)
        for name in _FLOAT_FIELDS:
            object.__setattr__(self, name, _as_float32(name, getattr(self, name)))

    def to_msg(self, target_system: int, target_component: int) -> MavMessage:
        """This item as a MISSION_ITEM_INT addressed to ``target_system/target_component``."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    @classmethod
    def from_msg(cls, msg: MavMessage) -> MissionItem:
        """The item carried by a MISSION_ITEM_INT message."""
        if msg.get_type() != "MISSION_ITEM_INT":
            raise MissionError(f"expected a MISSION_ITEM_INT, got {msg.get_type()}")
        return cls(
            seq=msg.seq,
            frame=msg.frame,
            command=msg.command,
            current=msg.current,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=msg.x,
            y=msg.y,
            z=msg.z,
            mission_type=getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION),
        )


# --------------------------------------------------------------------------
# Shared pieces: retry timer, outcomes, events
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RetryPolicy:
    """Timeouts (seconds) and retry count; the defaults are the spec's."""

    reply_timeout: float = 1.5
    item_timeout: float = 0.25
    retries: int = 5


@dataclass(slots=True)
class _Retry:
    """A message waiting for an answer, and what to do if none comes."""

    message: MavMessage
    timeout: float
    awaited: str  # what never came, for the error: "MISSION_REQUEST for item 3"
    deadline: float
    retries: int = 0


@dataclass(frozen=True)
class MissionOutcome:
    """How a :class:`MissionSender` operation ended.

    ``items`` are the uploaded or downloaded items on success and empty on
    failure (never a partial mission).  ``ack_type`` is the MAV_MISSION_RESULT
    the operation ended with, whichever end sent it (ACCEPTED on every
    success), or None when it ended without a MISSION_ACK (a timeout).
    """

    operation: str  # "upload" | "download" | "clear"
    ok: bool
    items: tuple[MissionItem, ...]
    error: str | None
    ack_type: int | None


@dataclass(frozen=True, slots=True)
class MissionStored:
    """A complete upload was accepted and replaced the stored plan."""

    mission_type: int
    items: tuple[MissionItem, ...]
    from_system: int
    from_component: int


@dataclass(frozen=True, slots=True)
class MissionCleared:
    """The plan of ``mission_type`` was cleared (CLEAR_ALL or an upload of 0 items)."""

    mission_type: int


@dataclass(frozen=True, slots=True)
class UploadFailed:
    """An upload was abandoned; the stored plan is unchanged."""

    mission_type: int
    reason: str


ReceiverEvent: TypeAlias = MissionStored | MissionCleared | UploadFailed


def _describe(action: str, peer: tuple[int, int], mission_type: int) -> str:
    """``"upload to 1/1"``, with the mission type named unless it is the flight plan."""
    where = f"{action} {peer[0]}/{peer[1]}"
    if mission_type != MAV_MISSION_TYPE_MISSION:
        where += f" ({_mission_type_name(mission_type)})"
    return where


def _source(msg: MavMessage) -> tuple[int, int]:
    return int(msg.get_srcSystem()), int(msg.get_srcComponent())


def _mission_type(msg: MavMessage) -> int:
    return int(getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION))


def _addressed_to(msg: MavMessage, system: int | None, component: int | None) -> bool:
    """Whether ``msg`` targets ``system/component`` (None: any; 0 in msg: broadcast)."""
    target_system = getattr(msg, "target_system", 0)
    target_component = getattr(msg, "target_component", 0)
    return (system is None or target_system in (0, system)) and (
        component is None or target_component in (0, component)
    )


def _ack(target: tuple[int, int], result: int, mission_type: int) -> MavMessage:
    return mavlink.MAVLink_mission_ack_message(target[0], target[1], result, mission_type)


def _request(target: tuple[int, int], seq: int, mission_type: int) -> MavMessage:
    return mavlink.MAVLink_mission_request_int_message(target[0], target[1], seq, mission_type)


# --------------------------------------------------------------------------
# Client end
# --------------------------------------------------------------------------


class _SenderState(enum.Enum):
    IDLE = "idle"
    UPLOADING = "uploading"  # COUNT sent: answering requests until the final ACK
    AWAITING_COUNT = "awaiting count"  # REQUEST_LIST sent
    DOWNLOADING = "downloading"  # requesting items one by one
    CLEARING = "clearing"  # CLEAR_ALL sent


class MissionSender:
    """Client end of the mission protocol for one vehicle component and mission type.

    Start an operation with :meth:`upload`, :meth:`download` or
    :meth:`clear`, send what they return, feed every message from the link to
    :meth:`receive`, and call :meth:`poll` once :attr:`deadline` has passed.
    When :attr:`busy` turns false, :attr:`outcome` tells how it went.

    Only messages from ``target_system/target_component`` with this sender's
    ``mission_type`` are considered.  Give ``own_system``/``own_component``
    (the ids our codec sends with) to also ignore messages the vehicle
    addresses to someone else, e.g. the denial sent to a second uploader on a
    shared link.
    """

    def __init__(
        self,
        target_system: int,
        target_component: int,
        mission_type: int = MAV_MISSION_TYPE_MISSION,
        *,
        own_system: int | None = None,
        own_component: int | None = None,
        policy: RetryPolicy = RetryPolicy(),
    ) -> None:
        if mission_type not in MISSION_TYPES:
            raise MissionError(
                f"mission_type {mission_type} is not one of MISSION, FENCE, RALLY {MISSION_TYPES}"
            )
        self.target_system = target_system
        self.target_component = target_component
        self.mission_type = mission_type
        self.own_system = own_system
        self.own_component = own_component
        self.policy = policy
        self._target = (target_system, target_component)
        self._state = _SenderState.IDLE
        self._operation = ""
        self._retry: _Retry | None = None
        self._outcome: MissionOutcome | None = None
        # upload
        self._items: tuple[MissionItem, ...] = ()
        self._last_requested = -1
        self._highest_requested = -1
        # download
        self._count = 0
        self._received: list[MissionItem] = []

    # -- public state ------------------------------------------------------

    @property
    def busy(self) -> bool:
        """True while an operation is running."""
        return self._state is not _SenderState.IDLE

    @property
    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called, or None when idle."""
        return None if self._retry is None else self._retry.deadline

    @property
    def outcome(self) -> MissionOutcome | None:
        """Result of the last operation; None while one runs or before the first."""
        return self._outcome

    # -- starting operations -----------------------------------------------

    def upload(self, items: Sequence[MissionItem], now: float) -> list[MavMessage]:
        """Start uploading ``items`` (seq 0..n-1 in order, this sender's mission_type)."""
        items = tuple(items)
        if len(items) > _MAX_COUNT:
            raise MissionError(
                f"cannot upload {len(items)} items: MISSION_COUNT holds at most {_MAX_COUNT}"
            )
        for index, item in enumerate(items):
            if item.seq != index:
                raise MissionError(
                    f"item at position {index} has seq {item.seq}:"
                    " items must be numbered 0..n-1 in order"
                )
            if item.mission_type != self.mission_type:
                raise MissionError(
                    f"item {index} has mission_type {item.mission_type},"
                    f" this sender uploads mission_type {self.mission_type}"
                )
        self._begin("upload")
        self._items = items
        self._last_requested = -1
        self._highest_requested = -1
        count = mavlink.MAVLink_mission_count_message(*self._target, len(items), self.mission_type)
        awaited = "MISSION_REQUEST for item 0" if items else "MISSION_ACK"
        return self._send(count, _SenderState.UPLOADING, self.policy.reply_timeout, awaited, now)

    def download(self, now: float) -> list[MavMessage]:
        """Start downloading the vehicle's plan of this sender's mission_type."""
        self._begin("download")
        self._count = 0
        self._received = []
        request_list = mavlink.MAVLink_mission_request_list_message(
            *self._target, self.mission_type
        )
        return self._send(
            request_list,
            _SenderState.AWAITING_COUNT,
            self.policy.reply_timeout,
            "MISSION_COUNT",
            now,
        )

    def clear(self, now: float) -> list[MavMessage]:
        """Start clearing the vehicle's plan of this sender's mission_type."""
        self._begin("clear")
        clear_all = mavlink.MAVLink_mission_clear_all_message(*self._target, self.mission_type)
        return self._send(
            clear_all, _SenderState.CLEARING, self.policy.reply_timeout, "MISSION_ACK", now
        )

    def cancel(self, now: float) -> list[MavMessage]:
        """Abandon the running operation, telling the vehicle (MAV_MISSION_OPERATION_CANCELLED)."""
        if not self.busy:
            return []
        self._fail("cancelled", ack_type=_CANCELLED)
        return [_ack(self._target, _CANCELLED, self.mission_type)]

    # -- driving -----------------------------------------------------------

    def receive(self, msg: MavMessage, now: float) -> list[MavMessage]:
        """Handle one message from the link; return the messages to send."""
        if not self.busy or not self._accepts(msg):
            return []
        handler = _SENDER_TRANSITIONS.get((self._state, msg.get_type()))
        return [] if handler is None else handler(self, msg, now)

    def poll(self, now: float) -> list[MavMessage]:
        """Retransmit (or give up) if the deadline has passed."""
        retry = self._retry
        if retry is None or now < retry.deadline:
            return []
        if retry.retries >= self.policy.retries:
            self._fail(f"no {retry.awaited} after {retry.retries} retries")
            return []
        retry.retries += 1
        retry.deadline = now + retry.timeout
        return [retry.message]

    # -- transitions (see _SENDER_TRANSITIONS) -----------------------------

    def _on_upload_request(self, msg: MavMessage, now: float) -> list[MavMessage]:
        seq = int(msg.seq)
        if not 0 <= seq < len(self._items):
            return []  # not from this upload; our timer covers a real problem
        item = self._items[seq].to_msg(*self._target)
        if seq == self._last_requested:
            return [item]  # the vehicle asks again: answer, but it is no progress
        self._last_requested = seq
        self._highest_requested = max(self._highest_requested, seq)
        awaited = (
            f"MISSION_REQUEST for item {seq + 1}"
            if seq + 1 < len(self._items)
            else "MISSION_ACK after the last item"
        )
        return self._send(item, _SenderState.UPLOADING, self.policy.item_timeout, awaited, now)

    def _on_upload_ack(self, msg: MavMessage, now: float) -> list[MavMessage]:
        result = int(msg.type)
        if result != _ACCEPTED:
            self._fail_with(result)
        elif self._highest_requested == len(self._items) - 1:
            self._succeed(self._items)
        # else: ACCEPTED before the last item went out is a stale ACK; ignore it
        return []

    def _on_count(self, msg: MavMessage, now: float) -> list[MavMessage]:
        self._count = int(msg.count)
        if self._count == 0:
            return self._finish_download()
        return self._request_item(0, now)

    def _on_item(self, msg: MavMessage, now: float) -> list[MavMessage]:
        seq, expected = int(msg.seq), len(self._received)
        if seq == expected:
            self._received.append(MissionItem.from_msg(msg))
            if len(self._received) == self._count:
                return self._finish_download()
            return self._request_item(expected + 1, now)
        if seq == expected - 1:
            return []  # a repeat of the item just stored
        return [_request(self._target, expected, self.mission_type)]  # out of sequence: ask again

    def _on_download_ack(self, msg: MavMessage, now: float) -> list[MavMessage]:
        result = int(msg.type)
        if result != _ACCEPTED:  # ACCEPTED here can only be stale
            self._fail_with(result)
        return []

    def _on_clear_ack(self, msg: MavMessage, now: float) -> list[MavMessage]:
        result = int(msg.type)
        if result == _ACCEPTED:
            self._succeed(())
        else:
            self._fail_with(result)
        return []

    # -- helpers -----------------------------------------------------------

    def _accepts(self, msg: MavMessage) -> bool:
        if _source(msg) != self._target or _mission_type(msg) != self.mission_type:
            return False
        return _addressed_to(msg, self.own_system, self.own_component)

    def _begin(self, operation: str) -> None:
        if self.busy:
            raise MissionError(f"cannot start a {operation}: a {self._operation} is still running")
        self._operation = operation
        self._outcome = None

    def _send(
        self, msg: MavMessage, state: _SenderState, timeout: float, awaited: str, now: float
    ) -> list[MavMessage]:
        """Send ``msg`` and wait ``timeout`` for ``awaited``, with fresh retries."""
        self._state = state
        self._retry = _Retry(msg, timeout, awaited, now + timeout)
        return [msg]

    def _request_item(self, seq: int, now: float) -> list[MavMessage]:
        request = _request(self._target, seq, self.mission_type)
        awaited = f"MISSION_ITEM_INT for item {seq}"
        return self._send(request, _SenderState.DOWNLOADING, self.policy.item_timeout, awaited, now)

    def _finish_download(self) -> list[MavMessage]:
        self._succeed(tuple(self._received))
        return [_ack(self._target, _ACCEPTED, self.mission_type)]

    def _describe(self) -> str:
        preposition = {"upload": "to", "download": "from"}.get(self._operation, "on")
        return _describe(f"{self._operation} {preposition}", self._target, self.mission_type)

    def _succeed(self, items: tuple[MissionItem, ...]) -> None:
        self._end(MissionOutcome(self._operation, True, items, None, _ACCEPTED))

    def _fail(self, what: str, ack_type: int | None = None) -> None:
        error = f"{self._describe()}: {what}"
        self._end(MissionOutcome(self._operation, False, (), error, ack_type))

    def _fail_with(self, result: int) -> None:
        self._fail(f"vehicle answered MISSION_ACK {mission_result_name(result)}", ack_type=result)

    def _end(self, outcome: MissionOutcome) -> None:
        self._outcome = outcome
        self._state = _SenderState.IDLE
        self._retry = None
        self._items = ()
        self._received = []


_SenderHandler: TypeAlias = Callable[[MissionSender, MavMessage, float], list[MavMessage]]

#: (state, incoming message type) -> handler.  Anything else is ignored.
_SENDER_TRANSITIONS: Final[dict[tuple[_SenderState, str], _SenderHandler]] = {
    (_SenderState.UPLOADING, "MISSION_REQUEST_INT"): MissionSender._on_upload_request,
    (
        _SenderState.UPLOADING,
        "MISSION_REQUEST",
    ): MissionSender._on_upload_request,  # legacy, same answer
    (_SenderState.UPLOADING, "MISSION_ACK"): MissionSender._on_upload_ack,
    (_SenderState.AWAITING_COUNT, "MISSION_COUNT"): MissionSender._on_count,
    (_SenderState.AWAITING_COUNT, "MISSION_ACK"): MissionSender._on_download_ack,
    (_SenderState.DOWNLOADING, "MISSION_ITEM_INT"): MissionSender._on_item,
    (_SenderState.DOWNLOADING, "MISSION_ACK"): MissionSender._on_download_ack,
    (_SenderState.CLEARING, "MISSION_ACK"): MissionSender._on_clear_ack,
}


# --------------------------------------------------------------------------
# Vehicle end
# --------------------------------------------------------------------------


@dataclass(slots=True)
class _Inbound:
    """An upload in progress on the vehicle, for one mission type."""

    peer: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem]
    retry: _Retry


class MissionReceiver:
    """Vehicle end of the mission protocol (behaves like ArduPilot on the wire).

    :attr:`missions` holds the stored plan of each mission type; the vehicle
    application may read it, or set it (e.g. home as item 0) when no upload
    of that type is running.  Replies are addressed to the peer that sent
    the request.  Messages not addressed to ``own_system/own_component``
    (or broadcast, id 0) are ignored.  With ``max_items``, larger uploads
    are refused with MAV_MISSION_NO_SPACE.
    """

    def __init__(
        self,
        own_system: int,
        own_component: int,
        *,
        max_items: int | None = None,
        policy: RetryPolicy = RetryPolicy(),
    ) -> None:
        self.own_system = own_system
        self.own_component = own_component
        self.max_items = max_items
        self.policy = policy
        self.missions: dict[int, list[MissionItem]] = {t: [] for t in MISSION_TYPES}
        self._uploads: dict[int, _Inbound] = {}
        # mission type -> (system, component, count) of the last accepted upload,
        # to repeat the final ACK when the uploader re-sends its last item.
        self._accepted: dict[int, tuple[int, int, int]] = {}
        self._events: list[ReceiverEvent] = []

    @property
    def deadline(self) -> float | None:
        """When :meth:`poll` must next be called, or None when no upload runs."""
        return min((u.retry.deadline for u in self._uploads.values()), default=None)

    def uploading(self, mission_type: int = MAV_MISSION_TYPE_MISSION) -> tuple[int, int] | None:
        """The (system, component) uploading ``mission_type`` now, if any."""
        upload = self._uploads.get(mission_type)
        return None if upload is None else upload.peer

    def take_events(self) -> list[ReceiverEvent]:
        """Events since the last call, oldest first."""
        events, self._events = self._events, []
        return events

    def receive(self, msg: MavMessage, now: float) -> list[MavMessage]:
        """Handle one message from the link; return the messages to send."""
        handler = _RECEIVER_TRANSITIONS.get(msg.get_type())
        if handler is None or not _addressed_to(msg, self.own_system, self.own_component):
            return []
        return handler(self, msg, now)

    def poll(self, now: float) -> list[MavMessage]:
        """Re-request overdue items, or abandon uploads whose retries are used up."""
        out: list[MavMessage] = []
        for upload in list(self._uploads.values()):
            retry = upload.retry
            if now < retry.deadline:
                continue
            if retry.retries >= self.policy.retries:
                self._abandon(upload, f"no {retry.awaited} after {retry.retries} retries")
                out.append(_ack(upload.peer, _CANCELLED, upload.mission_type))
            else:
                retry.retries += 1
                retry.deadline = now + retry.timeout
                out.append(retry.message)
        return out

    # -- transitions (see _RECEIVER_TRANSITIONS) ---------------------------

    def _on_count(self, msg: MavMessage, now: float) -> list[MavMessage]:
        peer, mission_type, count = _source(msg), _mission_type(msg), int(msg.count)
        if mission_type not in MISSION_TYPES:
            return [_ack(peer, _UNSUPPORTED, mission_type)]
        running = self._uploads.get(mission_type)
        if running is not None and running.peer != peer:
            return [_ack(peer, _DENIED, mission_type)]  # the running upload goes on
        self._uploads.pop(mission_type, None)  # the same peer starts over
        if self.max_items is not None and count > self.max_items:
            return [_ack(peer, _NO_SPACE, mission_type)]
        if count == 0:
            self._clear(mission_type)
            return [_ack(peer, _ACCEPTED, mission_type)]
        retry = self._item_request(peer, mission_type, 0, now)
        self._uploads[mission_type] = _Inbound(peer, mission_type, count, [], retry)
        return [retry.message]

    def _on_item(self, msg: MavMessage, now: float) -> list[MavMessage]:
        peer, mission_type, seq = _source(msg), _mission_type(msg), int(msg.seq)
        upload = self._uploads.get(mission_type)
        if upload is None or upload.peer != peer:
            if self._accepted.get(mission_type) == (*peer, seq + 1):
                return [_ack(peer, _ACCEPTED, mission_type)]  # our final ACK was lost
            return []
        expected = len(upload.items)
        if seq == expected - 1:
            return []  # a repeat of the item just stored
        if seq != expected:
            return [_request(peer, expected, mission_type)]  # out of sequence: ask again
        upload.items.append(MissionItem.from_msg(msg))
        if len(upload.items) < upload.count:
            upload.retry = self._item_request(peer, mission_type, expected + 1, now)
            return [upload.retry.message]
        del self._uploads[mission_type]
        self.missions[mission_type] = list(upload.items)
        self._accepted[mission_type] = (*peer, upload.count)
        self._events.append(MissionStored(mission_type, tuple(upload.items), *peer))
        return [_ack(peer, _ACCEPTED, mission_type)]

    def _on_request(self, msg: MavMessage, now: float) -> list[MavMessage]:
        peer, mission_type, seq = _source(msg), _mission_type(msg), int(msg.seq)
        if mission_type not in MISSION_TYPES:
            return [_ack(peer, _UNSUPPORTED, mission_type)]
        items = self.missions[mission_type]
        if not 0 <= seq < len(items):
            return [_ack(peer, _INVALID_SEQUENCE, mission_type)]
        return [items[seq].to_msg(*peer)]

    def _on_request_list(self, msg: MavMessage, now: float) -> list[MavMessage]:
        peer, mission_type = _source(msg), _mission_type(msg)
        if mission_type not in MISSION_TYPES:
            return [_ack(peer, _UNSUPPORTED, mission_type)]
        count = len(self.missions[mission_type])
        return [mavlink.MAVLink_mission_count_message(peer[0], peer[1], count, mission_type)]

    def _on_clear_all(self, msg: MavMessage, now: float) -> list[MavMessage]:
        peer, mission_type = _source(msg), _mission_type(msg)
        if mission_type == MAV_MISSION_TYPE_ALL:
            types: tuple[int, ...] = MISSION_TYPES
        elif mission_type in MISSION_TYPES:
            types = (mission_type,)
        else:
            return [_ack(peer, _UNSUPPORTED, mission_type)]
        if any(t in self._uploads and self._uploads[t].peer != peer for t in types):
            return [_ack(peer, _DENIED, mission_type)]
        for t in types:
            self._uploads.pop(t, None)  # the uploader itself asked for a clear
            self._clear(t)
        return [_ack(peer, _ACCEPTED, mission_type)]

    def _on_ack(self, msg: MavMessage, now: float) -> list[MavMessage]:
        upload = self._uploads.get(_mission_type(msg))
        result = int(msg.type)
        if upload is not None and upload.peer == _source(msg) and result != _ACCEPTED:
            self._abandon(upload, f"uploader answered MISSION_ACK {mission_result_name(result)}")
        return []  # otherwise: a downloader's final ACK, nothing to do

    # -- helpers -----------------------------------------------------------

    def _clear(self, mission_type: int) -> None:
        self.missions[mission_type] = []
        self._accepted.pop(mission_type, None)
        self._events.append(MissionCleared(mission_type))

    def _item_request(
        self, peer: tuple[int, int], mission_type: int, seq: int, now: float
    ) -> _Retry:
        """A request for item ``seq``, with a fresh item timer and retries."""
        request = _request(peer, seq, mission_type)
        timeout = self.policy.item_timeout
        return _Retry(request, timeout, f"MISSION_ITEM_INT for item {seq}", now + timeout)

    def _abandon(self, upload: _Inbound, what: str) -> None:
        del self._uploads[upload.mission_type]
        where = _describe("upload from", upload.peer, upload.mission_type)
        self._events.append(UploadFailed(upload.mission_type, f"{where}: {what}"))


_ReceiverHandler: TypeAlias = Callable[[MissionReceiver, MavMessage, float], list[MavMessage]]

#: Incoming message type -> handler.  Anything else is ignored.
_RECEIVER_TRANSITIONS: Final[dict[str, _ReceiverHandler]] = {
    "MISSION_COUNT": MissionReceiver._on_count,
    "MISSION_ITEM_INT": MissionReceiver._on_item,
    "MISSION_REQUEST_INT": MissionReceiver._on_request,
    "MISSION_REQUEST": MissionReceiver._on_request,  # legacy, answered with MISSION_ITEM_INT
    "MISSION_REQUEST_LIST": MissionReceiver._on_request_list,
    "MISSION_CLEAR_ALL": MissionReceiver._on_clear_all,
    "MISSION_ACK": MissionReceiver._on_ack,
}
