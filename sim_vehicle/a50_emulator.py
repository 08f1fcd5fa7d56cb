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
import logging

from protocols import dvl_a50
from protocols.can_frames import DvlStatus, DvlVelocity
from sim_vehicle.line_server import LineServer

log = logging.getLogger(__name__)

CONFIG = {"speed_of_sound": 1475, "acoustic_enabled": True, "dark_mode": False, "mounting_rotation_offset": 0}


class A50Emulator(LineServer):
    """The A50's TCP server: velocity reports to every client, ``get_config`` answered."""

    def __init__(self, port: int = 0) -> None:
        super().__init__(port)
        self.commands = 0

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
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
