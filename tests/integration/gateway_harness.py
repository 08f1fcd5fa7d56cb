"""The real gateway process with in-test autopilots, a CAN port and a Zenoh peer around it."""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.launcher import ManagedProcess, SystemConfig, endpoint, spawn
from gateway.planning.plan import Plan
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from links.can_port import CanConfig, CanPort
from links.clock import MissionClock
from links.mavlink_link import MavlinkLink
from links.zenoh_port import Subscription, ZenohConfig, ZenohPort
from protocols import payloads
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, mavlink
from protocols.telemetry import STATUS_KEY, GatewayStatus
from sim_vehicle.autopilot import MavlinkVehicle


@dataclass
class Harness:
    gateway: ManagedProcess
    config: SystemConfig
    plan: Plan
    frame: LocalFrame
    clock: MissionClock
    can: CanPort
    zenoh: ZenohPort
    status: Subscription
    auv: MavlinkVehicle
    usv: MavlinkVehicle

    async def wait_status(self, predicate: Callable[[GatewayStatus], bool],
                          timeout: float = 60.0) -> GatewayStatus:
        async with asyncio.timeout(timeout):
            while True:
                _, payload = await self.status.get()
                status = payloads.decode(payload, GatewayStatus)
                if predicate(status):
                    return status


@contextlib.asynccontextmanager
async def running_gateway(tmp_path: Path, auv_class: type[MavlinkVehicle] = MavlinkVehicle,
                          scale: float = 1.0, can_channel: str = "239.74.163.20",
                          plan_changes: dict[str, Any] | None = None,
                          **config_fields: Any) -> AsyncIterator[Harness]:
    scenario = load_scenario("quick")
    plan = dataclasses.replace(make_plan(scenario), **(plan_changes or {}))
    config_fields.setdefault("start_vehicles", False)
    config = SystemConfig(tmp_path, scenario, plan, scale=scale, seed=1, can_channel=can_channel, **config_fields)
    frame = LocalFrame(*plan.origin)
    t0 = time.time()
    async with (MavlinkLink("udpin:127.0.0.1:0", MavlinkCodec(1, 1)) as auv_link,
                MavlinkLink("udpin:127.0.0.1:0", MavlinkCodec(2, 1)) as usv_link):
        auv = auv_class(auv_link, mavlink.MAV_TYPE_SUBMARINE, frame)
        usv = MavlinkVehicle(usv_link, mavlink.MAV_TYPE_SURFACE_BOAT, frame)
        config.ports.mavlink_auv = auv_link.local_port
        config.ports.mavlink_usv = usv_link.local_port
        paths = config.write()
        vehicles = [asyncio.create_task(auv.run(), name="fake-auv"),
                    asyncio.create_task(usv.run(), name="fake-usv")]
        gateway = await spawn("gateway", ["-m", "gateway.cli", "gateway", "--config", str(paths["gateway"]),
                                          "--t0", repr(t0), "--scale", repr(scale)], tmp_path)
        try:
            await gateway.wait_ready()
            observer = ZenohConfig(listen=(endpoint(config.ports.zenoh_observer),),
                                   connect=(endpoint(config.ports.zenoh_gateway),))
            async with ZenohPort(observer) as zenoh_port, CanPort(CanConfig("udp_multicast", can_channel)) as can:
                yield Harness(gateway, config, plan, frame, MissionClock(t0, scale), can, zenoh_port,
                              zenoh_port.subscribe(STATUS_KEY), auv, usv)
        finally:
            await gateway.stop()
            for task in vehicles:
                task.cancel()
            await asyncio.gather(*vehicles, return_exceptions=True)
