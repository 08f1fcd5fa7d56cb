"""``python -m sim_usv --config sim_usv.toml --t0 T0 --scale S``: the simulated USV.

A boat that ArduPilot Rover's clients accept (MAVLink on ``mavlink_url``).
It follows its uploaded route on its own GNSS (truth), and at every
MAV_CMD_DO_GRIPPER release (param1 = beacon slot, param2 = 0) deploys a
beacon on the seabed below it, announces it on
``usv/{vehicle_id}/beacon/deployed`` and from then on lets it transmit once
a second on ``acoustic/beacon/{id}/tx`` (Zenoh).

The configuration file (TOML; every field but the four marked required has
the default shown):

    version = 1                            # required
    mavlink_url = "udpin:127.0.0.1:14560"  # required
    origin = [43.2, 5.3]                   # required: lat, lon of the local frame's origin
    water_depth_m = 60.0                   # required: beacons rest on the seabed
    vehicle_id = "usv1"
    system_id = 2
    start = [0.0, 0.0]                     # north, east metres about the origin
    speed_mps = 4.0
    max_turn_rate_dps = 10.0
    lookahead_m = 40.0
    beacon_slots = 8                       # release slots 1..beacon_slots
    key_file = ""                          # MAVLink 2 signing key (64 hex digits); empty: unsigned
    [zenoh]                                # also [zenoh.tls], [zenoh.auth], [zenoh.access]: README, "Security"
    listen = []
    connect = ["tcp/127.0.0.1:7447"]

Readiness and summary lines as sim_vehicle; a bad file exits 2 with one
line naming the field.
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from links.clock import Clock, ClockConfig, MissionClock, open_clock, ticks
from links.mavlink_link import MavlinkLink, UdpUrl
from links.process import ready_line, simulator_main
from links.security import read_signing_key
from links.zenoh_port import ZenohConfig, ZenohPort
from protocols import payloads
from protocols.acoustic import BeaconDeployed, BeaconTx, beacon_deployed_key, beacon_tx_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, MavlinkSigning, mavlink
from protocols.mission import MissionItem
from protocols.settings import Reader, read_toml
from protocols.telemetry import Truth, truth_key
from sim_vehicle.autopilot import MavlinkVehicle
from sim_vehicle.dynamics import Body, line_of_sight_heading

log = logging.getLogger("sim_usv")

CONFIG_VERSION = 1
PHYSICS_HZ = 10.0
PING_PERIOD_S = 1.0


@dataclass(frozen=True)
class UsvSimConfig:
    vehicle_id: str
    system_id: int
    mavlink_url: str
    zenoh: ZenohConfig
    origin: tuple[float, float]
    start: tuple[float, float]
    speed_mps: float
    max_turn_rate_dps: float
    lookahead_m: float
    water_depth_m: float
    beacon_slots: int
    signing: MavlinkSigning | None = None  # key_file: sign, and refuse unsigned or wrongly signed commands

    @classmethod
    def read(cls, path: Path) -> UsvSimConfig:
        r = Reader(read_toml(path, "sim_usv config"), f"sim_usv config {path}")
        r.require_version(CONFIG_VERSION, "this simulator")
        config = cls(
            vehicle_id=r.text("vehicle_id", "usv1"), system_id=r.integer("system_id", 2, lo=1, hi=255),
            mavlink_url=UdpUrl.read(r, "mavlink_url"),
            zenoh=ZenohConfig.read(r.table("zenoh", required=False), Path(path).parent),
            origin=r.pair("origin", what="[lat, lon] in degrees"),
            start=r.pair("start", (0.0, 0.0), what="[north, east] in metres"),
            speed_mps=r.number("speed_mps", 4.0, lo=0.0, hi=20.0, lo_open=True),
            max_turn_rate_dps=r.number("max_turn_rate_dps", 10.0, lo=0.0, hi=180.0, lo_open=True),
            lookahead_m=r.number("lookahead_m", 40.0, lo=0.0, hi=1000.0, lo_open=True),
            water_depth_m=r.number("water_depth_m", lo=0.0, hi=11000.0, lo_open=True),
            beacon_slots=r.integer("beacon_slots", 8, lo=1, hi=255),
            signing=read_signing_key(r, "key_file", Path(path).parent),
        )
        r.check_unknown()
        return config


class UsvSim:
    def __init__(self, config: UsvSimConfig, clock_config: ClockConfig) -> None:
        self.c = config
        self.clock_config = clock_config
        self.clock: Clock = MissionClock(clock_config.t0, clock_config.scale)
        self._t = 0.0  # the physics' mission time: what the vehicle's actions happen at
        self.frame = LocalFrame(*config.origin)
        self.body = Body(config.start[0], config.start[1], 0.0)
        self.deployed: dict[int, BeaconDeployed] = {}
        self.pings = 0
        self.rejected_releases = 0
        self._zenoh: ZenohPort | None = None
        self._tg: asyncio.TaskGroup | None = None
        self._beacon_tasks: list[asyncio.Task[None]] = []

    def on_action(self, item: MissionItem) -> None:
        if item.command != mavlink.MAV_CMD_DO_GRIPPER:
            return
        slot = int(item.param1)
        released = int(item.param2) == mavlink.GRIPPER_ACTION_RELEASE
        if not released or not 1 <= slot <= self.c.beacon_slots or slot in self.deployed:
            self.rejected_releases += 1
            log.warning("ignoring gripper command slot=%s action=%s", item.param1, item.param2)
            return
        lat, lon = self.frame.to_geo(self.body.x, self.body.y)
        event = BeaconDeployed(slot, lat, lon, self.c.water_depth_m, self._t)
        self.deployed[slot] = event
        assert self._zenoh is not None and self._tg is not None
        self._zenoh.put(beacon_deployed_key(self.c.vehicle_id), payloads.encode(event))
        self._beacon_tasks.append(self._tg.create_task(self._beacon(event), name=f"beacon-{slot}"))
        log.info("beacon %d deployed at (%.1f, %.1f)", slot, self.body.x, self.body.y)

    async def _beacon(self, b: BeaconDeployed) -> None:
        assert self._zenoh is not None
        key = beacon_tx_key(b.beacon_id)
        seq = 0
        async for t in ticks(self.clock, PING_PERIOD_S, start=math.ceil(b.time)):
            self._zenoh.put(key, payloads.encode(BeaconTx(b.beacon_id, b.lat, b.lon, b.depth, t, seq)))
            seq = (seq + 1) % 65536
            self.pings += 1

    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        codec = MavlinkCodec(self.c.system_id, 1, signing=self.c.signing)
        async with (MavlinkLink(self.c.mavlink_url, codec) as link, ZenohPort(self.c.zenoh) as zenoh_port,
                    open_clock(self.clock_config, zenoh_port) as clock):
            self._zenoh, self.clock = zenoh_port, clock
            vehicle = MavlinkVehicle(link, mavlink.MAV_TYPE_SURFACE_BOAT, self.frame, on_action=self.on_action)
            ready_line(mavlink_port=link.local_port)
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                main = [tg.create_task(vehicle.run(), name="mavlink-vehicle"),
                        tg.create_task(self._physics(vehicle, zenoh_port), name="physics")]
                await stop.wait()
                for task in main + self._beacon_tasks:
                    task.cancel()
            return {"beacons_deployed": len(self.deployed), "beacon_transmissions": self.pings,
                    "mission_completed": vehicle.completed, "rejected_releases": self.rejected_releases,
                    "clock": clock.stats(), "signing": link.signing_stats()}

    async def _physics(self, vehicle: MavlinkVehicle, zenoh_port: ZenohPort) -> None:
        dt = 1.0 / PHYSICS_HZ
        t = math.ceil(self.clock.now() / dt) * dt  # on a grid of mission time, like the AUV's
        next_truth = t
        while True:
            await self.clock.sleep_until(t)
            self._t = t
            pos = (self.body.x, self.body.y)  # GNSS: the USV knows where it is
            vehicle.advance(pos)
            target = vehicle.target()
            heading = None if target is None else line_of_sight_heading(
                pos, vehicle.previous_xy(), (target.x, target.y), self.c.lookahead_m)
            self.body.step(dt, heading, self.c.speed_mps, math.radians(self.c.max_turn_rate_dps))
            if t >= next_truth:
                zenoh_port.put(truth_key(self.c.vehicle_id), payloads.encode(
                    Truth(t, self.body.x, self.body.y, 0.0, self.body.theta, self.body.speed, 0.0)))
                next_truth = t + 1.0
            t += dt


def main(argv: list[str] | None = None) -> int:
    return simulator_main("sim_usv", __doc__, UsvSimConfig.read, lambda config, clock: UsvSim(config, clock).run, argv)


if __name__ == "__main__":
    sys.exit(main())
