"""The gateway: one TaskGroup, links -> fusion -> missions.

On start it opens the CAN port, the Zenoh session and one MAVLink link per
vehicle; waits for both autopilots' heartbeats; uploads both missions (and
downloads them back to check they landed intact); starts the USV ahead of
the AUV by the plan's lead; and from the first sensor frame on fuses
DVL/IMU/compass frames and USBL pings, publishes the estimate on Zenoh and
feeds it to the AUV autopilot as GPS_INPUT. Each vehicle's mission is kept
by a ``gateway.vehicles.VehicleAgent`` (reboots, lost links, missions
changed behind its back); every link's health is watched
(``gateway.supervision``). A USBL ping is fused only from a beacon the plan
placed and the USV reported deployed, at the deployed position. Bad input
is rejected, counted and logged; nothing of it stops the service.
SIGINT/SIGTERM stop it cleanly with its summary written.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import can

from gateway.config import GatewayConfig, mavlink_codec
from gateway.nav.filter import NavState
from gateway.navigation import Navigation, RawFrame
from gateway.planning.export import geojson
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.plan import Plan
from gateway.recording.flight_log import (
    BEACONS_MAP,
    PLAN_MAP,
    RECORDING_FORMAT,
    USV_FIX,
    FlightLog,
    LogRecords,
    Sink,
    beacons_geojson,
)
from gateway.recording.live_view import LiveView, open_live_view
from gateway.recording.recorder import McapRecorder
from gateway.supervision import Alarms, LinkHealth, LinkLimits, LinkMonitor, MissionState
from gateway.vehicles import VehicleAgent
from links.can_port import CanPort
from links.clock import Clock, ClockConfig, MissionClock, open_clock
from links.mavlink_link import MavlinkLink
from links.process import ready_line, run_until_signalled
from links.vehicle_client import VehicleClient, heartbeat_message
from links.zenoh_port import Subscription, ZenohPort
from protocols import payloads
from protocols.acoustic import beacon_deployed_key, usbl_ping_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import AUTO_MODE, MavMessage, mavlink
from protocols.telemetry import STATUS_KEY, GatewayStatus, NavEstimate, nav_key

log = logging.getLogger("gateway")

GPS_INPUT_IGNORE = (mavlink.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ | mavlink.GPS_INPUT_IGNORE_FLAG_VEL_VERT
                    | mavlink.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY | mavlink.GPS_INPUT_IGNORE_FLAG_VDOP
                    | mavlink.GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY)
# Silence (wall seconds) after which a link is stale, then lost: autopilots beat at 1 Hz, the
# sensors send tens of frames a second, and a USBL is silent whenever no beacon is in range.
LINK_LIMITS = {"auv": LinkLimits(2.5, 4.0), "usv": LinkLimits(2.5, 4.0), "can": LinkLimits(1.0, 5.0),
               "usbl": LinkLimits(60.0, 600.0)}


class RejectLog:
    """Logs the first rejections of a kind in full, then one in every hundred."""

    def __init__(self, counters: Counter[str]) -> None:
        self.counters = counters

    def __call__(self, kind: str, reason: object) -> None:
        self.counters[kind] += 1
        n = self.counters[kind]
        if n <= 5 or n % 100 == 0:
            log.error("%s #%d: %s", kind, n, reason)


def recording_metadata(config: GatewayConfig, plan: Plan) -> dict[str, str]:
    """What a replay needs to run the input path as the gateway did (``gateway.recording.replay``)."""
    return {"format": RECORDING_FORMAT, "vehicle_id": config.vehicle_id, "plan": plan.to_json(),
            "navigation": json.dumps(config.navigation.to_dict())}


class StreamProgress:
    """How far in sensor time the gateway has every CAN input: what it reports as done in lockstep.

    A sensor behind a slower path (the DVL behind its driver) lags the others; reporting the
    latest frame of any sensor would let the simulation run on past frames still on their way,
    which then come late. So each sensor stream is done up to its latest time of validity plus
    one sample period (its next sample cannot be older), and the gateway up to the least of
    them. A stream silent for ``silent_s`` of wall time (a sensor failed, a driver died) stops
    counting, so that it cannot hold the run for ever; it counts again when it speaks.
    """

    def __init__(self, rate_hz: dict[str, float], silent_s: float = 2.0) -> None:
        self.period_s = {name: 1.0 / rate for name, rate in rate_hz.items()}
        self.silent_s = silent_s
        self._latest: dict[str, tuple[float, float]] = {}  # name -> (time of validity, wall time heard)

    def heard(self, name: str, t: float, wall: float) -> None:
        latest = self._latest.get(name)
        self._latest[name] = (t if latest is None else max(t, latest[0]), wall)

    def complete_until(self, wall: float) -> float:
        live = [t + self.period_s.get(name, 0.0) for name, (t, heard) in self._latest.items()
                if wall - heard <= self.silent_s]
        return min(live, default=math.inf)


class Gateway:
    def __init__(self, config: GatewayConfig, plan: Plan, clock_config: ClockConfig) -> None:
        self.config = config
        self.plan = plan
        self.clock_config = clock_config
        self.clock: Clock = MissionClock(clock_config.t0, clock_config.scale)
        self.frame = LocalFrame(*plan.origin)
        self.counters: Counter[str] = Counter()
        self.reject = RejectLog(self.counters)
        self.alarms = Alarms()
        self.nav = Navigation(plan, config.navigation, self.reject,
                              lambda kind, message: self.alarms.raise_(kind, message, self.clock.now()), self.counters)
        self._can_heard = -math.inf
        self.streams = StreamProgress(config.navigation.sensor_time.rate_hz)
        self.last_state: NavState | None = None
        self.monitors = {name: LinkMonitor(name, limits) for name, limits in LINK_LIMITS.items()}
        self.vehicles: dict[str, VehicleAgent] = {}
        self.recorder: McapRecorder | None = None
        self.live_view: LiveView | None = None
        self.flight = FlightLog([])
        self._can: CanPort | None = None
        self._zenoh: ZenohPort | None = None
        self._auv_link: MavlinkLink | None = None
        self._usv_link: MavlinkLink | None = None

    # -- lifecycle ------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        with contextlib.ExitStack() as outputs:
            sinks: list[Sink] = []
            if self.config.recording.enabled:
                self.recorder = outputs.enter_context(McapRecorder(self.config.recording,
                                                                   recording_metadata(self.config, self.plan)))
                sinks.append(self.recorder)
            if self.config.live_view.enabled:
                lv = self.config.live_view
                self.live_view = open_live_view(outputs, lv.host, lv.port, f"auvgw gateway {self.config.vehicle_id}")
                if self.live_view is not None:
                    sinks.append(self.live_view)
            self.flight = FlightLog(sinks)
            self.alarms.listeners.append(self.flight.alarm)
            records = LogRecords(self.flight, lambda: self.clock.now(), asyncio.get_running_loop())
            logging.getLogger().addHandler(records)
            try:
                summary = await self._run(stop)
            finally:
                logging.getLogger().removeHandler(records)
        if self.config.summary is not None:
            self.config.summary.write_text(json.dumps(summary, indent=1))
        return summary

    async def _run(self, stop: asyncio.Event) -> dict[str, Any]:
        c = self.config
        async with (CanPort(c.can) as can_port, ZenohPort(c.zenoh) as zenoh_port,
                    open_clock(self.clock_config, zenoh_port) as clock,
                    MavlinkLink(c.mavlink.auv_url, mavlink_codec(c, "auv")) as auv,
                    MavlinkLink(c.mavlink.usv_url, mavlink_codec(c, "usv")) as usv):
            self._can, self._zenoh, self._auv_link, self._usv_link = can_port, zenoh_port, auv, usv
            self.clock = clock
            for name, link in (("auv", auv), ("usv", usv)):
                link.taps.append(self._mavlink_tap(name))
            self.flight.geojson(PLAN_MAP, geojson(self.plan), clock.now())
            usbl_sub = zenoh_port.subscribe(usbl_ping_key(c.vehicle_id))
            deployed_sub = zenoh_port.subscribe(beacon_deployed_key(c.usv_id))
            for name, link, system, items, mav_type in (
                    ("usv", usv, c.mavlink.usv_system, usv_mission(self.plan), mavlink.MAV_TYPE_SURFACE_BOAT),
                    ("auv", auv, c.mavlink.auv_system, auv_mission(self.plan), mavlink.MAV_TYPE_SUBMARINE)):
                self.vehicles[name] = VehicleAgent(
                    name, link, VehicleClient(link, system, 1, name.upper()), items, AUTO_MODE[mav_type],
                    self.monitors[name], self.alarms, clock, self.reject, self.counters, c.upload_attempts)
            ready_line(zenoh=list(c.zenoh.listen), live_view=None if self.live_view is None else self.live_view.url,
                       recording=None if self.recorder is None else str(self.recorder.files[0]))
            log.info("gateway up: CAN %s/%s, Zenoh listen %s, AUV %s, USV %s", c.can.interface,
                     c.can.channel, list(c.zenoh.listen), c.mavlink.auv_url, c.mavlink.usv_url)
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(self._heartbeats(), name="heartbeats"),
                    tg.create_task(self._can_loop(can_port), name="can"),
                    tg.create_task(self._usbl_loop(usbl_sub), name="usbl"),
                    tg.create_task(self._deployed_loop(deployed_sub), name="beacons"),
                    tg.create_task(self._status_loop(), name="status"),
                    tg.create_task(self._liveness(), name="liveness"),
                    *(tg.create_task(v.listen(), name=f"{n}-listen") for n, v in self.vehicles.items()),
                    tg.create_task(self._supervise(), name="supervisor"),
                    tg.create_task(self._flush_recording(), name="recorder"),
                ]
                await stop.wait()
                log.info("stopping")
                for task in tasks:
                    task.cancel()
            self._publish_status()
            for link in (auv, usv):  # recorded and counted alike: nothing between this and the counts
                link.taps.clear()
            return self.summary()  # while the links are open: the kernel's counters go with them

    def summary(self) -> dict[str, Any]:
        counters = dict(self.counters)
        if self.nav.fusion is not None:
            counters.update(self.nav.fusion.counters)
        state = self.last_state
        return {
            "counters": counters,
            "mission": {name: v.mission.as_status() for name, v in self.vehicles.items()},
            "links": {**{n: m.as_status() for n, m in self.monitors.items()}, "counters": self._links()},
            "alarms": self.alarms.raised,
            "clock": self.clock.stats(),
            "recording": None if self.recorder is None else self.recorder.stats(),
            "live_view": None if self.live_view is None else self.live_view.url,
            "final_estimate": None if state is None else {
                "time": state.time, "x": state.x, "y": state.y, "theta": state.theta,
                "horizontal_sigma_m": state.horizontal_sigma},
        }

    # -- vehicles -----------------------------------------------------------------------
    async def _heartbeats(self) -> None:
        hb = heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)
        while True:
            for link in (self._auv_link, self._usv_link):
                assert link is not None
                link.send(hb)
            await asyncio.sleep(1.0)

    async def _supervise(self) -> None:
        """Find and load both vehicles, start them on the plan's schedule, then keep their missions."""
        auv, usv = self.vehicles["auv"], self.vehicles["usv"]
        # In lockstep, mission time waits while the vehicles are found and loaded: a slow
        # handshake must not let the vehicles' world run on without their missions.
        async with self.clock.holding():
            await asyncio.gather(auv.wait_heartbeat(), usv.wait_heartbeat())
            log.info("both autopilots heard")
            await usv.upload_until_done()
            await auv.upload_until_done()
        async with asyncio.TaskGroup() as tg:
            tg.create_task(usv.keep(), name="usv-keep")
            tg.create_task(auv.keep(), name="auv-keep")
            if self.config.start_vehicles:
                await self._start_both(auv, usv)

    async def _start_both(self, auv: VehicleAgent, usv: VehicleAgent) -> None:
        c = self.config
        if c.start_at_s is not None:
            await self.clock.sleep_until(c.start_at_s)
        t_usv = c.start_at_s if c.start_at_s is not None else self.clock.now()
        if len(usv.items) > 1:  # item 0 is home: a route of only home has nothing to fly
            async with self.clock.holding(t_usv):
                await usv.start()
            log.info("USV started at t=%.1f; AUV follows after %.0f s", t_usv, self.plan.auv_start_delay_s)
        t_auv = t_usv + self.plan.auv_start_delay_s
        await self.clock.sleep_until(t_auv)
        async with self.clock.holding(t_auv):
            await auv.start()
        log.info("AUV started at t=%.1f", t_auv)

    async def _liveness(self) -> None:
        while True:
            now = time.monotonic()
            for name, monitor in self.monitors.items():
                if monitor.poll(now) is LinkHealth.LOST and name == "usv":
                    self._usv_lost()
            await asyncio.sleep(0.25)

    def _usv_lost(self) -> None:
        missing = sorted(self.nav.planned_beacons - set(self.nav.deployed))
        if missing:
            self.alarms.raise_("usv_lost", f"USV lost before dropping beacon(s) {missing}: the AUV will get no "
                               "fix from them unless it comes back", self.clock.now())

    # -- fusion -----------------------------------------------------------------------
    async def _can_loop(self, port: CanPort) -> None:
        while True:
            msg = await port.receive()
            self.counters["can_frames"] += 1
            self._can_heard = self.clock.now()
            self.monitors["can"].hear(time.monotonic())
            self._take_frame(msg)

    def _take_frame(self, msg: can.Message) -> None:
        raw = RawFrame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame,
                       msg.is_error_frame)
        arrival = self.clock.arrival(msg.timestamp)
        result = self.nav.on_can(raw, arrival)
        self.flight.can_frame(raw, msg.timestamp, arrival, result)
        if self.recorder is not None:
            self.recorder.can_message(msg)
        for state in result.states:
            self._publish_nav(state)
        if result.time is not None:
            # Only now, with the estimate published and the autopilot fed: in lockstep the vehicle
            # must not run on past a navigation feed it is owed (reporting first made a run's error 2x).
            self.streams.heard(result.name, result.time, time.monotonic())
            self.clock.report("can", min(self.nav.heard_until, self.streams.complete_until(time.monotonic())))

    async def _usbl_loop(self, sub: Subscription) -> None:
        while True:
            _, payload = await sub.get()
            self.counters["usbl_pings"] += 1
            self.monitors["usbl"].hear(time.monotonic())
            outcome, states = self.nav.on_usbl(payload)
            self.flight.usbl_ping(payload, outcome, self.clock.now())
            for state in states:
                self._publish_nav(state)

    async def _deployed_loop(self, sub: Subscription) -> None:
        while True:
            _, payload = await sub.get()
            outcome = self.nav.on_deployed(payload)
            now = self.clock.now()
            self.flight.deployment(payload, outcome, now)
            if outcome == "accepted":
                self.flight.geojson(BEACONS_MAP, self._beacons_map(), now)

    def _beacons_map(self) -> dict[str, Any]:
        beacons = [(b.beacon_id, *self.frame.to_geo(b.x, b.y), b.depth) for b in self.nav.deployed.values()]
        return beacons_geojson(beacons, self.plan.d_max_m)

    def _mavlink_tap(self, vehicle: str) -> Callable[[str, MavMessage], None]:
        def tap(way: str, msg: MavMessage) -> None:
            now = self.clock.now()
            self.flight.mavlink(vehicle, way, msg, now)
            if vehicle == "usv" and way == "rx" and msg.get_type() == "GLOBAL_POSITION_INT":
                self.flight.vehicle_fix(USV_FIX, now, msg.lat * 1e-7, msg.lon * 1e-7, 0.0)
        return tap

    def _publish_nav(self, state: NavState) -> None:
        fusion = self.nav.fusion
        assert self._zenoh is not None and self._auv_link is not None and fusion is not None
        self.last_state = state
        lat, lon = self.frame.to_geo(state.x, state.y)
        cov = state.covariance[:3, :3]
        estimate = NavEstimate(state.time, state.x, state.y, state.theta, tuple(float(v) for v in cov.ravel()),
                               lat, lon, fusion.depth, state.compass_bias, fusion.health())
        self._zenoh.put(nav_key(self.config.vehicle_id), payloads.encode(estimate))
        self.flight.estimate(estimate)
        self.counters["nav_published"] += 1
        if self.config.mavlink.nav_feed:
            yaw_cdeg = round(math.degrees(state.theta) % 360.0 * 100.0) or 36000
            self._auv_link.send(mavlink.MAVLink_gps_input_message(
                int(state.time * 1e6), 0, GPS_INPUT_IGNORE, 0, 0, 3, round(lat * 1e7), round(lon * 1e7),
                -fusion.depth, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, state.horizontal_sigma, 0.0, 0, yaw_cdeg))

    async def _flush_recording(self) -> None:
        if self.recorder is None:
            return
        while True:  # wall-time paced: what a killed gateway can lose is wall time
            await asyncio.sleep(self.config.recording.flush_s)
            self.recorder.flush()

    # -- status -----------------------------------------------------------------------
    def _links(self) -> dict[str, int | float | str | bool]:
        links: dict[str, int | float | str | bool] = {}
        if self._can is not None:
            links.update(can_sent=self._can.sent, can_queue_overflow=self._can.overflow)
            drops = self._can.socket_drops
            if drops is not None:
                links["can_socket_drops"] = drops
        if self._zenoh is not None:
            links["zenoh_peers"] = self._zenoh.peers()
        for name, link in (("auv", self._auv_link), ("usv", self._usv_link)):
            if link is not None:
                links.update({f"{name}_rx": link.rx, f"{name}_tx": link.tx, f"{name}_bad_data": link.bad_data})
                links.update({f"{name}_{k}": v for k, v in link.signing_stats().items()})
        return links

    def health(self) -> str:
        """``degraded`` while the filter says so or no sensor frame came for ``sensor_time.stale_s``."""
        fusion = self.nav.fusion
        if fusion is None:
            return "waiting"
        now = self.clock.now()
        stale = now - self._can_heard > self.config.navigation.sensor_time.stale_s
        return "degraded" if stale else fusion.health(now)

    def _publish_status(self) -> None:
        assert self._zenoh is not None
        counters: dict[str, int | float | str | bool] = dict(self.counters)
        fusion = self.nav.fusion
        if fusion is not None:
            counters.update(fusion.counters)
            counters["degraded_reasons"] = ",".join(fusion.degraded_reasons(self.clock.now()))
        counters["health"] = self.health()
        counters["alarms"] = len(self.alarms.raised)
        links = self._links()
        mission: dict[str, int | float | str | bool] = {"alarms": self.alarms.kinds(),
                                                         "beacons_deployed": len(self.nav.deployed)}
        for name, monitor in self.monitors.items():
            links.update({f"{name}_health": str(monitor.health), f"{name}_changes": monitor.changes})
        for name, vehicle in self.vehicles.items():
            mission.update({f"{name}_{k}": v for k, v in vehicle.mission.as_status().items()})
            mission[f"{name}_complete"] = vehicle.mission.state is MissionState.COMPLETE
            mission[f"{name}_uploaded"] = vehicle.mission.uploads > 0
        status = GatewayStatus(self.clock.now(), counters, links, mission)
        self._zenoh.put(STATUS_KEY, payloads.encode(status))
        self.flight.status(status)

    async def _status_loop(self) -> None:
        # Status is for people and launchers watching: wall-time paced.
        while True:
            self._publish_status()
            await asyncio.sleep(self.config.status_period_s)


def run_gateway(config: GatewayConfig, plan: Plan, clock: ClockConfig) -> int:
    return run_until_signalled(Gateway(config, plan, clock).run)
