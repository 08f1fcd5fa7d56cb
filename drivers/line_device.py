"""A device that talks in lines over TCP, kept connected: the part every driver here shares.

One task (kept, cancelled and awaited by the context manager) connects,
greets the device if it needs that, reads lines and hands each one (or the
reason it was dropped while framing) to the driver's ``_handle``. When the
link drops (closed, reset, or silent for ``silence_s``) it reconnects with
exponential backoff: ``backoff_initial_s`` doubling up to ``backoff_max_s``,
back to the start once a connection delivered a line. A partial line in
flight when the link dropped is lost and counted (``partial_lines``,
``bytes_lost``); every complete line is used. Nothing here knows whether the
far end is a device or an emulator: both are a TCP server.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Generic, TypeVar

from protocols.dvl_a50 import Dropped, LineFramer

log = logging.getLogger(__name__)


@dataclass
class LinkCounts:
    """What a line device's link did; each driver's counts add what its lines mean."""

    connects: int = 0
    connect_failures: int = 0
    disconnects: int = 0
    silences: int = 0
    lines: int = 0
    partial_lines: int = 0  # lines cut by a dropped link
    bytes_lost: int = 0
    dropped: Counter[str] = field(default_factory=Counter)

    def as_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in vars(self).items() if k != "dropped"}
        out["dropped"] = dict(sorted(self.dropped.items()))
        return out


@dataclass(frozen=True)
class LinkSettings:
    host: str
    port: int
    backoff_initial_s: float
    backoff_max_s: float
    silence_s: float


C = TypeVar("C", bound=LinkCounts)


class LineDevice(Generic[C]):
    """Async context manager: entering starts the connection task, leaving cancels and awaits it."""

    def __init__(self, name: str, link: LinkSettings, counts: C) -> None:
        self.name, self.link, self.counts = name, link, counts
        self._framer = LineFramer()
        self._task: asyncio.Task[None] | None = None
        self._changed = asyncio.Condition()

    async def __aenter__(self) -> LineDevice[C]:
        self._task = asyncio.create_task(self._run(), name=self.name)
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    async def wait_until(self, predicate: Callable[[C], bool]) -> None:
        """Wait until the counts satisfy ``predicate`` (for a supervisor or a test; wrap in a timeout)."""
        async with self._changed:
            await self._changed.wait_for(lambda: predicate(self.counts))

    async def _notify(self) -> None:
        async with self._changed:
            self._changed.notify_all()

    # -- for the driver ---------------------------------------------------------------------
    async def _greet(self, writer: asyncio.StreamWriter) -> None:
        """What to send once connected (nothing, by default: a passive listener)."""

    def _handle(self, item: bytes | Dropped) -> None:
        raise NotImplementedError

    # -- the link ---------------------------------------------------------------------------
    async def _run(self) -> None:
        s = self.link
        delay = s.backoff_initial_s
        while True:
            try:
                reader, writer = await asyncio.open_connection(s.host, s.port)
            except OSError as exc:
                self.counts.connect_failures += 1
                log.warning("%s %s:%d: cannot connect (%s); retry in %.2f s", self.name, s.host, s.port, exc, delay)
                await self._notify()
                await asyncio.sleep(delay)
                delay = min(2.0 * delay, s.backoff_max_s)
                continue
            self.counts.connects += 1
            log.info("%s %s:%d: connected", self.name, s.host, s.port)
            await self._notify()
            lines_before = self.counts.lines
            try:
                await self._session(reader, writer)
            finally:
                lost = self._framer.reset()
                if lost:
                    self.counts.partial_lines += 1
                    self.counts.bytes_lost += lost
                writer.close()
                with contextlib.suppress(OSError):
                    await writer.wait_closed()
            self.counts.disconnects += 1
            if self.counts.lines > lines_before:
                delay = s.backoff_initial_s
            log.warning("%s %s:%d: link lost (%d bytes of a line in flight); reconnect in %.2f s",
                        self.name, s.host, s.port, lost, delay)
            await self._notify()
            await asyncio.sleep(delay)
            delay = min(2.0 * delay, s.backoff_max_s)

    async def _session(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            await self._greet(writer)
            while True:
                try:
                    async with asyncio.timeout(self.link.silence_s):
                        data = await reader.read(65536)
                except TimeoutError:
                    self.counts.silences += 1
                    return
                if not data:
                    return
                for item in self._framer.receive(data):
                    self._handle(item)
                await self._notify()
        except OSError as exc:  # reset by peer, broken pipe
            log.info("%s: %s", self.name, exc)
