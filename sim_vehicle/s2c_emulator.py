"""The simulated USBL receiver exposed as an EvoLogics S2C USBL modem's AT interface on TCP (127.0.0.1).

Each ping the simulator's receiver hears goes out as the modem would
report it: the beacon's instant message (``RECVIM``) and its direction
(``USBLANGLES``, measurement time = the ping's receive time on a modem clock
``clock_offset_s`` behind mission/Unix time), ``protocols/evologics_usbl.py``.
The driver (``auvgw driver usbl-evologics``) turns them back into pings.
"""

from __future__ import annotations

import asyncio
import contextlib
from types import TracebackType

from protocols import evologics_usbl
from protocols.acoustic import UsblPing

HOST = "127.0.0.1"
MODEM_ADDRESS = 1  # the AUV's modem; beacons are address beacon_id + 2


class S2cEmulator:
    def __init__(self, port: int = 0, clock_offset_s: float = 0.0) -> None:
        self._requested_port = port
        self.clock_offset_s = clock_offset_s
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._handlers: set[asyncio.Task[None]] = set()
        self.port = 0
        self.sent = 0
        self.accepted = 0
        self.connected = asyncio.Condition()

    async def __aenter__(self) -> S2cEmulator:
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
        async with self.connected:
            await self.connected.wait_for(lambda: self.accepted >= count)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        self._clients.add(writer)
        async with self.connected:
            self.accepted += 1
            self.connected.notify_all()
        try:
            while await reader.read(4096):  # a passive driver sends nothing; ignore whatever comes
                pass
        except OSError:
            pass
        finally:
            self._clients.discard(writer)
            self._handlers.discard(task)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()

    def send_raw(self, data: bytes) -> None:
        for writer in list(self._clients):
            if not writer.transport.is_closing():
                writer.write(data)

    def send_ping(self, ping: UsblPing, seq: int = 0, accuracy: float = 0.02) -> None:
        """One reception, as the modem reports it: the message, then its angles."""
        source = ping.beacon_id + 2
        message = evologics_usbl.beacon_message(ping.beacon_id, seq, ping.tx_time, ping.beacon_lat,
                                                ping.beacon_lon, ping.beacon_depth)
        modem_time = ping.rx_time - self.clock_offset_s
        self.send_raw(evologics_usbl.encode_recvim(source, MODEM_ADDRESS, message)
                      + evologics_usbl.encode_usblangles(modem_time + 0.05, modem_time, source, ping.azimuth,
                                                         ping.elevation, accuracy))
        self.sent += 1

    async def drop_clients(self, partial: bytes = b"") -> None:
        for writer in list(self._clients):
            if partial and not writer.transport.is_closing():
                writer.write(partial)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
        self._clients.clear()
