"""``python -m sim_vehicle --config sim_auv.toml --t0 T0 --scale S``: the simulated AUV.

A vehicle that ArduSub's clients accept (MAVLink on ``mavlink_url``: point
QGroundControl or MAVSDK at it), with truth dynamics steered on the
navigation feed it receives (GPS_INPUT), its DVL, IMU and depth sensor on the
CAN bus (``[can]``, frames of ``protocols/auv_nav.dbc``) and a passive USBL
receiver that hears the beacons on Zenoh (``[zenoh]``) and publishes
``auv/{vehicle_id}/usbl/ping``. ``--t0`` is the mission epoch (wall-clock
seconds) and ``--scale`` the mission seconds per wall second, the same for
every process of a run.

The configuration file (TOML; every field but the four marked required has
the default shown):

    version = 1                            # required
    mavlink_url = "udpin:127.0.0.1:14550"  # required: where it listens for a GCS
    origin = [43.2, 5.3]                   # required: lat, lon of the local frame's origin
    depth_m = 30.0                         # required: depth the AUV holds
    vehicle_id = "auv1"
    system_id = 1
    start = [0.0, 0.0]                     # north, east metres about the origin
    start_heading_deg = 0.0
    speed_mps = 2.0
    max_turn_rate_dps = 6.0
    lookahead_m = 25.0
    seed = 0                               # every sensor error is drawn from it
    initial_position_sigma_m = 0.0         # the launch fix's error
    initial_heading_sigma_deg = 0.0
    key_file = ""                          # MAVLink 2 signing key (64 hex digits); empty: unsigned
    [zenoh]                                # also [zenoh.tls], [zenoh.auth], [zenoh.access]: README, "Security"
    listen = []
    connect = ["tcp/127.0.0.1:7447"]       # the gateway's endpoint
    [can]                                  # any python-can interface
    interface = "udp_multicast"            # needs `auvgw netns`; or "socketcan" with channel "vcan0"
    channel = "239.74.163.2"
    [sensors]                              # error terms: protocols.sensor_grades.SensorGrades
    dvl_sigma_mps = 0.02
    [usbl]                                 # eq. 9's budget: sim_vehicle.usbl_receiver.UsblConfig
    d_max_m = 120.0                        # required
    [devices]                              # how each sensor reaches the gateway
    dvl = "can"                            # or "a50": a Water Linked A50 TCP server on 127.0.0.1
    dvl_port = 0                           # its port (0: the OS chooses); ready once a driver connected
    usbl = "zenoh"                         # or "s2c": an EvoLogics S2C USBL's AT interface on 127.0.0.1
    usbl_port = 0                          # as dvl_port

With ``dvl = "a50"`` the DVL's pings go out as A50 velocity reports (time of
validity: the mission epoch plus the sample's mission time, in Unix
microseconds) and ``auvgw driver dvl-a50 --epoch T0 --period-ms 1000/rate``
puts them on CAN, counted exactly as the simulator would have. With
``usbl = "s2c"`` each ping heard goes out as the modem's RECVIM and
USBLANGLES lines, and ``auvgw driver usbl-evologics`` publishes it on Zenoh.

Prints one JSON line ``{"ready": true, "mavlink_port": N}`` on stdout once
its links are up (the launcher's readiness signal), runs until SIGINT or
SIGTERM, then prints ``{"summary": {...}}`` and exits 0. A bad file exits 2
with one line naming the field.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import sys
from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from links.can_port import CanConfig, CanPort
from links.clock import Clock, ClockConfig, MissionClock, open_clock
from links.mavlink_link import MavlinkLink, UdpUrl
from links.process import ready_line, simulator_main
from links.security import read_signing_key
from links.zenoh_port import ZenohConfig, ZenohPort
from protocols import can_frames, payloads
from protocols.acoustic import BEACON_TX_ALL, BeaconTx, usbl_ping_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, MavlinkSigning, MavMessage, mavlink
from protocols.sensor_grades import SENSOR_LIMITS, SensorGrades
from protocols.settings import Limits, Reader, read_toml
from protocols.telemetry import Truth, truth_key
from sim_vehicle.a50_emulator import A50Emulator
from sim_vehicle.autopilot import MavlinkVehicle
from sim_vehicle.dynamics import Body, TruthHistory, line_of_sight_heading
from sim_vehicle.s2c_emulator import S2cEmulator
from sim_vehicle.sensors import DEPTH_RATE_HZ, Sensors
from sim_vehicle.usbl_receiver import UsblConfig, UsblReceiver

log = logging.getLogger("sim_vehicle")

PHYSICS_HZ = 20.0
TRUTH_HZ = 2.0
HISTORY_S = 120.0  # of truth kept: a navigation feed or a beacon's wave is never older than that
# A feed valid further ahead of the physics than this is refused: no lag explains it (a wrong clock,
# a corrupt stamp), and the feeds after it would wait behind it for ever.
MAX_FEED_AHEAD_S = 120.0


CONFIG_VERSION = 1
USBL_LIMITS: Limits = {
    "d_max_m": (0.0, 20000.0, True), "sound_speed": (1300.0, 1700.0, False), "latency_s": (0.0, 60.0, False),
    "random_to_constant": (0.0, 10.0, False),
    **{name: (0.0, 1.0, False) for name in ("rel_sound_speed_error", "timing_error_s", "rel_phase_error",
                                             "angle_floor_rad")},
}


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
    sensors: SensorGrades
    usbl: UsblConfig
    seed: int
    initial_position_sigma_m: float = 0.0
    initial_heading_sigma_deg: float = 0.0
    signing: MavlinkSigning | None = None  # key_file: sign, and refuse unsigned or wrongly signed commands
    dvl_device: str = "can"  # [devices] dvl: "can" (frames on the bus) or "a50" (an A50 TCP server)
    dvl_port: int = 0
    usbl_device: str = "zenoh"  # [devices] usbl: "zenoh" (pings published) or "s2c" (an S2C modem's TCP interface)
    usbl_port: int = 0

    @classmethod
    def read(cls, path: Path) -> AuvSimConfig:
        r = Reader(read_toml(path, "sim_vehicle config"), f"sim_vehicle config {path}")
        r.require_version(CONFIG_VERSION, "this simulator")
        config = cls(
            vehicle_id=r.text("vehicle_id", "auv1"), system_id=r.integer("system_id", 1, lo=1, hi=255),
            mavlink_url=UdpUrl.read(r, "mavlink_url"),
            zenoh=ZenohConfig.read(r.table("zenoh", required=False), Path(path).parent),
            can=CanConfig.read(r.table("can", required=False)),
            origin=r.pair("origin", what="[lat, lon] in degrees"),
            start=r.pair("start", (0.0, 0.0), what="[north, east] in metres"),
            start_heading_deg=r.number("start_heading_deg", 0.0, lo=-360.0, hi=360.0),
            depth_m=r.number("depth_m", lo=0.0, hi=6000.0),
            speed_mps=r.number("speed_mps", 2.0, lo=0.0, hi=10.0, lo_open=True),
            max_turn_rate_dps=r.number("max_turn_rate_dps", 6.0, lo=0.0, hi=90.0, lo_open=True),
            lookahead_m=r.number("lookahead_m", 25.0, lo=0.0, hi=1000.0, lo_open=True),
            sensors=r.table("sensors", required=False).dataclass(SensorGrades, SENSOR_LIMITS),
            usbl=r.table("usbl").dataclass(UsblConfig, USBL_LIMITS),
            seed=r.integer("seed", 0, lo=0),
            initial_position_sigma_m=r.number("initial_position_sigma_m", 0.0, lo=0.0, hi=1000.0),
            initial_heading_sigma_deg=r.number("initial_heading_sigma_deg", 0.0, lo=0.0, hi=180.0),
            signing=read_signing_key(r, "key_file", Path(path).parent),
            **_devices(r.table("devices", required=False)),
        )
        r.check_unknown()
        return config


def _devices(t: Reader) -> dict[str, Any]:
    out = {"dvl_device": t.text("dvl", "can", choices=("can", "a50")),
           "dvl_port": t.integer("dvl_port", 0, lo=0, hi=65535),
           "usbl_device": t.text("usbl", "zenoh", choices=("zenoh", "s2c")),
           "usbl_port": t.integer("usbl_port", 0, lo=0, hi=65535)}
    t.check_unknown()
    return out


class AuvSim:
    def __init__(self, config: AuvSimConfig, clock_config: ClockConfig) -> None:
        self.c = config
        self.clock_config = clock_config
        self.clock: Clock = MissionClock(clock_config.t0, clock_config.scale)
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
        self.history = TruthHistory(HISTORY_S)
        # Feeds valid after the newest true pose, until the physics gets there (time, north, east):
        # a process behind the others (load, or lockstep's window) cannot know their error yet.
        self._early_feeds: deque[tuple[float, float, float]] = deque()
        self.nav_feeds_refused = 0
        self._stepped = asyncio.Event()  # pulsed each physics step
        # What the body turned since the gyro's last sample, and when that was (physics time)
        self._turned = 0.0
        self._gyro_t: float | None = None
        self.nav_feeds = 0
        self.beacons: dict[int, tuple[float, float, float]] = {}
        self.pings_published = 0
        self.a50: A50Emulator | None = None
        self.s2c: S2cEmulator | None = None

    def autopilot_position(self) -> tuple[float, float]:
        if self.nav_xy is None:
            return (self.c.start[0], self.c.start[1])
        return (self.body.x + self._nav_offset[0], self.body.y + self._nav_offset[1])

    def on_message(self, msg: MavMessage) -> None:
        if msg.get_type() == "GPS_INPUT":
            north, east = self.frame.to_local(msg.lat / 1e7, msg.lon / 1e7)
            self.nav_feeds += 1
            t = msg.time_usec / 1e6
            newest = self.history.newest if math.isfinite(self.history.newest) else self.clock.now()
            if t > newest + MAX_FEED_AHEAD_S:
                self.nav_feeds_refused += 1
                log.warning("navigation feed refused: valid at %.1f s, %.0f s ahead of the vehicle's time",
                            t, t - newest)
                return
            if t <= self.history.newest and not self._early_feeds:  # none before it still waits
                self._take_feed(t, north, east)
            else:
                self._early_feeds.append((t, north, east))

    def _take_feed(self, t: float, north: float, east: float) -> None:
        """The feed's error, what it says against where the vehicle truly was at its time of validity
        ``t`` (however late it arrived), carried from now on."""
        x, y, _ = self.history.at(t, (self.body.x, self.body.y, self.body.theta))
        self._nav_offset = (north - x, east - y)
        self.nav_xy = (north, east)

    def _advance_body(self, t: float, dt: float, heading: float | None) -> None:
        """One physics step, to ``t``: the body turned toward ``heading`` and moved, its turn kept for
        the gyro, its pose recorded."""
        self.body.step(dt, heading, self.c.speed_mps, math.radians(self.c.max_turn_rate_dps))
        self._turned += self.body.yaw_rate * dt
        self._record(t)

    def _record(self, t: float) -> None:
        """The body's pose as the truth at ``t``: kept, the feeds that waited for it taken, the tasks
        that did woken."""
        self.history.append(t, self.body.x, self.body.y, self.body.theta)
        while self._early_feeds and self._early_feeds[0][0] <= t:
            self._take_feed(*self._early_feeds.popleft())
        self._stepped.set()
        self._stepped.clear()

    def _mean_yaw_rate(self) -> float:
        """The body's mean yaw rate since the gyro's last sample: a rate gyro integrates over its
        sample interval. Read alone, the rate of the last physics step (at half the physics rate)
        counted every other step's turn twice and lost the rest; steering that changes between
        samples (a new navigation feed each second) then made the gyro's heading drift from the
        compass's, and the filter took the drift for compass bias: the demo's RMSE went from 8 to
        20 m when the autopilot took each feed a second later, and its 8 m before was the same
        aliasing, leaning the lucky way."""
        now = self.history.newest
        elapsed = now - self._gyro_t if self._gyro_t is not None else 0.0
        rate = self._turned / elapsed if elapsed > 0.0 else self.body.yaw_rate
        self._turned, self._gyro_t = 0.0, now
        return rate

    async def _truth_at(self, t: float) -> tuple[float, float, float]:
        """The true pose at ``t``, once the physics has got there (a task that asks ahead of it waits)."""
        while self.history.newest < t:
            await self._stepped.wait()
        return self.history.at(t, (self.body.x, self.body.y, self.body.theta))

    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        codec = MavlinkCodec(self.c.system_id, 1, signing=self.c.signing)
        async with (MavlinkLink(self.c.mavlink_url, codec) as link,
                    ZenohPort(self.c.zenoh) as zenoh_port,
                    open_clock(self.clock_config, zenoh_port) as clock,
                    CanPort(self.c.can) as can_port,
                    A50Emulator(self.c.dvl_port) if self.c.dvl_device == "a50" else _no_device() as a50,
                    S2cEmulator(self.c.usbl_port) if self.c.usbl_device == "s2c" else _no_device() as s2c):
            self.clock = clock
            self.a50, self.s2c = a50, s2c
            vehicle = MavlinkVehicle(link, mavlink.MAV_TYPE_SUBMARINE, self.frame, on_message=self.on_message)
            beacon_sub = zenoh_port.subscribe(BEACON_TX_ALL)
            if a50 is not None:  # its pings must reach a driver from the first: ready once one connected
                log.info("DVL as an A50 on 127.0.0.1:%d: waiting for its driver", a50.port)
                await a50.wait_clients(1)
            if s2c is not None:
                log.info("USBL as an S2C modem on 127.0.0.1:%d: waiting for its driver", s2c.port)
                await s2c.wait_clients(1)
            ready_line(mavlink_port=link.local_port, **({"dvl_a50_port": a50.port} if a50 else {}),
                       **({"usbl_s2c_port": s2c.port} if s2c else {}))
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
                "nav_feeds_refused": self.nav_feeds_refused,
                "can_frames_sent": can_port.sent, "mission_completed": vehicle.completed,
                "compass_bias_deg": math.degrees(self.sensors.compass_bias),
                "can_send_errors": can_port.send_errors, "clock": clock.stats(),
                "signing": link.signing_stats(),
                **({"dvl_a50_reports": a50.sent, "dvl_a50_clients_dropped": a50.clients_dropped} if a50 else {}),
            }

    async def _physics(self, vehicle: MavlinkVehicle, can_port: CanPort, zenoh_port: ZenohPort) -> None:
        dt = 1.0 / PHYSICS_HZ
        s = self.c.sensors
        # Steps and samples on integer grids of absolute mission time (never accumulated floats),
        # so that every run samples its sensors at the same instants and each sample's counter
        # is exactly its time of validity times the sensor's rate.
        n = math.ceil(self.clock.now() / dt - 1e-9)
        rates = {"imu": s.imu_rate_hz, "dvl": s.dvl_rate_hz, "depth": DEPTH_RATE_HZ, "truth": TRUTH_HZ}
        due = {name: math.ceil(n * dt * rate - 1e-9) for name, rate in rates.items()}
        while True:
            t = n * dt
            await self.clock.sleep_until(t)
            pos = self.autopilot_position()
            vehicle.advance(pos)
            target = vehicle.target()
            heading = None
            if target is not None:
                heading = line_of_sight_heading(pos, vehicle.previous_xy(), (target.x, target.y),
                                                self.c.lookahead_m)
            self._advance_body(t, dt, heading)
            for name, rate in rates.items():
                while due[name] / rate <= t + 1e-9:
                    self._sample(name, due[name] / rate, can_port, zenoh_port)
                    due[name] += 1
            n += 1

    def _sample(self, name: str, t: float, can_port: CanPort, zenoh_port: ZenohPort) -> None:
        """One sample of a sensor (or of truth) valid at ``t``, from the body's current state."""
        b = self.body
        if name == "imu":
            can_port.send(*can_frames.encode(self.sensors.imu_rate(t, self._mean_yaw_rate())))
            can_port.send(*can_frames.encode(self.sensors.compass(t, b.theta)))
        elif name == "dvl":
            velocity, status = self.sensors.dvl(t, b.speed)
            if self.a50 is not None:  # the real driver puts it on CAN
                self.a50.send_ping(velocity, status, round((self.clock_config.t0 + t) * 1e6))
            else:
                for frame in (velocity, status):
                    can_port.send(*can_frames.encode(frame))
        elif name == "depth":
            can_port.send(*can_frames.encode(self.sensors.depth(t, self.c.depth_m)))
        else:
            zenoh_port.put(truth_key(self.c.vehicle_id), payloads.encode(Truth(
                t, b.x, b.y, self.c.depth_m, b.theta, b.speed, self.sensors.compass_bias)))

    async def _listen(self, beacon_sub: Any, zenoh_port: ZenohPort) -> None:
        key = usbl_ping_key(self.c.vehicle_id)
        async for _, payload in beacon_sub:
            try:
                tx = payloads.decode(payload, BeaconTx)
            except payloads.PayloadError as exc:
                log.warning("ignoring beacon transmission: %s", exc)
                continue
            north, east = self.frame.to_local(tx.lat, tx.lon)
            beacon = (north, east, tx.depth)
            # Heard where the AUV truly was when the wave reached it: not where it is now, nor the
            # newest pose when the transmission is ahead of the physics (then the pose depended on
            # how far behind the machine's load had left it).
            x, y, _ = await self._truth_at(tx.tx_time)
            arrival = tx.tx_time + math.dist(beacon, (x, y, self.c.depth_m)) / self.c.usbl.sound_speed
            x, y, theta = await self._truth_at(arrival)
            arrival = tx.tx_time + math.dist(beacon, (x, y, self.c.depth_m)) / self.c.usbl.sound_speed
            ping = self.usbl.hear(tx, beacon, (x, y, self.c.depth_m, theta))
            if ping is None:
                continue
            await self.clock.sleep_until(arrival + self.c.usbl.latency_s)
            if self.s2c is not None:  # the real driver publishes it
                self.s2c.send_ping(ping, seq=tx.seq)
            else:
                zenoh_port.put(key, payloads.encode(ping))
            self.pings_published += 1


@contextlib.asynccontextmanager
async def _no_device() -> AsyncIterator[None]:
    yield None


def main(argv: list[str] | None = None) -> int:
    return simulator_main("sim_vehicle", __doc__, AuvSimConfig.read,
                          lambda config, clock: AuvSim(config, clock).run, argv)


if __name__ == "__main__":
    sys.exit(main())
