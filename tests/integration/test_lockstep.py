"""The lockstep clock over real Zenoh sessions: nobody runs ahead of the slowest by more than the window."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator

import pytest

from links.clock import LOCKSTEP_QUANTUM_S, LOCKSTEP_WINDOW_S, LockstepClock
from links.zenoh_port import ZenohConfig, ZenohPort, free_tcp_port

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

NAMES = ("gateway", "sim_vehicle", "sim_usv")
# the window, plus what a published progress may trail the true one by
SLACK = LOCKSTEP_WINDOW_S + LOCKSTEP_QUANTUM_S


@contextlib.asynccontextmanager
async def clocks(stall_s: float = 5.0) -> AsyncIterator[dict[str, LockstepClock]]:
    endpoints = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in NAMES]
    # a full mesh, each connecting to the ones before it: every clock hears every other directly
    configs = [ZenohConfig(listen=(e,), connect=tuple(endpoints[:i])) for i, e in enumerate(endpoints)]
    async with contextlib.AsyncExitStack() as stack:
        ports = [await stack.enter_async_context(ZenohPort(c)) for c in configs]
        found = {name: await stack.enter_async_context(LockstepClock(port, name, NAMES, stall_s=stall_s))
                 for name, port in zip(NAMES, ports, strict=True)}
        yield found


async def test_a_slow_participant_holds_the_others_back() -> None:
    reached: dict[str, float] = dict.fromkeys(NAMES, 0.0)
    ahead: list[float] = []

    async def run(name: str, clock: LockstepClock, end: float, pause_at: float | None) -> None:
        t = 0.0
        while t <= end:
            await clock.sleep_until(t)
            reached[name] = t
            ahead.append(t - min(reached.values()))
            if pause_at is not None and abs(t - pause_at) < 1e-9:
                async with clock.holding(t):  # work that takes wall time but no mission time
                    await asyncio.sleep(0.6)
            t = round(t + 0.05, 6)

    async with clocks() as c:
        began = time.monotonic()
        async with asyncio.timeout(60):
            await asyncio.gather(run("gateway", c["gateway"], 20.0, 7.0),
                                 run("sim_vehicle", c["sim_vehicle"], 20.0, None),
                                 run("sim_usv", c["sim_usv"], 20.0, 13.0))
        assert time.monotonic() - began >= 1.2  # both pauses were waited for, not run past
    assert max(ahead) <= SLACK + 1e-9
    assert max(ahead) > 0.0


async def test_holding_freezes_time_for_the_others() -> None:
    async with clocks() as c:
        vehicle = c["sim_vehicle"]
        async with c["gateway"].holding(0.0):
            task = asyncio.create_task(vehicle.sleep_until(5.0))
            await asyncio.sleep(0.8)
            assert not task.done()  # held at 0: 5 s of mission time may not pass
        async with asyncio.timeout(10):
            # released: the others have no work of their own, so time moves on
            c["gateway"].report("can", 10.0)
            c["sim_usv"].report("physics", 10.0)
            await task


async def test_a_silent_participant_is_left_out_after_the_stall_time() -> None:
    async with clocks(stall_s=1.0) as c:
        gateway, vehicle = c["gateway"], c["sim_vehicle"]
        c["sim_usv"].report("physics", 1.0)
        gateway.report("can", 1.0)
        await vehicle.sleep_until(1.0)
        # the boat falls silent (as a crashed or stopped process would)
        usv = c["sim_usv"]
        assert usv._task is not None
        usv._task.cancel()
        gateway.report("can", 100.0)
        async with asyncio.timeout(15):
            await vehicle.sleep_until(50.0)
        assert vehicle.stalls == 1
        assert math.isfinite(vehicle.horizon())
