"""Mission time: ``mission_time = (wall - t0) * scale``, shared by every process.

The launcher passes the same ``t0`` and ``scale`` to all processes; ``scale = 1``
is real hardware. Everything that models the world (sensor rates, vehicle
motion, beacon pings, filter steps) runs on this clock. Link-level timing
(MAVLink heartbeats, mission-protocol retries) stays in wall time on purpose:
a radio's timeouts do not speed up with the simulation.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class MissionClock:
    t0: float
    scale: float = 1.0

    def __post_init__(self) -> None:
        if not self.scale > 0.0:
            raise ValueError(f"time scale must be positive, got {self.scale}")

    def now(self) -> float:
        return (time.time() - self.t0) * self.scale

    def from_wall(self, wall: float) -> float:
        """Map a wall-clock timestamp (e.g. a CAN receive timestamp) to mission time."""
        return (wall - self.t0) * self.scale

    async def sleep(self, mission_seconds: float) -> None:
        await asyncio.sleep(max(mission_seconds, 0.0) / self.scale)

    async def sleep_until(self, mission_time: float) -> None:
        await asyncio.sleep(max(mission_time - self.now(), 0.0) / self.scale)

    async def ticks(self, period: float, start: float | None = None):  # type: ignore[no-untyped-def]
        """Yield mission times ``start, start + period, ...`` without drift."""
        t = self.now() if start is None else start
        while True:
            await self.sleep_until(t)
            yield t
            t += period
