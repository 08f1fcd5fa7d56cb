"""A TCP service inside the demo's network namespace, reachable from the host's.

``auvgw demo`` runs in a loopback-only namespace of its own (the multicast
CAN bus must not leave the machine), so a server it opens on 127.0.0.1 (the
Foxglove live view) is invisible to a Foxglove app on the host. A Unix
socket is a file, and files are shared across network namespaces: inside,
``serve_unix_to_tcp`` accepts on a socket file and connects each client to
the TCP server; outside, ``serve_tcp_to_unix`` accepts on the host's
127.0.0.1 and connects each client to that file. Bytes are copied both ways
until either side closes; nothing is parsed.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

log = logging.getLogger(__name__)

CHUNK = 65536
WAIT_FOR_INSIDE_S = 30.0  # how long a client of the host's side waits for the inside to open its socket

Connect = Callable[[], Awaitable[tuple[asyncio.StreamReader, asyncio.StreamWriter]]]


async def _copy(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
    try:
        while data := await src.read(CHUNK):
            dst.write(data)
            await dst.drain()
    except (ConnectionError, OSError):
        pass
    finally:
        with contextlib.suppress(ConnectionError, OSError, RuntimeError):
            dst.close()


class _Relay:
    """The connections of one relay server, so that closing it closes them too (no socket left)."""

    def __init__(self, connect: Connect, what: str) -> None:
        self.connect, self.what = connect, what
        self.tasks: set[asyncio.Task[None]] = set()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self.tasks.add(task)
        writers = [writer]
        try:
            far_reader, far_writer = await self.connect()
            writers.append(far_writer)
            await asyncio.gather(_copy(reader, far_writer), _copy(far_reader, writer))
        except (ConnectionError, OSError) as exc:
            log.warning("relay: %s is not there (%s): client dropped", self.what, exc)
        except asyncio.CancelledError:  # the relay is closing: its connections end with it
            pass
        finally:
            for w in writers:
                w.close()
            with contextlib.suppress(ConnectionError, OSError, asyncio.CancelledError):
                await asyncio.gather(*(w.wait_closed() for w in writers))
            self.tasks.discard(task)

    async def close(self, server: asyncio.Server) -> None:
        server.close()
        for task in list(self.tasks):
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        await server.wait_closed()


@contextlib.asynccontextmanager
async def serve_unix_to_tcp(path: Path, host: str, port: int) -> AsyncIterator[None]:
    """Inside the namespace: clients of the socket file ``path`` reach ``host:port``."""
    path.unlink(missing_ok=True)
    relay = _Relay(lambda: asyncio.open_connection(host, port), f"{host}:{port}")
    server = await asyncio.start_unix_server(relay.handle, path=str(path))
    try:
        yield
    finally:
        await relay.close(server)
        path.unlink(missing_ok=True)


@contextlib.asynccontextmanager
async def serve_tcp_to_unix(host: str, port: int, path: Path) -> AsyncIterator[int]:
    """Outside: clients of ``host:port`` (0: any free port; yielded) reach the socket file ``path``."""
    async def connect() -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        # the demo inside may still be starting: a client that comes early waits for it a little
        for _ in range(round(WAIT_FOR_INSIDE_S / 0.1)):
            if path.exists():
                break
            await asyncio.sleep(0.1)
        return await asyncio.open_unix_connection(str(path))

    relay = _Relay(connect, str(path))
    server = await asyncio.start_server(relay.handle, host, port)
    try:
        yield int(server.sockets[0].getsockname()[1])
    finally:
        await relay.close(server)
