"""Mission protocol: a MissionSender wired to a MissionReceiver over a fake network.

The fake network is a hub: every packet a node sends reaches every other
node, in order, immediately, unless a drop rule loses it.  Each node owns a
MavlinkCodec, so every message is stamped with real source ids; with
``via_bytes=True`` the receiving node also decodes the bytes, so the codec is
in the loop.  Time is a fake clock that jumps to the earliest deadline.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import random
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols.mavlink_codec import MavlinkCodec, mavlink
from protocols.mission import (
    MAV_MISSION_TYPE_ALL,
    MAV_MISSION_TYPE_FENCE,
    MAV_MISSION_TYPE_MISSION,
    MAV_MISSION_TYPE_RALLY,
    MissionCleared,
    MissionError,
    MissionItem,
    MissionOutcome,
    MissionReceiver,
    MissionSender,
    MissionStored,
    RetryPolicy,
    UploadFailed,
    mission_result_name,
)

MavMessage = Any
GCS = (255, 190)
OTHER_GCS = (254, 190)
VEHICLE = (1, 1)

ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
DENIED = mavlink.MAV_MISSION_DENIED
NO_SPACE = mavlink.MAV_MISSION_NO_SPACE
CANCELLED = mavlink.MAV_MISSION_OPERATION_CANCELLED
INVALID_SEQUENCE = mavlink.MAV_MISSION_INVALID_SEQUENCE
UNSUPPORTED = mavlink.MAV_MISSION_UNSUPPORTED

# (sending node, index of the message among that node's messages, message) -> bool
Rule = Callable[[str, int, MavMessage], bool]


# --------------------------------------------------------------------------
# The fake network
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Sent:
    time: float
    src: str
    msg: MavMessage
    dropped: bool

    @property
    def type(self) -> str:
        return str(self.msg.get_type())


@dataclass
class Node:
    name: str
    machine: MissionSender | MissionReceiver
    codec: MavlinkCodec


class FakeNetwork:
    def __init__(
        self,
        *,
        via_bytes: bool = False,
        drop: Rule | None = None,
        duplicate: Rule | None = None,
        delay: Callable[[str, int, MavMessage], float] | None = None,
    ) -> None:
        self.via_bytes = via_bytes
        self.drop = drop
        self.duplicate = duplicate
        self.delay = delay
        self.now = 0.0
        self.nodes: dict[str, Node] = {}
        # (delivery time, send order, sender, message, bytes); immediate packets are due now
        self.in_flight: list[tuple[float, int, str, MavMessage, bytes]] = []
        self.sent_by: Counter[str] = Counter()
        self.log: list[Sent] = []
        self.delivered: list[tuple[MavMessage, MavMessage]] = []  # (sent object, received object)
        self.newest_delivered = -1
        self.overtaken = 0

    def add(
        self, name: str, machine: MissionSender | MissionReceiver, ids: tuple[int, int]
    ) -> None:
        self.nodes[name] = Node(name, machine, MavlinkCodec(*ids))

    def send(self, name: str, msgs: Sequence[MavMessage]) -> None:
        node = self.nodes[name]
        for msg in msgs:
            index = self.sent_by[name]
            self.sent_by[name] += 1
            data = node.codec.encode(msg)  # stamps source ids and sequence, as a link would
            dropped = self.drop is not None and self.drop(name, index, msg)
            self.log.append(Sent(self.now, name, msg, dropped))
            if dropped:
                continue
            copies = 2 if self.duplicate is not None and self.duplicate(name, index, msg) else 1
            at = self.now + (self.delay(name, index, msg) if self.delay is not None else 0.0)
            for _ in range(copies):
                heapq.heappush(self.in_flight, (at, len(self.log), name, msg, data))

    def step(self) -> bool:
        """Deliver the oldest packet that is due to every other node."""
        if not self.in_flight or self.in_flight[0][0] > self.now:
            return False
        _, order, src, msg, data = heapq.heappop(self.in_flight)
        if order < self.newest_delivered:
            self.overtaken += 1  # a newer packet got there first
        self.newest_delivered = max(self.newest_delivered, order)
        for node in list(self.nodes.values()):
            if node.name == src:
                continue
            for received in node.codec.decode(data) if self.via_bytes else [msg]:
                self.delivered.append((msg, received))
                self.send(node.name, node.machine.receive(received, self.now))
        return True

    def pump(self) -> None:
        while self.step():
            pass

    def run(self, until: Callable[[], bool] | None = None, limit: float = 600.0) -> None:
        """Deliver what is due; jump to the next deadline or delivery; repeat until quiet."""
        self.pump()
        while until is None or not until():
            times = [d for n in self.nodes.values() if (d := n.machine.deadline) is not None]
            times += [self.in_flight[0][0]] if self.in_flight else []
            if not times:
                return
            self.now = max(self.now, min(times))
            assert self.now <= limit, "the protocol never settles"
            for node in list(self.nodes.values()):
                self.send(node.name, node.machine.poll(self.now))
            self.pump()

    def sent(self, src: str, msg_type: str | None = None) -> list[Sent]:
        return [s for s in self.log if s.src == src and (msg_type is None or s.type == msg_type)]


def pair(
    *,
    via_bytes: bool = False,
    drop: Rule | None = None,
    duplicate: Rule | None = None,
    delay: Callable[[str, int, MavMessage], float] | None = None,
    **kwargs: Any,
) -> tuple[FakeNetwork, MissionSender, MissionReceiver]:
    net = FakeNetwork(via_bytes=via_bytes, drop=drop, duplicate=duplicate, delay=delay)
    sender = MissionSender(*VEHICLE, own_system=GCS[0], own_component=GCS[1], **kwargs)
    receiver = MissionReceiver(*VEHICLE)
    net.add("gcs", sender, GCS)
    net.add("vehicle", receiver, VEHICLE)
    return net, sender, receiver


def finish(net: FakeNetwork, sender: MissionSender, msgs: list[MavMessage]) -> MissionOutcome:
    """Send what ``sender`` started with from its own node, and run until all is quiet."""
    (name,) = [node.name for node in net.nodes.values() if node.machine is sender]
    net.send(name, msgs)
    net.run()
    assert not sender.busy
    assert sender.outcome is not None
    return sender.outcome


def upload(net: FakeNetwork, sender: MissionSender, items: Sequence[MissionItem]) -> MissionOutcome:
    return finish(net, sender, sender.upload(items, net.now))


def download(net: FakeNetwork, sender: MissionSender) -> MissionOutcome:
    return finish(net, sender, sender.download(net.now))


def clear(net: FakeNetwork, sender: MissionSender) -> MissionOutcome:
    return finish(net, sender, sender.clear(net.now))


def drop_nth(src: str, n: int) -> Rule:
    return lambda name, index, msg: name == src and index == n


def silent_from(src: str, n: int) -> Rule:
    """``src`` goes quiet after its first ``n`` messages."""
    return lambda name, index, msg: name == src and index >= n


def waypoints(n: int, mission_type: int = MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
    """Home plus dives; z and params are not float32-exact and param4 is NaN on purpose."""
    return [
        MissionItem(
            seq=i,
            frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            command=mavlink.MAV_CMD_NAV_WAYPOINT,
            current=int(i == 0),
            autocontinue=1,
            param1=0.0,
            param2=2.1,
            param3=0.0,
            param4=math.nan,
            x=int((43.1 + 0.0001 * i) * 1e7),
            y=int((5.9 + 0.0002 * i) * 1e7),
            z=-(5.0 + 0.1 * i),
            mission_type=mission_type,
        )
        for i in range(n)
    ]


def fence(n: int) -> list[MissionItem]:
    return [
        MissionItem(
            seq=i,
            frame=mavlink.MAV_FRAME_GLOBAL_INT,
            command=mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            current=0,
            autocontinue=0,
            param1=float(n),
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=431000000 + 1000 * i,
            y=59000000 - 1000 * i,
            z=0.0,
            mission_type=MAV_MISSION_TYPE_FENCE,
        )
        for i in range(n)
    ]


def msg_from(ids: tuple[int, int], msg: MavMessage) -> MavMessage:
    """``msg`` stamped with source ``ids``, as a decoded message would be."""
    MavlinkCodec(*ids).encode(msg)
    return msg


def same_fields(a: MavMessage, b: MavMessage) -> bool:
    """Field-by-field equality, with NaN equal to NaN."""

    def key(msg: MavMessage) -> dict[str, Any]:
        return {
            k: "nan" if isinstance(v, float) and math.isnan(v) else v
            for k, v in msg.to_dict().items()
        }

    return key(a) == key(b)


via_bytes_modes = pytest.mark.parametrize("via_bytes", [False, True], ids=["objects", "bytes"])


# --------------------------------------------------------------------------
# Mission items
# --------------------------------------------------------------------------


def test_item_round_trips_through_message_and_bytes() -> None:
    item = waypoints(3)[2]
    assert item.z == pytest.approx(-5.2) and item.z != -5.2  # rounded to float32 at construction
    assert MissionItem.from_msg(item.to_msg(*VEHICLE)) == item
    (decoded,) = MavlinkCodec(*VEHICLE).decode(MavlinkCodec(*GCS).encode(item.to_msg(*VEHICLE)))
    assert MissionItem.from_msg(decoded) == item
    assert hash(MissionItem.from_msg(decoded)) == hash(item)


@given(
    params=st.lists(st.floats(allow_nan=True, width=32), min_size=5, max_size=5),
    x=st.integers(-(2**31), 2**31 - 1),
    y=st.integers(-(2**31), 2**31 - 1),
    seq=st.integers(0, 0xFFFF),
    command=st.integers(0, 0xFFFF),
    frame=st.integers(0, 255),
    mission_type=st.sampled_from([0, 1, 2]),
)
def test_any_item_survives_the_wire_identical(
    params: list[float], x: int, y: int, seq: int, command: int, frame: int, mission_type: int
) -> None:
    p1, p2, p3, p4, z = params
    item = MissionItem(seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z, mission_type)
    (decoded,) = MavlinkCodec(*VEHICLE).decode(MavlinkCodec(*GCS).encode(item.to_msg(1, 1)))
    assert MissionItem.from_msg(decoded) == item


def test_item_rejects_values_its_fields_cannot_hold() -> None:
    with pytest.raises(ValueError, match="seq"):
        MissionItem(70000, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="param1"):
        MissionItem(0, 0, 16, 0, 1, 1e39, 0, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="x"):
        MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, 2**31, 0, 0)
    with pytest.raises(MissionError):
        MissionItem.from_msg(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))


# --------------------------------------------------------------------------
# The three operations, clean link
# --------------------------------------------------------------------------


@via_bytes_modes
def test_upload_then_download_gives_identical_items(via_bytes: bool) -> None:
    net, sender, receiver = pair(via_bytes=via_bytes)
    items = waypoints(6)

    up = upload(net, sender, items)
    assert up == MissionOutcome("upload", True, tuple(items), None, ACCEPTED)
    assert receiver.missions[MAV_MISSION_TYPE_MISSION] == items
    assert receiver.take_events() == [MissionStored(MAV_MISSION_TYPE_MISSION, tuple(items), *GCS)]

    down = download(net, sender)
    assert down == MissionOutcome("download", True, tuple(items), None, ACCEPTED)
    assert receiver.take_events() == []
    if via_bytes:
        assert all(sent is not received for sent, received in net.delivered)


def test_upload_and_download_follow_the_spec_sequence() -> None:
    net, sender, _ = pair()
    upload(net, sender, waypoints(3))
    assert [(s.src, s.type, getattr(s.msg, "seq", None)) for s in net.log] == [
        ("gcs", "MISSION_COUNT", None),
        ("vehicle", "MISSION_REQUEST_INT", 0),
        ("gcs", "MISSION_ITEM_INT", 0),
        ("vehicle", "MISSION_REQUEST_INT", 1),
        ("gcs", "MISSION_ITEM_INT", 1),
        ("vehicle", "MISSION_REQUEST_INT", 2),
        ("gcs", "MISSION_ITEM_INT", 2),
        ("vehicle", "MISSION_ACK", None),
    ]
    net.log.clear()
    download(net, sender)
    assert [(s.src, s.type, getattr(s.msg, "seq", None)) for s in net.log] == [
        ("gcs", "MISSION_REQUEST_LIST", None),
        ("vehicle", "MISSION_COUNT", None),
        ("gcs", "MISSION_REQUEST_INT", 0),
        ("vehicle", "MISSION_ITEM_INT", 0),
        ("gcs", "MISSION_REQUEST_INT", 1),
        ("vehicle", "MISSION_ITEM_INT", 1),
        ("gcs", "MISSION_REQUEST_INT", 2),
        ("vehicle", "MISSION_ITEM_INT", 2),
        ("gcs", "MISSION_ACK", None),
    ]
    final_ack = net.log[-1].msg
    assert final_ack.type == ACCEPTED
    assert (final_ack.target_system, final_ack.target_component) == VEHICLE
    # every message is addressed to the other end and carries the mission type
    for s in net.log:
        target = VEHICLE if s.src == "gcs" else GCS
        assert (s.msg.target_system, s.msg.target_component) == target
        assert s.msg.mission_type == MAV_MISSION_TYPE_MISSION


@via_bytes_modes
def test_clear(via_bytes: bool) -> None:
    net, sender, receiver = pair(via_bytes=via_bytes)
    upload(net, sender, waypoints(4))
    receiver.take_events()

    assert clear(net, sender) == MissionOutcome("clear", True, (), None, ACCEPTED)
    assert receiver.missions[MAV_MISSION_TYPE_MISSION] == []
    assert receiver.take_events() == [MissionCleared(MAV_MISSION_TYPE_MISSION)]
    assert download(net, sender).items == ()


def test_empty_upload_clears() -> None:
    net, sender, receiver = pair()
    upload(net, sender, waypoints(2))
    receiver.take_events()
    outcome = upload(net, sender, [])
    assert outcome.ok and outcome.items == ()
    assert receiver.missions[MAV_MISSION_TYPE_MISSION] == []
    assert receiver.take_events() == [MissionCleared(MAV_MISSION_TYPE_MISSION)]


def test_fence_and_mission_are_stored_and_cleared_separately() -> None:
    net, plan, receiver = pair()
    geofence = MissionSender(
        *VEHICLE, MAV_MISSION_TYPE_FENCE, own_system=GCS[0], own_component=GCS[1]
    )
    mission_items, fence_items = waypoints(5), fence(4)

    assert upload(net, plan, mission_items).ok
    net.nodes["gcs"].machine = geofence
    assert upload(net, geofence, fence_items).ok
    assert receiver.missions[MAV_MISSION_TYPE_MISSION] == mission_items
    assert receiver.missions[MAV_MISSION_TYPE_FENCE] == fence_items
    assert receiver.missions[MAV_MISSION_TYPE_RALLY] == []

    assert download(net, geofence).items == tuple(fence_items)
    assert all(s.msg.mission_type == MAV_MISSION_TYPE_FENCE for s in net.log[-9:])
    assert clear(net, geofence).ok
    assert receiver.missions[MAV_MISSION_TYPE_FENCE] == []
    net.nodes["gcs"].machine = plan
    assert download(net, plan).items == tuple(mission_items)


def test_clear_all_types_at_once() -> None:
    receiver = MissionReceiver(*VEHICLE)
    receiver.missions[MAV_MISSION_TYPE_MISSION] = waypoints(2)
    receiver.missions[MAV_MISSION_TYPE_FENCE] = fence(3)
    clear_all = msg_from(
        GCS, mavlink.MAVLink_mission_clear_all_message(*VEHICLE, MAV_MISSION_TYPE_ALL)
    )
    (ack,) = receiver.receive(clear_all, 0.0)
    assert (ack.type, ack.mission_type) == (ACCEPTED, MAV_MISSION_TYPE_ALL)
    assert all(items == [] for items in receiver.missions.values())
    assert receiver.take_events() == [MissionCleared(t) for t in (0, 1, 2)]


# --------------------------------------------------------------------------
# Lost, duplicated and out-of-order packets
# --------------------------------------------------------------------------

ITEMS = 3
# Messages each end sends in a clean run with ITEMS items.
CLEAN_COUNTS = {
    "upload": {"gcs": 1 + ITEMS, "vehicle": ITEMS + 1},
    "download": {"gcs": 1 + ITEMS + 1, "vehicle": 1 + ITEMS},
    "clear": {"gcs": 1, "vehicle": 1},
}
LOSS_CASES = [
    pytest.param(op, src, n, id=f"{op}-{src}-{n}")
    for op, counts in CLEAN_COUNTS.items()
    for src, count in counts.items()
    for n in range(count)
]


@pytest.mark.parametrize(("operation", "src", "n"), LOSS_CASES)
def test_one_lost_message_is_recovered(operation: str, src: str, n: int) -> None:
    """Lose the n-th message one way (the last one is the final MISSION_ACK)."""
    net, sender, receiver = pair(drop=drop_nth(src, n), via_bytes=True)
    items = waypoints(ITEMS)
    if operation != "upload":
        receiver.missions[MAV_MISSION_TYPE_MISSION] = list(items)

    if operation == "upload":
        outcome = upload(net, sender, items)
    else:
        outcome = download(net, sender) if operation == "download" else clear(net, sender)
    assert outcome.ok, outcome.error
    assert sum(s.dropped for s in net.log) == 1
    if operation == "upload":
        assert receiver.missions[MAV_MISSION_TYPE_MISSION] == items
        assert [type(e) for e in receiver.take_events()] == [MissionStored]
    elif operation == "download":
        assert outcome.items == tuple(items)
    else:
        assert receiver.missions[MAV_MISSION_TYPE_MISSION] == []


def test_lost_final_ack_is_repeated_by_the_vehicle() -> None:
    items = waypoints(ITEMS)
    net, sender, receiver = pair(drop=drop_nth("vehicle", ITEMS))  # the vehicle's ACK
    assert upload(net, sender, items).ok
    assert net.now == pytest.approx(0.25)  # one item timeout, then the re-sent last item
    acks = net.sent("vehicle", "MISSION_ACK")
    assert [(s.time, s.dropped, s.msg.type) for s in acks] == [
        (0.0, True, ACCEPTED),
        (0.25, False, ACCEPTED),
    ]
    assert receiver.take_events() == [MissionStored(0, tuple(items), *GCS)]


@pytest.mark.parametrize("direction", ["gcs", "vehicle", "both"])
@via_bytes_modes
def test_duplicated_packets(direction: str, via_bytes: bool) -> None:
    def duplicate(name: str, index: int, msg: MavMessage) -> bool:
        return direction in (name, "both")

    net, sender, receiver = pair(duplicate=duplicate, via_bytes=via_bytes)
    items = waypoints(8)
    assert upload(net, sender, items).ok
    assert receiver.missions[MAV_MISSION_TYPE_MISSION] == items
    assert [type(e) for e in receiver.take_events()] == [MissionStored]
    assert download(net, sender).items == tuple(items)
    assert clear(net, sender).ok
    # duplicates are answered, but they do not snowball: traffic stays a small multiple
    clean = 2 * (len(items) + 1) + (2 * len(items) + 2) + 2
    assert len(net.log) <= 2 * clean


def test_out_of_sequence_item_is_dropped_and_the_expected_one_requested() -> None:
    receiver = MissionReceiver(*VEHICLE)
    items = waypoints(3)
    count = msg_from(GCS, mavlink.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    (req0,) = receiver.receive(count, 0.0)
    assert (req0.get_type(), req0.seq) == ("MISSION_REQUEST_INT", 0)
    assert receiver.receive(msg_from(GCS, items[0].to_msg(*VEHICLE)), 0.01)[0].seq == 1

    (again,) = receiver.receive(msg_from(GCS, items[2].to_msg(*VEHICLE)), 0.02)  # skips item 1
    assert (again.get_type(), again.seq) == ("MISSION_REQUEST_INT", 1)
    assert (again.target_system, again.target_component) == GCS
    assert receiver.receive(msg_from(GCS, items[0].to_msg(*VEHICLE)), 0.03) == []  # a repeat

    assert receiver.receive(msg_from(GCS, items[1].to_msg(*VEHICLE)), 0.04)[0].seq == 2
    (ack,) = receiver.receive(msg_from(GCS, items[2].to_msg(*VEHICLE)), 0.05)
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", ACCEPTED)
    assert receiver.missions[0] == items


def test_download_out_of_sequence_item_is_re_requested() -> None:
    sender = MissionSender(*VEHICLE)
    items = waypoints(3)
    sender.download(0.0)
    (req0,) = sender.receive(
        msg_from(VEHICLE, mavlink.MAVLink_mission_count_message(*GCS, 3, 0)), 0.0
    )
    assert req0.seq == 0
    (req,) = sender.receive(msg_from(VEHICLE, items[1].to_msg(*GCS)), 0.01)
    assert (req.get_type(), req.seq) == ("MISSION_REQUEST_INT", 0)
    assert sender.receive(msg_from(VEHICLE, items[0].to_msg(*GCS)), 0.02)[0].seq == 1
    assert sender.receive(msg_from(VEHICLE, items[0].to_msg(*GCS)), 0.03) == []  # a repeat
    sender.receive(msg_from(VEHICLE, items[1].to_msg(*GCS)), 0.04)
    (ack,) = sender.receive(msg_from(VEHICLE, items[2].to_msg(*GCS)), 0.05)
    assert ack.type == ACCEPTED
    assert sender.outcome is not None and sender.outcome.items == tuple(items)


@pytest.mark.parametrize("late", [0.1, 0.3, 1.0, 2.0])
def test_late_packets_overtaken_by_later_ones(late: float) -> None:
    """Every third packet each way arrives ``late`` seconds late, after newer ones."""

    def delay(name: str, index: int, msg: MavMessage) -> float:
        return late if index % 3 == 1 else 0.0

    net, sender, receiver = pair(via_bytes=True, delay=delay)
    items = waypoints(10)
    assert upload(net, sender, items).ok
    assert receiver.missions[0] == items
    assert download(net, sender).items == tuple(items)
    assert clear(net, sender).ok and receiver.missions[0] == []
    assert net.overtaken > 0 or late < 0.25  # below the item timeout nothing overtakes


# --------------------------------------------------------------------------
# A peer that stops answering: failure after exactly the spec's retries and times
# --------------------------------------------------------------------------

DEAD_PEER_CASES = [
    # operation, vehicle messages delivered, retransmitted type, its timeout, error
    (
        "upload",
        0,
        "MISSION_COUNT",
        1.5,
        "upload to 1/1: no MISSION_REQUEST for item 0 after 5 retries",
    ),
    (
        "upload",
        3,
        "MISSION_ITEM_INT",
        0.25,
        "upload to 1/1: no MISSION_REQUEST for item 3 after 5 retries",
    ),
    (
        "upload",
        5,
        "MISSION_ITEM_INT",
        0.25,
        "upload to 1/1: no MISSION_ACK after the last item after 5 retries",
    ),
    (
        "download",
        0,
        "MISSION_REQUEST_LIST",
        1.5,
        "download from 1/1: no MISSION_COUNT after 5 retries",
    ),
    (
        "download",
        3,
        "MISSION_REQUEST_INT",
        0.25,
        "download from 1/1: no MISSION_ITEM_INT for item 2 after 5 retries",
    ),
    ("clear", 0, "MISSION_CLEAR_ALL", 1.5, "clear on 1/1: no MISSION_ACK after 5 retries"),
]


@pytest.mark.parametrize(("operation", "delivered", "resent", "timeout", "error"), DEAD_PEER_CASES)
def test_silent_vehicle_fails_cleanly_after_five_retries(
    operation: str, delivered: int, resent: str, timeout: float, error: str
) -> None:
    net, sender, receiver = pair(drop=silent_from("vehicle", delivered))
    items = waypoints(5)
    receiver.missions[0] = list(items) if operation != "upload" else []
    if operation == "upload":
        net.send("gcs", sender.upload(items, 0.0))
    else:
        net.send("gcs", sender.download(0.0) if operation == "download" else sender.clear(0.0))
    net.run(until=lambda: not sender.busy)

    assert sender.outcome == MissionOutcome(operation, False, (), error, None)
    assert net.now == pytest.approx(6 * timeout)  # first send at 0 + 5 retries, then give up
    transmissions = net.sent("gcs", resent)[-6:]
    assert [s.time for s in transmissions] == pytest.approx([k * timeout for k in range(6)])
    assert len({getattr(s.msg, "seq", None) for s in transmissions}) == 1  # the same message
    assert sender.deadline is None and sender.poll(net.now + 100) == []
    if operation == "upload" and delivered == 5:  # only the final ACKs were lost
        assert receiver.missions[0] == items


def test_silent_uploader_vehicle_gives_up_and_keeps_the_old_mission() -> None:
    net, sender, receiver = pair(drop=silent_from("gcs", 2))  # COUNT and item 0 get through
    old = waypoints(2)
    receiver.missions[0] = list(old)
    net.send("gcs", sender.upload(waypoints(6), 0.0))
    net.run()

    requests = net.sent("vehicle", "MISSION_REQUEST_INT")
    assert [s.time for s in requests[1:]] == pytest.approx([0.25 * k for k in range(6)])
    assert [s.msg.seq for s in requests[1:]] == [1] * 6
    (cancel,) = net.sent("vehicle", "MISSION_ACK")
    assert cancel.msg.type == CANCELLED and cancel.time == pytest.approx(1.5)
    assert receiver.take_events() == [
        UploadFailed(0, "upload from 255/190: no MISSION_ITEM_INT for item 1 after 5 retries")
    ]
    assert receiver.missions[0] == old  # never a partial mission
    assert sender.outcome is not None and not sender.outcome.ok
    assert receiver.deadline is None


# --------------------------------------------------------------------------
# Errors, denial, addressing
# --------------------------------------------------------------------------


def test_second_uploader_is_denied_and_the_first_goes_on() -> None:
    net, first, receiver = pair(via_bytes=True)
    second = MissionSender(*VEHICLE, own_system=OTHER_GCS[0], own_component=OTHER_GCS[1])
    net.add("other", second, OTHER_GCS)
    ours, theirs = waypoints(5), waypoints(2)

    net.send("gcs", first.upload(ours, 0.0))
    net.step()  # COUNT reaches the vehicle
    net.step()  # its first request reaches us
    assert receiver.uploading() == GCS
    net.send("other", second.upload(theirs, 0.0))
    net.run()

    assert first.outcome is not None and first.outcome.ok
    assert second.outcome == MissionOutcome(
        "upload",
        False,
        (),
        "upload to 1/1: vehicle answered MISSION_ACK MAV_MISSION_DENIED",
        DENIED,
    )
    (denial,) = [s.msg for s in net.sent("vehicle", "MISSION_ACK") if s.msg.type == DENIED]
    assert (denial.target_system, denial.target_component) == OTHER_GCS
    assert receiver.missions[0] == ours
    assert receiver.take_events() == [MissionStored(0, tuple(ours), *GCS)]

    assert upload(net, second, theirs).ok  # once the vehicle is free, the other may upload
    assert receiver.take_events() == [MissionStored(0, tuple(theirs), *OTHER_GCS)]


def test_error_ack_fails_the_upload_naming_the_result() -> None:
    net, sender, receiver = pair()
    receiver.max_items = 4
    outcome = upload(net, sender, waypoints(5))
    assert outcome == MissionOutcome(
        "upload",
        False,
        (),
        "upload to 1/1: vehicle answered MISSION_ACK MAV_MISSION_NO_SPACE",
        NO_SPACE,
    )
    assert receiver.missions[0] == [] and receiver.take_events() == []
    assert mission_result_name(INVALID_SEQUENCE) == "MAV_MISSION_INVALID_SEQUENCE"


def test_fence_errors_name_the_mission_type() -> None:
    net, _, _ = pair()
    sender = MissionSender(*VEHICLE, MAV_MISSION_TYPE_FENCE)
    net.nodes["gcs"].machine = sender
    net.drop = silent_from("vehicle", 0)
    outcome = download(net, sender)
    assert (
        outcome.error
        == "download from 1/1 (MAV_MISSION_TYPE_FENCE): no MISSION_COUNT after 5 retries"
    )


def test_retry_policy_is_configurable() -> None:
    policy = RetryPolicy(reply_timeout=3.0, item_timeout=0.5, retries=2)
    net, sender, _ = pair(drop=silent_from("vehicle", 0), policy=policy)
    outcome = download(net, sender)
    assert outcome.error == "download from 1/1: no MISSION_COUNT after 2 retries"
    assert net.now == pytest.approx(9.0)


def test_sender_answers_legacy_and_duplicated_requests_with_item_int() -> None:
    sender = MissionSender(*VEHICLE)
    items = waypoints(2)
    sender.upload(items, 0.0)
    legacy = msg_from(VEHICLE, mavlink.MAVLink_mission_request_message(*GCS, 0, 0))
    (first,) = sender.receive(legacy, 0.0)
    assert first.get_type() == "MISSION_ITEM_INT" and MissionItem.from_msg(first) == items[0]
    assert sender.deadline == pytest.approx(0.25)
    request = msg_from(VEHICLE, mavlink.MAVLink_mission_request_int_message(*GCS, 0, 0))
    (again,) = sender.receive(request, 0.1)
    assert MissionItem.from_msg(again) == items[0]
    assert sender.deadline == pytest.approx(0.25)  # a repeat is answered but is no progress


def test_sender_ignores_other_systems_types_and_stale_acks() -> None:
    sender = MissionSender(*VEHICLE, own_system=GCS[0], own_component=GCS[1])
    sender.upload(waypoints(2), 0.0)
    req = mavlink.MAVLink_mission_request_int_message
    assert sender.receive(msg_from((2, 1), req(*GCS, 0, 0)), 0.0) == []  # another vehicle
    assert sender.receive(msg_from((1, 2), req(*GCS, 0, 0)), 0.0) == []  # another component
    assert sender.receive(msg_from(VEHICLE, req(*GCS, 0, MAV_MISSION_TYPE_FENCE)), 0.0) == []
    assert sender.receive(msg_from(VEHICLE, req(*OTHER_GCS, 0, 0)), 0.0) == []  # not for us
    stale = msg_from(VEHICLE, mavlink.MAVLink_mission_ack_message(*GCS, ACCEPTED, 0))
    assert sender.receive(stale, 0.0) == [] and sender.busy  # ACCEPTED before the last item
    with pytest.raises(MissionError, match="still running"):
        sender.download(0.0)


def test_upload_rejects_misnumbered_or_mistyped_items() -> None:
    sender = MissionSender(*VEHICLE)
    with pytest.raises(MissionError, match="seq"):
        sender.upload(waypoints(3)[1:], 0.0)
    with pytest.raises(MissionError, match="mission_type"):
        sender.upload(fence(2), 0.0)
    assert not sender.busy


def test_cancel_tells_the_vehicle_which_keeps_its_mission() -> None:
    net, sender, receiver = pair()
    old = waypoints(2)
    receiver.missions[0] = list(old)
    net.send("gcs", sender.upload(waypoints(5), 0.0))
    net.step()
    net.step()
    net.send("gcs", sender.cancel(0.0))
    net.run()
    assert sender.outcome == MissionOutcome(
        "upload", False, (), "upload to 1/1: cancelled", CANCELLED
    )
    assert receiver.missions[0] == old
    (event,) = receiver.take_events()
    assert isinstance(event, UploadFailed) and "MAV_MISSION_OPERATION_CANCELLED" in event.reason


def test_receiver_answers_requests_addressed_to_the_requester() -> None:
    receiver = MissionReceiver(*VEHICLE)
    receiver.missions[0] = waypoints(2)
    peer = (42, 7)
    (count,) = receiver.receive(
        msg_from(peer, mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0)), 0
    )
    assert (count.get_type(), count.count, count.target_system, count.target_component) == (
        "MISSION_COUNT",
        2,
        *peer,
    )
    (item,) = receiver.receive(
        msg_from(peer, mavlink.MAVLink_mission_request_message(*VEHICLE, 1, 0)), 0
    )
    assert item.get_type() == "MISSION_ITEM_INT" and (item.target_system, item.seq) == (42, 1)
    (bad,) = receiver.receive(
        msg_from(peer, mavlink.MAVLink_mission_request_int_message(*VEHICLE, 9, 0)), 0
    )
    assert bad.type == INVALID_SEQUENCE
    (unsupported,) = receiver.receive(
        msg_from(peer, mavlink.MAVLink_mission_request_list_message(*VEHICLE, 7)), 0
    )
    assert unsupported.type == UNSUPPORTED
    # not for this vehicle
    assert (
        receiver.receive(msg_from(peer, mavlink.MAVLink_mission_request_list_message(2, 1, 0)), 0)
        == []
    )


# --------------------------------------------------------------------------
# Properties: random missions over random lossy links
# --------------------------------------------------------------------------


@st.composite
def mission_items(
    draw: st.DrawFn, mission_type: int = MAV_MISSION_TYPE_MISSION
) -> list[MissionItem]:
    n = draw(st.integers(0, 12))
    f32 = st.floats(allow_nan=True, width=32)
    return [
        MissionItem(
            seq=i,
            frame=draw(st.integers(0, 255)),
            command=draw(st.integers(0, 0xFFFF)),
            current=draw(st.integers(0, 1)),
            autocontinue=draw(st.integers(0, 1)),
            param1=draw(f32),
            param2=draw(f32),
            param3=draw(f32),
            param4=draw(f32),
            x=draw(st.integers(-(2**31), 2**31 - 1)),
            y=draw(st.integers(-(2**31), 2**31 - 1)),
            z=draw(f32),
            mission_type=mission_type,
        )
        for i in range(n)
    ]


def random_loss(rate: float, seed: int) -> Rule:
    rng = random.Random(seed)
    return lambda name, index, msg: rng.random() < rate


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    old=mission_items(),
    new=mission_items(),
    rate=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**32),
    via_bytes=st.booleans(),
)
def test_lossy_link_never_stores_a_partial_mission(
    old: list[MissionItem], new: list[MissionItem], rate: float, seed: int, via_bytes: bool
) -> None:
    """Loss below 30 %: success with identical items, or a clean failure."""
    check_upload_then_download(old, new, rate, seed, via_bytes)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    old=mission_items(), new=mission_items(), rate=st.floats(0.3, 0.7), seed=st.integers(0, 2**32)
)
def test_heavy_loss_still_never_stores_a_partial_mission(
    old: list[MissionItem], new: list[MissionItem], rate: float, seed: int
) -> None:
    """Far beyond what retries can fix, failures are still clean."""
    check_upload_then_download(old, new, rate, seed, via_bytes=False)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    old=mission_items(),
    new=mission_items(),
    rate=st.floats(0.0, 0.3),
    seed=st.integers(0, 2**32),
    late=st.sampled_from([0.3, 1.0, 3.0]),
)
def test_late_and_lost_packets_never_store_a_partial_mission(
    old: list[MissionItem], new: list[MissionItem], rate: float, seed: int, late: float
) -> None:
    """Loss below 30 % and stale packets arriving up to ``late`` s late: still clean."""
    check_upload_then_download(old, new, rate, seed, via_bytes=False, late=late)


def random_delay(late: float, seed: int) -> Callable[[str, int, MavMessage], float]:
    """About a third of the packets arrive up to ``late`` seconds late."""
    rng = random.Random(seed)
    return lambda name, index, msg: rng.uniform(0.0, late) if rng.random() < 0.3 else 0.0


def check_upload_then_download(
    old: list[MissionItem],
    new: list[MissionItem],
    rate: float,
    seed: int,
    via_bytes: bool,
    late: float = 0.0,
) -> None:
    drop, delay = random_loss(rate, seed), random_delay(late, seed + 1) if late else None
    net, sender, receiver = pair(drop=drop, delay=delay, via_bytes=via_bytes)
    receiver.missions[0] = list(old)

    outcome = upload(net, sender, new)
    stored = receiver.missions[0]
    assert receiver.uploading() is None and receiver.deadline is None  # both ends settled
    events = receiver.take_events()
    if outcome.ok:
        assert stored == new
        assert outcome.items == tuple(new) and outcome.ack_type == ACCEPTED
    else:
        assert outcome.error is not None and outcome.error.startswith("upload to 1/1: ")
        assert outcome.items == ()
        assert stored in (old, new)  # the old mission or the complete new one, nothing between
    assert all(
        e == MissionStored(0, tuple(new), *GCS) or isinstance(e, (UploadFailed, MissionCleared))
        for e in events
    )
    # bounded traffic: at most (1 + 5 retries) sends per expected message and end, plus answers
    assert len(net.log) <= 12 * (2 * len(new) + 4)

    down = download(net, sender)
    if down.ok:
        assert list(down.items) == stored
    else:
        assert down.error is not None and down.error.startswith("download from 1/1: ")
        assert down.items == ()


def sparse_loss(rate: float, seed: int, gap: int) -> Rule:
    """Random loss, but never two losses within ``gap`` consecutive messages."""
    rng = random.Random(seed)
    since_last = gap

    def rule(name: str, index: int, msg: MavMessage) -> bool:
        nonlocal since_last
        since_last += 1
        if since_last > gap and rng.random() < rate:
            since_last = 0
            return True
        return False

    return rule


@settings(max_examples=100, deadline=None)
@given(items=mission_items(), rate=st.floats(0.0, 0.3), seed=st.integers(0, 2**32))
def test_sparse_loss_always_succeeds(items: list[MissionItem], rate: float, seed: int) -> None:
    """With losses at least three messages apart, retries always suffice."""
    net, sender, receiver = pair(drop=sparse_loss(rate, seed, gap=3), via_bytes=True)
    outcome = upload(net, sender, items)
    assert outcome.ok, outcome.error
    assert receiver.missions[0] == items
    down = download(net, sender)
    assert down.ok, down.error
    assert down.items == tuple(items)
    assert clear(net, sender).ok and receiver.missions[0] == []


# --------------------------------------------------------------------------
# The codec in the loop
# --------------------------------------------------------------------------


def test_every_protocol_message_round_trips_through_the_codec() -> None:
    """Upload and download over bytes; each decoded message equals what was sent."""
    net, sender, _ = pair(via_bytes=True)
    items = waypoints(4)
    assert upload(net, sender, items).ok
    assert download(net, sender).ok
    assert clear(net, sender).ok
    kinds = {sent.get_type() for sent, _ in net.delivered}
    assert kinds == {
        "MISSION_COUNT",
        "MISSION_REQUEST_INT",
        "MISSION_ITEM_INT",
        "MISSION_ACK",
        "MISSION_REQUEST_LIST",
        "MISSION_CLEAR_ALL",
    }
    for sent, received in net.delivered:
        assert received is not sent
        assert received.get_type() == sent.get_type()
        assert same_fields(received, sent)
        assert (received.get_srcSystem(), received.get_srcComponent()) in (GCS, VEHICLE)
    gcs_codec = net.nodes["gcs"].codec
    assert gcs_codec.sequence == len(net.sent("gcs")) % 256
    assert gcs_codec.bad_data == 0 and net.nodes["vehicle"].codec.bad_data == 0


def test_codec_stamps_ids_and_wraps_the_sequence() -> None:
    codec, peer = MavlinkCodec(*GCS), MavlinkCodec(*VEHICLE)
    msg = mavlink.MAVLink_mission_request_list_message(*VEHICLE, 0)
    seqs = []
    for _ in range(258):
        (decoded,) = peer.decode(codec.encode(msg))
        seqs.append(decoded.get_seq())
        assert (decoded.get_srcSystem(), decoded.get_srcComponent()) == GCS
    assert seqs[:3] == [0, 1, 2] and seqs[255:] == [255, 0, 1]
    assert codec.encode(msg)[0] == 0xFD  # MAVLink 2


def test_codec_skips_and_counts_garbage() -> None:
    sender, codec = MavlinkCodec(*GCS), MavlinkCodec(*VEHICLE)
    good = sender.encode(mavlink.MAVLink_mission_count_message(*VEHICLE, 3, 0))
    corrupt = bytearray(sender.encode(mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0)))
    corrupt[-3] ^= 0xFF  # breaks the CRC
    stream = b"\x00\x01garbage" + good + bytes(corrupt) + good
    messages = codec.decode(stream)
    assert [m.count for m in messages] == [3, 3]
    assert codec.bad_data >= 2
    assert all(m.get_type() != "BAD_DATA" for m in messages)


def test_codec_completes_a_packet_split_across_calls() -> None:
    data = MavlinkCodec(*GCS).encode(waypoints(1)[0].to_msg(*VEHICLE))
    codec = MavlinkCodec(*VEHICLE)
    assert codec.decode(data[:7]) == []
    (msg,) = codec.decode(data[7:])
    assert MissionItem.from_msg(msg) == waypoints(1)[0]


@given(st.binary(max_size=600))
def test_codec_never_raises_on_garbage(data: bytes) -> None:
    codec = MavlinkCodec(*VEHICLE)
    for msg in codec.decode(data):
        assert msg.get_type() != "BAD_DATA"
    good = MavlinkCodec(*GCS).encode(mavlink.MAVLink_mission_ack_message(*VEHICLE, 0, 0))
    codec.decode(good)  # still usable afterwards


# --------------------------------------------------------------------------
# Edge cases at each end (issue 16: mutants that survived the suite)
# --------------------------------------------------------------------------


def test_sender_ignores_a_request_beyond_the_count_and_the_upload_goes_on() -> None:
    """A vehicle asking for an item we never announced (a stale request from an older,
    longer upload) must not raise out of ``receive``: the gateway catches only
    ``MissionError``, so an IndexError would take it down."""
    sender = MissionSender(*VEHICLE, own_system=GCS[0], own_component=GCS[1])
    items = waypoints(3)
    sender.upload(items, 0.0)
    req = mavlink.MAVLink_mission_request_int_message
    for seq in (3, 4, 0xFFFF):
        assert sender.receive(msg_from(VEHICLE, req(*GCS, seq, 0)), 0.0) == []
    assert sender.busy and sender.outcome is None
    assert sender.deadline == pytest.approx(sender.policy.reply_timeout)  # no progress counted
    for seq in range(3):
        (item,) = sender.receive(msg_from(VEHICLE, req(*GCS, seq, 0)), 0.01 * seq)
        assert MissionItem.from_msg(item) == items[seq]
    ack = msg_from(VEHICLE, mavlink.MAVLink_mission_ack_message(*GCS, ACCEPTED, 0))
    assert sender.receive(ack, 0.1) == []
    assert sender.outcome is not None and sender.outcome.ok


def test_sender_answers_out_of_order_requests_and_succeeds_only_after_the_last() -> None:
    sender = MissionSender(*VEHICLE, own_system=GCS[0], own_component=GCS[1])
    items = waypoints(3)
    sender.upload(items, 0.0)
    req = mavlink.MAVLink_mission_request_int_message
    ack = msg_from(VEHICLE, mavlink.MAVLink_mission_ack_message(*GCS, ACCEPTED, 0))
    for seq in (1, 0, 1):  # out of order, then a duplicate
        (item,) = sender.receive(msg_from(VEHICLE, req(*GCS, seq, 0)), 0.0)
        assert MissionItem.from_msg(item) == items[seq]
    assert sender.receive(ack, 0.0) == [] and sender.busy  # item 2 never went out
    sender.receive(msg_from(VEHICLE, req(*GCS, 2, 0)), 0.0)
    sender.receive(ack, 0.0)
    assert sender.outcome is not None and sender.outcome.ok


def test_receiver_refuses_a_request_beyond_its_count() -> None:
    receiver = MissionReceiver(*VEHICLE)
    receiver.missions[0] = waypoints(3)
    req = mavlink.MAVLink_mission_request_int_message
    (last,) = receiver.receive(msg_from(GCS, req(*VEHICLE, 2, 0)), 0.0)
    assert (last.get_type(), last.seq) == ("MISSION_ITEM_INT", 2)
    for seq in (3, 100):
        (bad,) = receiver.receive(msg_from(GCS, req(*VEHICLE, seq, 0)), 0.0)
        assert (bad.get_type(), bad.type) == ("MISSION_ACK", INVALID_SEQUENCE)
    assert receiver.missions[0] == waypoints(3)


def test_receiver_ignores_duplicates_and_rerequests_out_of_order_items() -> None:
    receiver = MissionReceiver(*VEHICLE)
    items = waypoints(4)
    receiver.receive(msg_from(GCS, mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0)), 0.0)
    assert receiver.receive(msg_from(GCS, items[0].to_msg(*VEHICLE)), 0.0)[0].seq == 1
    assert receiver.receive(msg_from(GCS, items[0].to_msg(*VEHICLE)), 0.0) == []  # duplicate
    (again,) = receiver.receive(msg_from(GCS, items[3].to_msg(*VEHICLE)), 0.0)  # ahead
    assert again.seq == 1
    for i in (1, 2):
        assert receiver.receive(msg_from(GCS, items[i].to_msg(*VEHICLE)), 0.0)[0].seq == i + 1
    (ack,) = receiver.receive(msg_from(GCS, items[3].to_msg(*VEHICLE)), 0.0)
    assert ack.type == ACCEPTED and receiver.missions[0] == items


def test_clear_from_another_peer_mid_upload_is_denied_and_the_upload_completes() -> None:
    receiver = MissionReceiver(*VEHICLE)
    old, new = waypoints(2), waypoints(3)
    receiver.missions[0] = list(old)
    receiver.receive(msg_from(GCS, mavlink.MAVLink_mission_count_message(*VEHICLE, 3, 0)), 0.0)
    receiver.receive(msg_from(GCS, new[0].to_msg(*VEHICLE)), 0.0)
    for mission_type in (MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_ALL):
        clear_all = mavlink.MAVLink_mission_clear_all_message(*VEHICLE, mission_type)
        (denied,) = receiver.receive(msg_from(OTHER_GCS, clear_all), 0.01)
        assert (denied.get_type(), denied.type) == ("MISSION_ACK", DENIED)
        assert (denied.target_system, denied.target_component) == OTHER_GCS
    assert receiver.uploading() == GCS
    assert receiver.missions[0] == old  # not cleared under the upload
    assert [type(e) for e in receiver.take_events()] == []
    receiver.receive(msg_from(GCS, new[1].to_msg(*VEHICLE)), 0.02)
    (ack,) = receiver.receive(msg_from(GCS, new[2].to_msg(*VEHICLE)), 0.03)
    assert ack.type == ACCEPTED and receiver.missions[0] == new
    assert receiver.take_events() == [MissionStored(0, tuple(new), *GCS)]


def test_a_restart_from_the_same_peer_starts_the_upload_over() -> None:
    receiver = MissionReceiver(*VEHICLE)
    first, second = waypoints(4), waypoints(2)
    receiver.receive(msg_from(GCS, mavlink.MAVLink_mission_count_message(*VEHICLE, 4, 0)), 0.0)
    receiver.receive(msg_from(GCS, first[0].to_msg(*VEHICLE)), 0.0)
    receiver.receive(msg_from(GCS, first[1].to_msg(*VEHICLE)), 0.0)
    (req0,) = receiver.receive(
        msg_from(GCS, mavlink.MAVLink_mission_count_message(*VEHICLE, 2, 0)), 0.1)
    assert (req0.get_type(), req0.seq) == ("MISSION_REQUEST_INT", 0)  # from the start again
    assert receiver.receive(msg_from(GCS, second[0].to_msg(*VEHICLE)), 0.1)[0].seq == 1
    (ack,) = receiver.receive(msg_from(GCS, second[1].to_msg(*VEHICLE)), 0.1)
    assert ack.type == ACCEPTED
    assert receiver.missions[0] == second  # two items, none of the first upload's


def test_item_coordinates_are_refused_below_the_int32_range_too() -> None:
    MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, -(2**31), 2**31 - 1, 0)  # both ends of int32 fit
    for x, y in ((-(2**31) - 1, 0), (0, -(2**31) - 1), (0, 2**31)):
        with pytest.raises(ValueError, match="x" if x else "y"):
            MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, x, y, 0)


def test_a_vehicle_silent_after_the_next_to_last_request_names_the_item_awaited() -> None:
    net, sender, _ = pair(drop=silent_from("vehicle", 2))  # it asks for items 0 and 1, then falls silent
    outcome = upload(net, sender, waypoints(3))
    assert outcome.error == "upload to 1/1: no MISSION_REQUEST for item 2 after 5 retries"


def test_the_protocol_events_are_immutable() -> None:
    events: list[Any] = [MissionStored(0, tuple(waypoints(1)), *GCS), MissionCleared(0), UploadFailed(0, "why")]
    for event in events:
        field = dataclasses.fields(event)[0].name
        with pytest.raises(AttributeError):
            setattr(event, field, None)


def test_a_vehicle_that_asks_for_the_last_item_first_completes_the_upload() -> None:
    """A request for item 1 before item 0 is progress like any other: the ACK after both
    went out completes the upload (a sender that took it for a repeat would wait forever)."""
    sender = MissionSender(*VEHICLE, own_system=GCS[0], own_component=GCS[1])
    items = waypoints(2)
    sender.upload(items, 0.0)
    req = mavlink.MAVLink_mission_request_int_message
    for seq in (1, 0):
        (item,) = sender.receive(msg_from(VEHICLE, req(*GCS, seq, 0)), 0.0)
        assert MissionItem.from_msg(item) == items[seq]
    sender.receive(msg_from(VEHICLE, mavlink.MAVLink_mission_ack_message(*GCS, ACCEPTED, 0)), 0.0)
    assert sender.outcome is not None and sender.outcome.ok
