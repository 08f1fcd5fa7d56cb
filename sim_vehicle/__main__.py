"""``python -m sim_vehicle --config sim_auv.json --t0 T0 --scale S``: the simulated AUV.

Prints one JSON line ``{"ready": true, "mavlink_port": N}`` on stdout once
its links are up (the launcher's readiness signal), runs until SIGINT or
SIGTERM, then prints ``{"summary": {...}}`` and exits 0.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gateway.links.can_port import CanConfig, CanPort
from gateway.links.clock import MissionClock
from gateway.links.mavlink_link import MavlinkLink
from gateway.links.process import ready_line, run_until_signalled
from gateway.links.zenoh_port import ZenohConfig, ZenohPort
from protocols import can_frames, payloads
from protocols.acoustic import BEACON_TX_ALL, BeaconTx, usbl_ping_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, MavMessage, mavlink
from protocols.telemetry import Truth, truth_key
from sim_vehicle.autopilot import MavlinkVehicle
from sim_vehicle.dynamics import Body, line_of_sight_heading
from sim_vehicle.sensors import SensorConfig, Sensors
from sim_vehicle.usbl_receiver import UsblConfig, UsblReceiver

log = logging.getLogger("sim_vehicle")

PHYSICS_HZ = 20.0
TRUTH_HZ = 2.0


@dataclass(frozen=True)
class AuvSimConfig:
    vehicle_id: str
    system_id: int
    mavlink_url: str
    zenoh: ZenohConfig
    can: CanConfig
    origin: tuple[float, float]
    start: tuple[float, float]
    start_heading_deg: float
    depth_m: float
    speed_mps: float
    max_turn_rate_dps: float
    lookahead_m: float
    sensors: SensorConfig
    usbl: UsblConfig
    seed: int
    initial_position_sigma_m: float = 0.0
    initial_heading_sigma_deg: float = 0.0

    @classmethod
    def read(cls, path: Path) -> AuvSimConfig:
        d = json.loads(Path(path).read_text())
        return cls(
            vehicle_id=d["vehicle_id"], system_id=int(d["system_id"]), mavlink_url=d["mavlink_url"],
            zenoh=ZenohConfig.from_dict(d["zenoh"]), can=CanConfig.from_dict(d["can"]),
            origin=tuple(d["origin"]), start=tuple(d["start"]), start_heading_deg=d["start_heading_deg"],
            depth_m=d["depth_m"], speed_mps=d["speed_mps"], max_turn_rate_dps=d["max_turn_rate_dps"],
            lookahead_m=d["lookahead_m"], sensors=SensorConfig(**d["sensors"]),
            usbl=UsblConfig(**d["usbl"]), seed=int(d["seed"]),
            initial_position_sigma_m=d.get("initial_position_sigma_m", 0.0),
            initial_heading_sigma_deg=d.get("initial_heading_sigma_deg", 0.0),
        )


class AuvSim:
    def __init__(self, config: AuvSimConfig, clock: MissionClock) -> None:
        self.c = config
        self.clock = clock
        # Independent streams, so that the sensors' errors do not depend on which beacons
        # were heard: runs with and without beacons share the same sensor noise.
        self.rng = np.random.default_rng(config.seed)
        self.frame = LocalFrame(*config.origin)
        # The launch fix is not perfect: truth starts off the nominal pose.
        e = self.rng.standard_normal(3)
        self.body = Body(config.start[0] + config.initial_position_sigma_m * e[0],
                         config.start[1] + config.initial_position_sigma_m * e[1],
                         math.radians(config.start_heading_deg + config.initial_heading_sigma_deg * e[2]))
        self.sensors = Sensors(config.sensors, config.seed + 1)
        self.usbl = UsblReceiver(config.usbl, config.seed + 2)
        # The autopilot's own position: the last navigation feed, carried forward
        # by the distance run since (its short-term dead reckoning).
        self.nav_xy: tuple[float, float] | None = None
        self._nav_offset = (0.0, 0.0)
        self.nav_feeds = 0
        self.beacons: dict[int, tuple[float, float, float]] = {}
        self.pings_published = 0

    def autopilot_position(self) -> tuple[float, float]:
        if self.nav_xy is None:
            return (self.c.start[0], self.c.start[1])
        return (self.body.x + self._nav_offset[0], self.body.y + self._nav_offset[1])

    def on_message(self, msg: MavMessage) -> None:
        if msg.get_type() == "GPS_INPUT":
            north, east = self.frame.to_local(msg.lat / 1e7, msg.lon / 1e7)
            # offset between what the feed says and where the vehicle truly is
            self._nav_offset = (north - self.body.x, east - self.body.y)
            self.nav_xy = (north, east)
            self.nav_feeds += 1

    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        codec = MavlinkCodec(self.c.system_id, 1)
        async with (MavlinkLink(self.c.mavlink_url, codec) as link,
                    ZenohPort(self.c.zenoh) as zenoh_port,
                    CanPort(self.c.can) as can_port):
            vehicle = MavlinkVehicle(link, mavlink.MAV_TYPE_SUBMARINE, self.frame, on_message=self.on_message)
            beacon_sub = zenoh_port.subscribe(BEACON_TX_ALL)
            ready_line(mavlink_port=link.local_port)
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(vehicle.run(), name="mavlink-vehicle"),
                    tg.create_task(self._physics(vehicle, can_port, zenoh_port), name="physics"),
                    tg.create_task(self._listen(beacon_sub, zenoh_port), name="usbl"),
                ]
                await stop.wait()
                for t in tasks:
                    t.cancel()
            return {
                "usbl_heard": self.usbl.heard, "usbl_out_of_range": self.usbl.out_of_range,
                "usbl_pings_published": self.pings_published,
                "acoustic_transmissions": self.usbl.transmissions, "nav_feeds": self.nav_feeds,
                "can_frames_sent": can_port.sent, "mission_completed": vehicle.completed,
                "compass_bias_deg": math.degrees(self.sensors.compass_bias),
            }

    async def _physics(self, vehicle: MavlinkVehicle, can_port: CanPort, zenoh_port: ZenohPort) -> None:
        dt = 1.0 / PHYSICS_HZ
        s = self.c.sensors
        next_imu = next_dvl = next_depth = next_truth = 0.0
        # on a grid of absolute mission time, so that runs sample their sensors at the same instants
        t = math.ceil(self.clock.now() / dt) * dt
        while True:
            await self.clock.sleep_until(t)
            pos = self.autopilot_position()
            vehicle.advance(pos)
            target = vehicle.target()
            heading = None
            if target is not None:
                heading = line_of_sight_heading(pos, vehicle.previous_xy(), (target.x, target.y),
                                                self.c.lookahead_m)
            self.body.step(dt, heading, self.c.speed_mps, math.radians(self.c.max_turn_rate_dps))
            if t >= next_imu:
                can_port.send(*can_frames.encode(self.sensors.imu_rate(t, self.body.yaw_rate)))
                can_port.send(*can_frames.encode(self.sensors.compass(t, self.body.theta)))
                next_imu = t + 1.0 / s.imu_rate_hz
            if t >= next_dvl:
                can_port.send(*can_frames.encode(self.sensors.dvl(t, self.body.speed)))
                next_dvl = t + 1.0 / s.dvl_rate_hz
            if t >= next_depth:
                can_port.send(*can_frames.encode(self.sensors.depth(t, self.c.depth_m)))
                next_depth = t + 1.0
            if t >= next_truth:
                zenoh_port.put(truth_key(self.c.vehicle_id), payloads.encode(Truth(
                    t, self.body.x, self.body.y, self.c.depth_m, self.body.theta, self.body.speed,
                    self.sensors.compass_bias)))
                next_truth = t + 1.0 / TRUTH_HZ
            t += dt

    async def _listen(self, beacon_sub: Any, zenoh_port: ZenohPort) -> None:
        key = usbl_ping_key(self.c.vehicle_id)
        async for _, payload in beacon_sub:
            try:
                tx = payloads.decode(payload, BeaconTx)
            except payloads.PayloadError as exc:
                log.warning("ignoring beacon transmission: %s", exc)
                continue
            north, east = self.frame.to_local(tx.lat, tx.lon)
            ping = self.usbl.hear(tx, (north, east, tx.depth),
                                  (self.body.x, self.body.y, self.c.depth_m, self.body.theta))
            if ping is None:
                continue
            true_arrival = tx.tx_time + math.dist((north, east, tx.depth),
                                                  (self.body.x, self.body.y, self.c.depth_m)) / self.c.usbl.sound_speed
            await self.clock.sleep_until(true_arrival + self.c.usbl.latency_s)
            zenoh_port.put(key, payloads.encode(ping))
            self.pings_published += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim_vehicle", description=__doc__)
    parser.add_argument("--config", type=Path, required=True)
    parser.add_argument("--t0", type=float, required=True, help="mission epoch, wall-clock seconds")
    parser.add_argument("--scale", type=float, default=1.0, help="mission seconds per wall second")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s sim_vehicle %(levelname)s %(message)s")
    sim = AuvSim(AuvSimConfig.read(args.config), MissionClock(args.t0, args.scale))
    return run_until_signalled(sim.run)


if __name__ == "__main__":
    sys.exit(main())
