"""links.relay: a TCP server reached through a Unix socket file (the demo's live view from the host).

Both halves run here in one namespace, on 127.0.0.1 and a socket file; what
is tested is that the bytes go through both ways, several clients at once,
and that a client who comes before the inside is up waits for it.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from links.relay import serve_tcp_to_unix, serve_unix_to_tcp

pytestmark = pytest.mark.asyncio

INVERT = bytes(255 - b for b in range(256))


class Echo:
    """A TCP server answering every byte inverted (whatever the reads' sizes); ``stop`` waits for its
    connections to end."""

    def __init__(self) -> None:
        self.open = 0
        self.idle = asyncio.Event()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.open += 1
        self.idle.clear()
        try:
            while data := await reader.read(4096):
                writer.write(data.translate(INVERT))
                await writer.drain()
        finally:
            writer.close()
            await writer.wait_closed()
            self.open -= 1
            if self.open == 0:
                self.idle.set()

    async def start(self) -> int:
        self.server = await asyncio.start_server(self.handle, "127.0.0.1", 0)
        return int(self.server.sockets[0].getsockname()[1])

    async def stop(self) -> None:
        self.server.close()
        if self.open:
            await asyncio.wait_for(self.idle.wait(), 10)  # the relay closed its side: they end
        await self.server.wait_closed()


async def _ask(port: int, text: bytes) -> bytes:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(text)
    await writer.drain()
    answer = await asyncio.wait_for(reader.readexactly(len(text)), 10)
    writer.close()
    await writer.wait_closed()
    return answer


async def test_bytes_go_through_both_halves_for_several_clients(tmp_path: Path) -> None:
    echo = Echo()
    port = await echo.start()
    path = tmp_path / "view.sock"
    try:
        async with serve_unix_to_tcp(path, "127.0.0.1", port), serve_tcp_to_unix("127.0.0.1", 0, path) as outside:
            big = bytes(range(256)) * 1000  # more than one read's worth
            answers = await asyncio.gather(_ask(outside, b"hello"), _ask(outside, big), _ask(outside, b"x"))
        assert answers == [b"hello".translate(INVERT), big.translate(INVERT), b"x".translate(INVERT)]
        assert not path.exists()  # the inside removed its socket file
    finally:
        await echo.stop()


async def test_a_client_before_the_inside_is_up_waits_for_it(tmp_path: Path) -> None:
    echo = Echo()
    port = await echo.start()
    path = tmp_path / "view.sock"
    try:
        async with serve_tcp_to_unix("127.0.0.1", 0, path) as outside:
            early = asyncio.create_task(_ask(outside, b"early"))
            await asyncio.sleep(0.5)  # the scenario: the inside comes up half a second after the client
            assert not early.done()
            async with serve_unix_to_tcp(path, "127.0.0.1", port):
                assert await asyncio.wait_for(early, 30) == b"early".translate(INVERT)
    finally:
        await echo.stop()
