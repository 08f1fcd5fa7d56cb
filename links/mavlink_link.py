"""MAVLink over UDP for asyncio, pymavlink only as the codec.

URLs follow the usual convention:

* ``udpin:HOST:PORT``  bind and serve whoever talks to us (what a vehicle or a
  SITL does); replies go to every peer whose last accepted packet is less than
  ``PEER_TTL_S`` old (garbage, or unsigned packets to a signed link, earn none).
  Port 0 binds an ephemeral port (``local_port`` tells which).
* ``udpout:HOST:PORT`` send to that address from an ephemeral port (what a
  ground station or companion computer does to reach a vehicle).

Received messages are fanned out to listeners by message type; a listener
whose queue is full loses messages, which are counted.

With a signing codec (``MavlinkCodec(..., signing=...)``) the link is where
the wall clock enters: it hands the codec ``time.time()`` before each packet,
so signature timestamps follow real time (the codec keeps them increasing
if the clock steps back). Rejected packets never reach a listener; their
counts are :meth:`MavlinkLink.signing_stats`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType

from protocols.mavlink_codec import MavlinkCodec, MavMessage
from protocols.settings import Reader

log = logging.getLogger(__name__)

PEER_TTL_S = 10.0


class LinkError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class UdpUrl:
    mode: str  # "udpin" | "udpout"
    host: str
    port: int

    @classmethod
    def parse(cls, url: str) -> UdpUrl:
        try:
            mode, host, port = url.split(":")
            parsed = cls(mode, host, int(port))
        except ValueError:
            raise LinkError(f"MAVLink URL {url!r} must look like udpin:HOST:PORT or udpout:HOST:PORT") from None
        if parsed.mode not in {"udpin", "udpout"} or not 0 <= parsed.port <= 65535:
            raise LinkError(f"MAVLink URL {url!r}: mode must be udpin or udpout and port 0..65535")
        return parsed

    @classmethod
    def read(cls, table: Reader, key: str, default: str | None = None) -> str:
        """A MAVLink URL field of a settings file, checked now rather than when the link opens."""
        url = table.text(key) if default is None else table.text(key, default)
        try:
            cls.parse(url)
        except LinkError as exc:
            raise table.fail(key, str(exc)) from None
        return url

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


class Listener:
    def __init__(self, types: frozenset[str] | None, maxsize: int) -> None:
        self.types = types
        self.queue: asyncio.Queue[MavMessage] = asyncio.Queue(maxsize)
        self.dropped = 0

    def offer(self, msg: MavMessage) -> None:
        if self.types is None or msg.get_type() in self.types:
            try:
                self.queue.put_nowait(msg)
            except asyncio.QueueFull:
                self.dropped += 1

    async def get(self) -> MavMessage:
        return await self.queue.get()


class MavlinkLink(asyncio.DatagramProtocol):
    """Async context manager: one UDP socket speaking MAVLink 2."""

    def __init__(self, url: str, codec: MavlinkCodec) -> None:
        self.url = UdpUrl.parse(url)
        self.codec = codec
        self._transport: asyncio.DatagramTransport | None = None
        self._peers: dict[tuple[str, int], float] = {}
        self._listeners: list[Listener] = []
        # called with ("rx" | "tx", message) for every message accepted or sent: the flight recorder
        self.taps: list[Callable[[str, MavMessage], None]] = []
        self.rx = 0
        self.tx = 0

    async def __aenter__(self) -> MavlinkLink:
        loop = asyncio.get_running_loop()
        if self.url.mode == "udpin":
            transport, _ = await loop.create_datagram_endpoint(
                lambda: self, local_addr=(self.url.host, self.url.port))
        else:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: self, remote_addr=(self.url.host, self.url.port))
        self._transport = transport
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._transport is not None:
            self._transport.close()

    @property
    def local_port(self) -> int:
        assert self._transport is not None
        return int(self._transport.get_extra_info("sockname")[1])

    @property
    def bad_data(self) -> int:
        return self.codec.bad_data

    @property
    def signed(self) -> bool:
        return self.codec.signing is not None

    def signing_stats(self) -> dict[str, int]:
        """What the signature check accepted and rejected, by reason (empty when unsigned)."""
        return self.codec.signing_stats()

    def listen(self, *types: str, maxsize: int = 1024) -> Listener:
        listener = Listener(frozenset(types) if types else None, maxsize)
        self._listeners.append(listener)
        return listener

    def unlisten(self, listener: Listener) -> None:
        self._listeners.remove(listener)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        messages = self.codec.decode(data)
        if self.url.mode == "udpin" and messages:
            # Only a sender with an accepted packet gets our traffic: with signing, nobody without
            # the key learns where the vehicle is, nor can make it stream to a third address.
            self._peers[addr] = time.monotonic()
        for msg in messages:
            self.rx += 1
            for tap in self.taps:
                tap("rx", msg)
            for listener in self._listeners:
                listener.offer(msg)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the peer is not up yet: expected, not fatal.
        log.debug("MAVLink %s: %s", self.url, exc)

    def send(self, msg: MavMessage) -> None:
        if self._transport is None or self._transport.is_closing():
            return
        if self.codec.signing is not None:
            self.codec.set_time(time.time())
        data = self.codec.encode(msg)
        if self.url.mode == "udpout":
            self._transport.sendto(data)
        else:
            now = time.monotonic()
            for addr, seen in list(self._peers.items()):
                if now - seen > PEER_TTL_S:
                    del self._peers[addr]
                else:
                    self._transport.sendto(data, addr)
        self.tx += 1
        for tap in self.taps:
            tap("tx", msg)
