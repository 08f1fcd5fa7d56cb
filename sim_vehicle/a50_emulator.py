"""The simulated DVL exposed as a Water Linked DVL A50: its JSON protocol on a TCP server.

With ``[devices] dvl = "a50"`` the simulator does not write DVL frames on
CAN: it serves each ping as the A50 does (one JSON object per line to every
connected client, ``protocols/dvl_a50.py``), answers ``get_config``, and
the real driver (``auvgw driver dvl-a50``) bridges it to CAN. So the demo and
the tests run the driver's code end to end, and the driver cannot tell.

Bound to 127.0.0.1 only. A client too slow to take its lines is dropped
(its buffer is bounded), as a real DVL's TCP server would drop it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from types import TracebackType

from protocols import dvl_a50
from protocols.can_frames import DvlStatus, DvlVelocity

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
_MAX_BUFFER = 1 << 20  # bytes queued for one client before it is dropped
CONFIG = {"speed_of_sound": 1475, "acoustic_enabled": True, "dark_mode": False, "mounting_rotation_offset": 0}


class A50Emulator:
    """Async context manager: a TCP server on 127.0.0.1 (``port`` 0: the OS chooses; see :attr:`port`)."""

    def __init__(self, port: int = 0) -> None:
        self._requested_port = port
        self._server: asyncio.Server | None = None
        self._clients: set[asyncio.StreamWriter] = set()
        self._handlers: set[asyncio.Task[None]] = set()
        self.port = 0
        self.sent = 0
        self.commands = 0
        self.clients_dropped = 0
        self.connected = asyncio.Condition()
        self.accepted = 0

    async def __aenter__(self) -> A50Emulator:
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

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        self._clients.add(writer)
        async with self.connected:
            self.accepted += 1
            self.connected.notify_all()
        try:
            while line := await reader.readline():
                command = dvl_a50.parse_command(line)
                if command is None:
                    continue
                self.commands += 1
                name, _ = command
                if name == "get_config":
                    self._write(writer, dvl_a50.encode_response("get_config", CONFIG))
                else:
                    self._write(writer, dvl_a50.encode_response(name, None, False, f"unknown command {name}"))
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
        if transport.get_write_buffer_size() > _MAX_BUFFER:
            self.clients_dropped += 1
            transport.abort()
            return
        writer.write(data)

    def send_raw(self, data: bytes) -> None:
        """Bytes to every client as they are (the tests' garbage and truncated lines)."""
        for writer in list(self._clients):
            self._write(writer, data)

    def send_report(self, report: dvl_a50.VelocityReport) -> None:
        self.send_raw(dvl_a50.encode_velocity(report))
        self.sent += 1

    def send_ping(self, velocity: DvlVelocity, status: DvlStatus, time_of_validity_us: int,
                  transmit_delay_us: int = 0) -> None:
        """One simulated ping (the frames the simulator would have put on CAN) as an A50 report."""
        valid = velocity.usable
        variance = status.figure_of_merit ** 2
        self.send_report(dvl_a50.VelocityReport(
            vx=velocity.vx if valid else 0.0, vy=velocity.vy if valid else 0.0, vz=velocity.vz if valid else 0.0,
            fom=status.figure_of_merit, covariance=((variance, 0.0, 0.0), (0.0, variance, 0.0), (0.0, 0.0, variance)),
            altitude=status.altitude if status.altitude is not None else -1.0, velocity_valid=valid, status=0,
            time_of_validity_us=time_of_validity_us, time_of_transmission_us=time_of_validity_us + transmit_delay_us))

    async def drop_clients(self, partial: bytes = b"") -> None:
        """Close every client's link, after ``partial`` (half a line, say) if given."""
        for writer in list(self._clients):
            if partial:
                self._write(writer, partial)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()
        self._clients.clear()
