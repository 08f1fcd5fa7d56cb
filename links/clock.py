"""Mission time, shared by every process: free-running on the wall clock, or in lockstep.

Everything that models the world (sensor sampling, vehicle motion, beacon
pings, filter steps, the start of the vehicles) runs on mission time.
Link-level timing (MAVLink heartbeats, mission-protocol retries) stays in
wall time on purpose: a radio's timeouts do not speed up with the simulation.

Two clocks behind one interface (:class:`Clock`):

* :class:`MissionClock`, ``mission_time = (wall - t0) * scale``, the launcher
  passing the same ``t0`` and ``scale`` to every process; ``scale = 1`` is
  real hardware. A process that cannot keep up falls behind its schedule:
  it says by how much (``max_lag_s``, ``late_wakeups``) instead of hiding it.
* :class:`LockstepClock`, for simulation: mission time advances only as fast
  as the slowest process, the way ArduPilot SITL's lockstep ties the
  autopilot to the physics. Each process publishes on Zenoh how far it has
  done its work (``sim/lockstep/{name}``: the earliest mission time any of
  its tasks still waits for or works at, or the sensor time up to which it
  has processed its inputs); a process may run no further than ``window_s``
  past the slowest of the others. A starved or stopped process therefore
  holds the others back instead of falling behind them, so a run gives the
  same figures on a busy machine as on an idle one, only slower. A process
  silent for ``stall_s`` (15 s) of wall time (dead, or stopped for long) is left out
  until it speaks again, and counted, so that one crash cannot hang a run.
  A task holds mission time while it sleeps on the clock and while it runs
  without awaiting after waking (a physics step); work that awaits other
  things at one mission time (a command handshake) says so with ``holding()``.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import itertools
import logging
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any, Protocol

from protocols import payloads
from protocols.telemetry import LOCKSTEP_ALL, LockstepProgress, lockstep_key

log = logging.getLogger(__name__)

# Published progress is rounded down to this grid (fewer messages; a process may lag by one quantum more).
LOCKSTEP_QUANTUM_S = 0.25
LOCKSTEP_WINDOW_S = 0.5
LOCKSTEP_HEARTBEAT_S = 0.5
LOCKSTEP_STALL_S = 15.0
# A wake-up later than this (mission seconds) counts as late in the free-running clock.
LATE_TOLERANCE_S = 0.5


class Clock(Protocol):
    """What every process uses to live on mission time."""

    def now(self) -> float: ...

    async def sleep_until(self, mission_time: float) -> None: ...

    def arrival(self, wall_timestamp: float) -> float:
        """Mission time of a receive timestamp taken on the wall clock (e.g. a CAN frame's)."""
        ...

    def report(self, source: str, mission_time: float) -> None:
        """Reactive work (inputs stamped up to ``mission_time``) is done for ``source``."""
        ...

    def holding(self, at: float | None = None) -> contextlib.AbstractAsyncContextManager[None]:
        """A block of work that takes no mission time (an upload, the start of a vehicle)."""
        ...

    def stats(self) -> dict[str, float | int]: ...


async def ticks(clock: Clock, period: float, start: float | None = None) -> AsyncIterator[float]:
    """Mission times ``start, start + period, ...`` without drift, on any clock."""
    t = clock.now() if start is None else start
    for k in itertools.count():
        tick = t + k * period
        await clock.sleep_until(tick)
        yield tick


@dataclass(frozen=True, slots=True)
class ClockConfig:
    """How a process keeps mission time, from its command line."""

    t0: float
    scale: float = 1.0
    lockstep: tuple[str, ...] = ()  # every participant's name; empty: free-running
    name: str = ""

    def __post_init__(self) -> None:
        if not (self.scale > 0.0 and math.isfinite(self.scale)):
            raise ValueError(f"time scale must be a positive number, got {self.scale}")
        if self.lockstep and self.name not in self.lockstep:
            raise ValueError(f"lockstep participant {self.name!r} is not among {list(self.lockstep)}")


@contextlib.asynccontextmanager
async def open_clock(config: ClockConfig, zenoh_port: Any = None) -> AsyncIterator[Clock]:
    """The process's clock: lockstep over ``zenoh_port`` when configured, else free-running."""
    if not config.lockstep:
        yield MissionClock(config.t0, config.scale)
        return
    if zenoh_port is None:
        raise ValueError("a lockstep clock needs the process's Zenoh port")
    async with LockstepClock(zenoh_port, config.name, config.lockstep) as clock:
        yield clock


class MissionClock:
    """Free-running: ``mission_time = (wall - t0) * scale``."""

    def __init__(self, t0: float, scale: float = 1.0) -> None:
        ClockConfig(t0, scale)
        self.t0, self.scale = t0, scale
        self.max_lag_s = 0.0
        self.late_wakeups = 0

    def now(self) -> float:
        return (time.time() - self.t0) * self.scale

    def arrival(self, wall_timestamp: float) -> float:
        return (wall_timestamp - self.t0) * self.scale

    def _lag(self, mission_time: float) -> None:
        lag = self.now() - mission_time
        if lag > self.max_lag_s:
            self.max_lag_s = lag
        if lag > LATE_TOLERANCE_S:
            self.late_wakeups += 1

    async def sleep_until(self, mission_time: float) -> None:
        wait = (mission_time - self.now()) / self.scale
        if wait <= 0.0:
            self._lag(mission_time)
        await asyncio.sleep(max(wait, 0.0))

    def report(self, source: str, mission_time: float) -> None:
        self._lag(mission_time)

    @contextlib.asynccontextmanager
    async def holding(self, at: float | None = None) -> AsyncIterator[None]:
        yield  # the wall clock waits for nobody

    def stats(self) -> dict[str, float | int]:
        return {"max_lag_s": round(self.max_lag_s, 3), "late_wakeups": self.late_wakeups}


class LockstepClock:
    """Mission time that no participant runs ahead of by more than ``window_s``."""

    def __init__(self, zenoh_port: Any, name: str, participants: tuple[str, ...], start: float = 0.0,
                 window_s: float = LOCKSTEP_WINDOW_S, quantum_s: float = LOCKSTEP_QUANTUM_S,
                 stall_s: float = LOCKSTEP_STALL_S) -> None:
        self._port, self.name, self.start = zenoh_port, name, start
        self.window_s, self.quantum_s, self.stall_s = window_s, quantum_s, stall_s
        self._others = tuple(p for p in participants if p != name)
        self._peers: dict[str, float] = {}
        self._heard: dict[str, float] = {}
        self._stalled: set[str] = set()
        # what this process still works at: per sleeping task, per holding block, per reactive source
        self._entries: dict[object, float] = {"start": start}
        self._waiters: list[tuple[float, int, asyncio.Future[None]]] = []
        self._counter = itertools.count()
        self._published: float | None = None
        self._task: asyncio.Task[None] | None = None
        self.waited_s = 0.0
        self.stalls = 0

    async def __aenter__(self) -> LockstepClock:
        sub = self._port.subscribe(LOCKSTEP_ALL)
        self._task = asyncio.create_task(self._serve(sub), name=f"lockstep-{self.name}")
        self._publish(force=True)
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        for _, _, fut in self._waiters:
            fut.cancel()

    # -- the others ------------------------------------------------------------------
    async def _serve(self, sub: Any) -> None:
        async def heartbeat() -> None:
            while True:
                await asyncio.sleep(LOCKSTEP_HEARTBEAT_S)
                self._publish(force=True)
                self._check_stalls()

        async def listen() -> None:
            while True:
                key, payload = await sub.get()
                name = key.rsplit("/", 1)[-1]
                if name == self.name or name not in self._others:
                    continue
                try:
                    progress = payloads.decode(payload, LockstepProgress).progress
                except payloads.PayloadError as exc:
                    log.warning("lockstep: ignoring a report on %s: %s", key, exc)
                    continue
                self._heard[name] = time.monotonic()
                if name in self._stalled:
                    self._stalled.discard(name)
                    log.info("lockstep: %s is back at t=%.2f", name, progress)
                self._peers[name] = max(progress, self._peers.get(name, -math.inf))
                self._wake()

        async with asyncio.TaskGroup() as tg:
            tg.create_task(heartbeat())
            tg.create_task(listen())

    def _check_stalls(self) -> None:
        now = time.monotonic()
        for name in self._others:
            heard = self._heard.get(name)
            if heard is not None and name not in self._stalled and now - heard > self.stall_s:
                self._stalled.add(name)
                self.stalls += 1
                log.warning("lockstep: no word from %s for %.0f s of wall time; going on without it",
                            name, now - heard)
                self._wake()

    def horizon(self) -> float:
        """How far this process may run: ``window_s`` past the slowest of the others."""
        active = [n for n in self._others if n not in self._stalled]
        if any(n not in self._peers for n in active):
            return self.start  # everyone must have joined before time moves
        return min((self._peers[n] for n in active), default=math.inf) + self.window_s

    # -- this process ------------------------------------------------------------------
    def _progress(self) -> float:
        return min(self._entries.values(), default=math.inf)

    def _publish(self, force: bool = False) -> None:
        progress = self._progress()
        if math.isinf(progress):
            progress = self.horizon() - self.window_s if self._peers else self.start
        progress = math.floor(progress / self.quantum_s) * self.quantum_s
        if not force and progress == self._published:
            return
        self._published = progress
        self._port.put(lockstep_key(self.name), payloads.encode(LockstepProgress(progress)))

    def _wake(self) -> None:
        horizon = self.horizon()
        while self._waiters and self._waiters[0][0] <= horizon:
            _, _, fut = heapq.heappop(self._waiters)
            if not fut.done():
                fut.set_result(None)

    def _enter(self, key: object, mission_time: float) -> None:
        self._entries.pop("start", None)
        self._entries[key] = mission_time
        self._publish()

    def _leave(self, key: object) -> None:
        self._entries.pop(key, None)
        self._publish()

    def now(self) -> float:
        known = [*self._entries.values(), *(self._peers.get(n, self.start) for n in self._others
                                             if n not in self._stalled)]
        value = min(known, default=self.start)
        return self.start if math.isinf(value) else value

    def arrival(self, wall_timestamp: float) -> float:
        """The furthest any participant is known to be: a frame cannot have been sent much later.

        Wall time carries no information here (the senders' clocks are this one); the reports
        this process has heard may trail a sender by a window and by their own delivery.
        """
        known = [*self._entries.values(), *self._peers.values()]
        finite = [v for v in known if math.isfinite(v)]
        return max(finite, default=self.start)

    async def sleep_until(self, mission_time: float) -> None:
        task = asyncio.current_task()
        self._enter(task, mission_time)
        try:
            if mission_time <= self.horizon():
                await asyncio.sleep(0)  # a step within the horizon still lets the loop breathe
                return
            fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            heapq.heappush(self._waiters, (mission_time, next(self._counter), fut))
            began = time.monotonic()
            await fut
            self.waited_s += time.monotonic() - began
        finally:
            # running from here on at mission_time, until the task next waits on this clock
            self._entries.pop(task, None)

    def report(self, source: str, mission_time: float) -> None:
        if mission_time > self._entries.get(source, -math.inf):
            self._enter(source, mission_time)

    @contextlib.asynccontextmanager
    async def holding(self, at: float | None = None) -> AsyncIterator[None]:
        key = object()
        self._enter(key, self.now() if at is None else at)
        try:
            yield
        finally:
            self._leave(key)

    def stats(self) -> dict[str, float | int]:
        return {"lockstep_wait_s": round(self.waited_s, 3), "lockstep_stalls": self.stalls}
