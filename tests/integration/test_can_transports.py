"""One CAN suite over every available python-can backend (as python-can's own back-to-back tests)."""

from __future__ import annotations

import asyncio
import math

import pytest

from links import netns
from links.can_port import RECEIVE_BUFFER_BYTES, CanConfig, CanPort
from protocols import can_frames
from protocols.can_frames import Depth, DvlStatus, DvlVelocity, ImuAttitude, ImuRate

FRAMES = [
    ImuRate(0.0123, -0.002, 0.001, 7),
    ImuAttitude(-math.pi + 0.001, 0.01, -0.02, 8),
    DvlVelocity(2.571, -0.013, 0.004, True, True, 9),
    DvlStatus(0.02, 31.5, 9),
    DvlVelocity(0.0, 0.0, 0.0, False, False, 10),
    DvlStatus(0.315, None, 10),
    Depth(29.987, 65535),
]

TRANSPORTS = {
    "virtual": CanConfig("virtual", "auvgw-test", {"receive_own_messages": False}),
    "udp_multicast": CanConfig("udp_multicast", "239.74.163.9"),
    "socketcan": CanConfig("socketcan", "vcan0"),
}


def _available(name: str) -> bool:
    if name == "socketcan":
        return "vcan0" in netns.interfaces()
    if name == "udp_multicast":
        return netns.is_isolated()
    return True


@pytest.mark.asyncio
@pytest.mark.integration
@pytest.mark.parametrize("transport", list(TRANSPORTS))
async def test_frames_cross_the_bus_intact(transport: str) -> None:
    if transport == "socketcan" and not _available(transport):
        pytest.skip("no vcan0 here (this kernel has no SocketCAN); runs on a Linux host with vcan0")
    if not _available(transport):
        pytest.fail("udp_multicast needs the loopback-only namespace: run via `auvgw netns --`")
    config = TRANSPORTS[transport]
    async with CanPort(config) as rx, CanPort(config) as tx:
        for frame in FRAMES:
            tx.send(*can_frames.encode(frame))
        got = []
        async with asyncio.timeout(5):
            while len(got) < len(FRAMES):
                msg = await rx.receive()
                got.append(can_frames.decode(msg.arbitration_id, bytes(msg.data)))
                assert msg.timestamp > 0
        if transport == "udp_multicast":
            # a starved receiver's backlog waits in the kernel instead of being dropped there
            assert rx.receive_buffer is not None and rx.receive_buffer >= RECEIVE_BUFFER_BYTES
            assert rx.socket_drops == 0
    for sent, received in zip(FRAMES, got, strict=True):
        assert type(received) is type(sent)
        assert received == can_frames.decode(*can_frames.encode(sent))


@pytest.mark.asyncio
async def test_multicast_refused_outside_an_isolated_namespace(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(netns, "interfaces", lambda: {"lo", "eth0"})
    with pytest.raises(netns.NamespaceError, match="multicast could leave the machine"):
        async with CanPort(CanConfig("udp_multicast", "239.74.163.9")):
            pass
