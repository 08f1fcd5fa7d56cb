"""The one place where library threads cross into the event loop.

Zenoh callbacks and python-can's notifier run on their own threads; they hand
items over with ``loop.call_soon_threadsafe`` into a bounded queue. When the
consumer falls behind, new items are dropped and counted rather than letting
memory grow without bound.
"""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class ThreadBridge(Generic[T]):
    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int = 4096) -> None:
        self._loop = loop
        self._queue: asyncio.Queue[T] = asyncio.Queue(maxsize)
        self.overflow = 0
        self.closed = False

    def push_threadsafe(self, item: T) -> None:
        """Called from any thread."""
        if self.closed:
            return
        try:
            self._loop.call_soon_threadsafe(self._put, item)
        except RuntimeError:  # loop closed while a library thread was still delivering
            self.closed = True

    def _put(self, item: T) -> None:
        try:
            self._queue.put_nowait(item)
        except asyncio.QueueFull:
            self.overflow += 1

    async def get(self) -> T:
        return await self._queue.get()
