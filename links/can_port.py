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
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import can

from links.bridge import ThreadBridge
from links.netns import require_isolated
from protocols.settings import Reader

log = logging.getLogger(__name__)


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

    async def __aenter__(self) -> CanPort:
        require_isolated(self.config.interface)
        loop = asyncio.get_running_loop()
        self._bridge = ThreadBridge(loop, self._queue_size)
        self._bus = can.Bus(interface=self.config.interface, channel=self.config.channel,
                            **self.config.options)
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

    @property
    def overflow(self) -> int:
        return self._bridge.overflow if self._bridge else 0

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
