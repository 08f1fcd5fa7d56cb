"""The CAN port: a python-can bus chosen by configuration, bridged into asyncio.

What sits behind it is configuration only: ``socketcan`` on ``vcan0`` or a
real ``can0``, python-can's ``virtual`` bus in-process, ``udp_multicast``
across processes inside an isolated namespace, or a vendor interface.
Frames cross from python-can's notifier thread into the loop in exactly one
place (``ThreadBridge``).
"""

from __future__ import annotations

import asyncio
import logging
import os
import socket
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import can

from links.bridge import ThreadBridge
from links.netns import require_isolated
from protocols.settings import Reader

log = logging.getLogger(__name__)

SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux; Python names it only on some builds


@dataclass(frozen=True)
class CanConfig:
    interface: str = "udp_multicast"
    channel: str = "239.74.163.2"
    options: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def read(cls, table: Reader) -> CanConfig:
        """``[can]``: python-can's own ``interface`` and ``channel``, and its extra ``options``."""
        config = cls(table.text("interface", cls.interface), table.text("channel", cls.channel),
                     table.raw_table("options"))
        table.check_unknown()
        return config


# A starved receiver must not lose frames in the kernel: at x40 the sensors send ~2400 frames
# per wall second, which the default socket buffer (~200 KiB, ~270 datagrams) holds for 0.1 s.
RECEIVE_BUFFER_BYTES = 8 * 1024 * 1024


def _enlarge_receive_buffer(fd: int, size: int) -> int:
    """Ask the kernel for a ``size`` receive buffer on the bus's socket; return what it granted."""
    sock = socket.socket(fileno=os.dup(fd))
    try:
        try:  # root (or CAP_NET_ADMIN, as inside our own namespace) may pass net.core.rmem_max
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    finally:
        sock.close()


def socket_drops(fd: int) -> int | None:
    """Datagrams the kernel dropped on this UDP socket for want of buffer (``/proc/net/udp``)."""
    try:
        inode = os.fstat(fd).st_ino
        for table in ("/proc/self/net/udp", "/proc/self/net/udp6"):
            with open(table) as f:
                next(f)
                for line in f:
                    fields = line.split()
                    if int(fields[9]) == inode:
                        return int(fields[12])
    except (OSError, ValueError, IndexError, StopIteration):
        return None
    return None


class CanPort:
    """Async context manager around one python-can bus."""

    def __init__(self, config: CanConfig, queue_size: int = 8192) -> None:
        self.config = config
        self._queue_size = queue_size
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._bridge: ThreadBridge[can.Message] | None = None
        self.sent = 0
        self.send_errors = 0
        self._fd: int | None = None
        self.receive_buffer: int | None = None  # bytes the kernel granted the bus's socket

    async def __aenter__(self) -> CanPort:
        require_isolated(self.config.interface)
        loop = asyncio.get_running_loop()
        self._bridge = ThreadBridge(loop, self._queue_size)
        self._bus = can.Bus(interface=self.config.interface, channel=self.config.channel,
                            **self.config.options)
        self._fd = self._socket_fd()
        if self._fd is not None:
            self.receive_buffer = _enlarge_receive_buffer(self._fd, RECEIVE_BUFFER_BYTES)
            log.info("CAN %s/%s: receive buffer %d bytes", self.config.interface, self.config.channel,
                     self.receive_buffer)
        bridge = self._bridge

        class _Listener(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                bridge.push_threadsafe(msg)

            def on_error(self, exc: Exception) -> None:
                log.error("CAN receive error: %s", exc)

        self._notifier = can.Notifier(self._bus, [_Listener()], timeout=0.1)
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._bridge is not None:
            self._bridge.closed = True
        if self._notifier is not None:
            await asyncio.to_thread(self._notifier.stop)
        if self._bus is not None:
            self._bus.shutdown()

    def _socket_fd(self) -> int | None:
        assert self._bus is not None
        try:
            fd = self._bus.fileno()
        except (NotImplementedError, AttributeError):  # in-process buses have no socket
            return None
        return fd if isinstance(fd, int) and fd >= 0 else None

    @property
    def overflow(self) -> int:
        """Frames dropped because the loop fell behind the bus (``ThreadBridge``'s queue)."""
        return self._bridge.overflow if self._bridge else 0

    @property
    def socket_drops(self) -> int | None:
        """Frames the kernel dropped before python-can read them (UDP transports only)."""
        return None if self._fd is None else socket_drops(self._fd)

    async def receive(self) -> can.Message:
        assert self._bridge is not None, "CanPort used outside its context"
        return await self._bridge.get()

    def send(self, arbitration_id: int, data: bytes) -> None:
        assert self._bus is not None, "CanPort used outside its context"
        try:
            self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False),
                           timeout=0.01)
            self.sent += 1
        except can.CanError as exc:
            self.send_errors += 1
            log.warning("CAN send of 0x%03x failed: %s", arbitration_id, exc)
