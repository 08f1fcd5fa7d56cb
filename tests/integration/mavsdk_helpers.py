"""MAVSDK (4.x, the ctypes binding over its bundled C++ core) as the independent peer.

* :func:`route_mavsdk_logs`: MAVSDK's own log lines go to the Python logger
  ``mavsdk`` instead of stderr, so pytest shows them for failing tests only.
* Item conversion and comparison: our :class:`protocols.mission.MissionItem`
  to MAVSDK's raw ``MissionItem`` and both to plain wire tuples (floats as
  float32, every NaN the same), compared field by field.
* :func:`mavsdk_client`: MAVSDK as a ground station (``mission_raw``) talking to
  a vehicle listening on 127.0.0.1.
* :class:`MavsdkAutopilot` and the ``mavsdk_autopilots`` fixture (import
  :func:`mavsdk_autopilots_fixture` into a test module to use it): MAVSDK as
  a vehicle (``mission_raw_server``) listening on ``udpin://127.0.0.1:PORT``,
  handing incoming missions to the event loop.
* :func:`mavsdk_native_threads`: the native threads MAVSDK starts, to check
  that ``destroy()`` took them all down.

Everything binds or sends to 127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import struct
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import mavsdk
import pytest_asyncio
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionItem as MavsdkMissionItem
from mavsdk.plugins.mission_raw_server import MissionRawServer, MissionRawServerResult

from protocols.mission import MissionItem

LOOPBACK = "127.0.0.1"

# --------------------------------------------------------------------------
# Logs
# --------------------------------------------------------------------------

mavsdk_log = logging.getLogger("mavsdk")
_LEVELS = {
    mavsdk.LogLevel.DEBUG: logging.DEBUG,
    mavsdk.LogLevel.INFO: logging.INFO,
    mavsdk.LogLevel.WARN: logging.WARNING,
    mavsdk.LogLevel.ERROR: logging.ERROR,
}


def _to_python_logging(level: mavsdk.LogLevel, message: str, file: str | None, line: int) -> bool:
    # Called on MAVSDK's threads; logging is thread-safe.
    mavsdk_log.log(_LEVELS.get(level, logging.INFO), "%s (%s:%s)", message, file, line)
    return True  # True: MAVSDK must not print the line itself


@contextlib.contextmanager
def route_mavsdk_logs() -> Iterator[None]:
    """Route MAVSDK's log output (process-global, every instance) into ``logging``."""
    mavsdk.log_subscribe(_to_python_logging)
    try:
        yield
    finally:
        mavsdk.log_unsubscribe()


# --------------------------------------------------------------------------
# Mission items
# --------------------------------------------------------------------------

FIELDS = ("seq", "frame", "command", "current", "autocontinue", "param1", "param2", "param3",
          "param4", "x", "y", "z", "mission_type")
_FLOATS = frozenset({"param1", "param2", "param3", "param4", "z"})
_F32 = struct.Struct("<f")


def _float32(value: float) -> float | str:
    number = float(value)
    if math.isnan(number):
        return "nan"  # NaN != NaN; any NaN on the wire means the same thing
    result: float = _F32.unpack(_F32.pack(number))[0]
    return result


def wire_fields(item: Any) -> tuple[int | float | str, ...]:
    """Any mission item (ours, MAVSDK's client or server one) as MISSION_ITEM_INT field values.

    A tuple is taken to be such values already (as :class:`IncomingMission` holds them).
    """
    if isinstance(item, tuple):
        return item
    return tuple(_float32(getattr(item, f)) if f in _FLOATS else int(getattr(item, f)) for f in FIELDS)


def to_mavsdk(item: MissionItem) -> MavsdkMissionItem:
    """Our item as MAVSDK's raw ``MissionItem`` (the same MISSION_ITEM_INT fields)."""
    return MavsdkMissionItem(**{f: getattr(item, f) for f in FIELDS})


def item_differences(expected: Sequence[Any], actual: Sequence[Any]) -> list[str]:
    """Field-by-field differences between two missions, empty when they are the same."""
    out = []
    if len(expected) != len(actual):
        out.append(f"{len(expected)} items expected, {len(actual)} got")
    for index, (e, a) in enumerate(zip(expected, actual, strict=False)):
        for name, ev, av in zip(FIELDS, wire_fields(e), wire_fields(a), strict=True):
            if ev != av:
                out.append(f"item {index} {name}: expected {ev!r}, got {av!r}")
    return out


def assert_same_items(expected: Sequence[Any], actual: Sequence[Any], what: str) -> None:
    differences = item_differences(expected, actual)
    assert not differences, f"{what}:\n  " + "\n  ".join(differences)


# --------------------------------------------------------------------------
# Threads
# --------------------------------------------------------------------------


def mavsdk_native_threads() -> set[int]:
    """Native threads that are not Python threads and carry no name of their own.

    MAVSDK's C++ threads are unnamed (they keep the process's name); Zenoh's
    runtime threads are named (``net-0``, ``acc-0``, ...) and live as long as
    the process, and the event loop's executor threads are Python threads.
    """
    python = {t.native_id for t in threading.enumerate()}
    with open("/proc/self/comm") as f:
        process_name = f.read().strip()
    found = set()
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
        except OSError:
            continue  # ended meanwhile
        if int(tid) not in python and name == process_name:
            found.add(int(tid))
    return found


def new_native_threads(before: set[int], settle_s: float = 2.0) -> set[int]:
    """Threads of :func:`mavsdk_native_threads` not in ``before`` that do not go away.

    A joined thread (``pthread_join`` returned, or Python's ``Thread.join``)
    can still be listed in ``/proc/self/task`` for a few milliseconds while
    the kernel finishes its exit, so give such threads ``settle_s`` to vanish;
    a thread that is really left running stays and is reported.
    """
    deadline = time.monotonic() + settle_s
    left = mavsdk_native_threads() - before
    while left and time.monotonic() < deadline:
        time.sleep(0.01)
        left &= mavsdk_native_threads()
    return left


# --------------------------------------------------------------------------
# MAVSDK as a ground station
# --------------------------------------------------------------------------


@dataclass
class Client:
    mavsdk: Mavsdk
    system: Any  # mavsdk.asyncio.System


@contextlib.asynccontextmanager
async def mavsdk_client(port: int, timeout_s: float = 15.0) -> AsyncIterator[Client]:
    """A MAVSDK ground station (245/190) sending to ``udpout://127.0.0.1:PORT``, its autopilot found."""
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await m.add_any_connection(f"udpout://{LOOPBACK}:{port}")
        system = await m.first_autopilot(timeout_s=timeout_s)  # event-driven, None on timeout
        if system is None:
            raise AssertionError(f"MAVSDK found no autopilot (component 1) on UDP {port} "
                                 f"within {timeout_s:.0f} s")
        yield Client(m, system)
    finally:
        m.destroy()  # plugins, systems, connections and MAVSDK's threads


# --------------------------------------------------------------------------
# MAVSDK as a vehicle
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class IncomingMission:
    result: MissionRawServerResult
    items: tuple[tuple[int | float | str, ...], ...]  # wire_fields of each item
    at: float  # loop.time() when it reached the loop


@dataclass
class MavsdkAutopilot:
    """MAVSDK as an autopilot (component 1) with ``mission_raw_server``, on ``udpin``.

    Every incoming-mission callback is recorded in :attr:`received`; the first
    one with ``SUCCESS`` whose items are all flight-plan items (mission_type 0)
    resolves :attr:`mission`. MAVSDK's server also calls back for fence and
    rally uploads, and with ``TIMEOUT`` and a partial plan when an upload is
    abandoned; those are recorded but never taken as the mission.
    """

    port: int
    system_id: int
    received: list[IncomingMission] = field(default_factory=list)
    mission: asyncio.Future[IncomingMission] = field(init=False)
    _mavsdk: Mavsdk | None = field(default=None, init=False)
    _server: MissionRawServer | None = field(default=None, init=False)

    async def start(self) -> MavsdkAutopilot:
        loop = asyncio.get_running_loop()
        self.mission = loop.create_future()
        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)  # 1/1
        cfg.system_id = self.system_id
        self._mavsdk = Mavsdk(cfg)
        await self._mavsdk.add_any_connection(f"udpin://{LOOPBACK}:{self.port}")
        # The sync plugin's callback subscription is in place at once (the asyncio
        # wrapper's generator would only subscribe when first iterated).
        # Keep the plugin referenced: MAVSDK tracks plugins weakly, and a collected
        # plugin takes its subscription with it (the callback would silently stop).
        self._server = server = MissionRawServer(await self._mavsdk.server_component())

        def on_incoming(result: MissionRawServerResult, plan: Any, _user_data: Any) -> None:
            # MAVSDK's callback thread: copy the plan now, then hop into the loop.
            items = tuple(wire_fields(i) for i in plan.mission_items)
            loop.call_soon_threadsafe(self._deliver, result, items)

        server.subscribe_incoming_mission(on_incoming)  # released by Mavsdk.destroy()
        return self

    def _deliver(self, result: MissionRawServerResult, items: tuple[tuple[Any, ...], ...]) -> None:
        incoming = IncomingMission(result, items, asyncio.get_running_loop().time())
        self.received.append(incoming)
        if (result == MissionRawServerResult.SUCCESS and all(i[-1] == 0 for i in items)
                and not self.mission.done()):
            self.mission.set_result(incoming)

    async def wait_mission(self, timeout: float) -> IncomingMission:
        try:
            async with asyncio.timeout(timeout):
                return await asyncio.shield(self.mission)
        except TimeoutError:
            seen = [(r.result.name, len(r.items)) for r in self.received]
            raise AssertionError(f"MAVSDK autopilot {self.system_id} (UDP {self.port}) got no "
                                 f"successful mission upload within {timeout:.0f} s; "
                                 f"callbacks so far: {seen}") from None

    def destroy(self) -> None:
        if self._mavsdk is not None:
            self._mavsdk.destroy()  # idempotent; releases server component, plugin, subscription
        self._server = None
        if not self.mission.done():
            self.mission.cancel()


@pytest_asyncio.fixture(name="mavsdk_autopilots")
async def mavsdk_autopilots_fixture() -> AsyncIterator[Callable[[int, int], Awaitable[MavsdkAutopilot]]]:
    """Factory ``await start(port, system_id)``; every autopilot is destroyed at teardown."""
    started: list[MavsdkAutopilot] = []

    async def start(port: int, system_id: int) -> MavsdkAutopilot:
        autopilot = MavsdkAutopilot(port, system_id)
        started.append(autopilot)
        return await autopilot.start()

    try:
        yield start
    finally:
        for autopilot in started:
            autopilot.destroy()
