"""A device emulator's TCP server on 127.0.0.1: the part the A50 and S2C emulators share.

Serves every connected client the same lines (``send_raw``), counts who
connected (``wait_clients`` is the readiness signal: a driver is there),
drops a client too slow to take its lines (its buffer is bounded, as a real
device's TCP server would drop it), and on exit closes every client and
awaits its handler. What a client sends is the emulator's ``_serve``.
"""

from __future__ import annotations

import asyncio
import contextlib
from types import TracebackType
from typing import Self

HOST = "127.0.0.1"
MAX_BUFFER = 1 << 20  # bytes queued for one client before it is dropped


class LineServer:
    """Async context manager: a TCP server on 127.0.0.1 (``port`` 0: the OS chooses; see :attr:`port`)."""

    def __init__(self, port: int = 0) -> None:
        self._requested_port = port
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._handlers: set[asyncio.Task[None]] = set()
        self.port = 0
        self.sent = 0
        self.accepted = 0
        self.clients_dropped = 0
        self.connected = asyncio.Condition()

    async def __aenter__(self) -> Self:
        self._server = await asyncio.start_server(self._client, HOST, self._requested_port)
        self.port = self._server.sockets[0].getsockname()[1]
        return self

    async def __aexit__(self, et: type[BaseException] | None, e: BaseException | None,
                        tb: TracebackType | None) -> None:
        assert self._server is not None
        self._server.close()
        await self.drop_clients()
        for task in list(self._handlers):
            task.cancel()
        await asyncio.gather(*self._handlers, return_exceptions=True)
        await self._server.wait_closed()

    async def wait_clients(self, count: int = 1) -> None:
        """Wait until ``count`` clients have connected since the start (wrap in a timeout)."""
        async with self.connected:
            await self.connected.wait_for(lambda: self.accepted >= count)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """What a client sends: ignored by default (a passive driver sends nothing)."""
        while await reader.read(4096):
            pass

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        self._clients.add(writer)
        async with self.connected:
            self.accepted += 1
            self.connected.notify_all()
        try:
            await self._serve(reader, writer)
        except (OSError, asyncio.IncompleteReadError):
            pass
        finally:
            self._clients.discard(writer)
            self._handlers.discard(task)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()

    def _write(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        transport = writer.transport
        if transport.is_closing():
            return
        if transport.get_write_buffer_size() > MAX_BUFFER:
            self.clients_dropped += 1
            transport.abort()
            return
        writer.write(data)

    def send_raw(self, data: bytes) -> None:
        """Bytes to every client as they are (the tests' garbage and truncated lines)."""
        for writer in list(self._clients):
            self._write(writer, data)

    async def drop_clients(self, partial: bytes = b"") -> None:
        """Close every client's link, after ``partial`` (half a line, say) if given."""
        for writer in list(self._clients):
            if partial:
                self._write(writer, partial)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
        self._clients.clear()
