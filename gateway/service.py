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
import json
import logging
import math
import time
from collections import Counter
from typing import Any

from gateway.config import GatewayConfig, mavlink_codec
from gateway.nav.filter import FilterParams, NavState
from gateway.nav.fusion import Beacon, Fusion
from gateway.nav.plausibility import Plausibility, PlausibilityLimits
from gateway.nav.sensor_time import Rejected, SensorTimeline, TimelineConfig
from gateway.planning.missions import auv_mission, usv_mission
from gateway.planning.plan import Plan
from gateway.supervision import Alarms, LinkHealth, LinkLimits, LinkMonitor, MissionState
from gateway.vehicles import VehicleAgent
from links.can_port import CanPort
from links.clock import Clock, ClockConfig, MissionClock, open_clock
from links.mavlink_link import MavlinkLink
from links.process import ready_line, run_until_signalled
from links.vehicle_client import VehicleClient, heartbeat_message
from links.zenoh_port import Subscription, ZenohPort
from protocols import can_frames, payloads
from protocols.acoustic import BeaconDeployed, UsblPing, beacon_deployed_key, usbl_ping_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import AUTO_MODE, mavlink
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


class Gateway:
    def __init__(self, config: GatewayConfig, plan: Plan, clock_config: ClockConfig) -> None:
        self.config = config
        self.plan = plan
        self.clock_config = clock_config
        self.clock: Clock = MissionClock(clock_config.t0, clock_config.scale)
        self.frame = LocalFrame(*plan.origin)
        self.params = FilterParams.from_dict(plan.filter_params)
        self.counters: Counter[str] = Counter()
        self.reject = RejectLog(self.counters)
        st = config.sensor_time
        self.timelines = {
            fid: SensorTimeline(TimelineConfig(
                rate_hz=st.rate_hz[name], modulus=can_frames.SAMPLE_COUNT_MODULUS[fid], sync=st.sync,
                latency_s=config.sensor_latency_s.get(name, 0.0), max_delay_s=st.max_delay_s,
                max_skew_s=st.max_skew_s))
            for fid, name in can_frames.FRAME_NAMES.items()}
        v = config.vehicle
        self.plausibility = Plausibility(PlausibilityLimits.for_vehicle(
            v.cruise_speed_mps, math.radians(v.max_turn_rate_dps), v.water_depth_m))
        self._can_heard = -math.inf
        self.fusion: Fusion | None = None
        self.last_state: NavState | None = None
        self.alarms = Alarms()
        self.monitors = {name: LinkMonitor(name, limits) for name, limits in LINK_LIMITS.items()}
        self.vehicles: dict[str, VehicleAgent] = {}
        self.planned_beacons = {b.beacon_id for b in plan.beacons}
        self.deployed: dict[int, Beacon] = {}
        self._can: CanPort | None = None
        self._zenoh: ZenohPort | None = None
        self._auv_link: MavlinkLink | None = None
        self._usv_link: MavlinkLink | None = None

    # -- lifecycle ------------------------------------------------------------------
    async def run(self, stop: asyncio.Event) -> dict[str, Any]:
        c = self.config
        async with (CanPort(c.can) as can_port, ZenohPort(c.zenoh) as zenoh_port,
                    open_clock(self.clock_config, zenoh_port) as clock,
                    MavlinkLink(c.mavlink.auv_url, mavlink_codec(c, "auv")) as auv,
                    MavlinkLink(c.mavlink.usv_url, mavlink_codec(c, "usv")) as usv):
            self._can, self._zenoh, self._auv_link, self._usv_link = can_port, zenoh_port, auv, usv
            self.clock = clock
            usbl_sub = zenoh_port.subscribe(usbl_ping_key(c.vehicle_id))
            deployed_sub = zenoh_port.subscribe(beacon_deployed_key(c.usv_id))
            for name, link, system, items, mav_type in (
                    ("usv", usv, c.mavlink.usv_system, usv_mission(self.plan), mavlink.MAV_TYPE_SURFACE_BOAT),
                    ("auv", auv, c.mavlink.auv_system, auv_mission(self.plan), mavlink.MAV_TYPE_SUBMARINE)):
                self.vehicles[name] = VehicleAgent(
                    name, link, VehicleClient(link, system, 1, name.upper()), items, AUTO_MODE[mav_type],
                    self.monitors[name], self.alarms, clock, self.reject, self.counters, c.upload_attempts)
            ready_line(zenoh=list(c.zenoh.listen))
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
                ]
                await stop.wait()
                log.info("stopping")
                for task in tasks:
                    task.cancel()
            self._publish_status()
            summary = self.summary()  # while the links are open: the kernel's counters go with them
        if c.summary is not None:
            c.summary.write_text(json.dumps(summary, indent=1))
        return summary

    def summary(self) -> dict[str, Any]:
        counters = dict(self.counters)
        if self.fusion is not None:
            counters.update(self.fusion.counters)
        state = self.last_state
        return {
            "counters": counters,
            "mission": {name: v.mission.as_status() for name, v in self.vehicles.items()},
            "links": {**{n: m.as_status() for n, m in self.monitors.items()}, "counters": self._links()},
            "alarms": self.alarms.raised,
            "clock": self.clock.stats(),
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
        missing = sorted(self.planned_beacons - set(self.deployed))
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
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                self.reject("can_rejected", f"not a sensor frame: {msg}")
                continue
            try:
                frame = can_frames.decode(msg.arbitration_id, bytes(msg.data))
            except can_frames.FrameDecodeError as exc:
                self.reject("can_rejected", exc)
                continue
            self._take_frame(msg.arbitration_id, frame, self.clock.arrival(msg.timestamp))

    def _take_frame(self, arbitration_id: int, frame: can_frames.SensorFrame, arrival: float) -> None:
        """A decoded frame: its time of validity from its own counter, checked, then fused."""
        name = can_frames.FRAME_NAMES[arbitration_id]
        timed = self.timelines[arbitration_id].observe(frame.sample_count, arrival)
        if isinstance(timed, Rejected):
            self.reject("can_untimed", f"{name}: {timed.reason}")
            return
        self.counters["can_lost"] += timed.lost
        reason = self.plausibility.check(frame, timed.time)
        if reason is not None:
            self.reject("can_implausible", f"{name}: {reason}")
            self.clock.report("can", timed.time)  # done with it: a lockstep run must not wait on it
            return
        t = timed.time
        if self.fusion is None:
            self.fusion = self._start_fusion(t)
        for state in self.fusion.on_frame(frame, t):  # counts a frame its step has passed as late
            self._publish_nav(state)
        # Only now, with the estimate published and the autopilot fed: in lockstep the vehicle must
        # not run on past a navigation feed it is owed (reporting first made a run's error 2x).
        self.clock.report("can", t)

    def _start_fusion(self, t: float) -> Fusion:
        start = self.plan.auv_route[0]
        log.info("fusion starts at t=%.2f from the launch fix (%.1f, %.1f)", t, start.x, start.y)
        return Fusion(start.x, start.y, math.radians(self.plan.auv_start_heading_deg), self.params, t,
                      sigma_xy0=self.plan.initial_position_sigma_m,
                      sigma_theta0=math.radians(self.plan.initial_heading_sigma_deg))

    async def _usbl_loop(self, sub: Subscription) -> None:
        while True:
            _, payload = await sub.get()
            self.counters["usbl_pings"] += 1
            self.monitors["usbl"].hear(time.monotonic())
            try:
                ping = payloads.decode(payload, UsblPing)
            except payloads.PayloadError as exc:
                self.reject("usbl_rejected", exc)
                continue
            beacon = self._trusted_beacon(ping)
            if beacon is None:
                continue
            if self.fusion is None:
                self.counters["usbl_before_fusion"] += 1
                continue
            for state in self.fusion.on_usbl(ping, beacon):
                self._publish_nav(state)

    def _trusted_beacon(self, ping: UsblPing) -> Beacon | None:
        """The beacon a ping claims, as the USV deployed it; ``None`` (counted) if it is not ours.

        A ping's own position is never used: anyone who can publish could walk the estimate
        with it. Only a beacon the plan placed and the USV reported deployed is fused, from
        the deployment report; a ping that claims another position for it is a spoof.
        """
        known = self.deployed.get(ping.beacon_id)
        if known is None:
            why = "not deployed (yet)" if ping.beacon_id in self.planned_beacons else "not in the plan"
            self.reject("usbl_untrusted", f"ping from beacon {ping.beacon_id}: {why}")
            return None
        x, y = self.frame.to_local(ping.beacon_lat, ping.beacon_lon)
        offset = math.hypot(x - known.x, y - known.y, ping.beacon_depth - known.depth)
        if offset > self.config.beacon_tolerance_m:
            self.reject("usbl_spoofed", f"ping from beacon {ping.beacon_id} claims a position {offset:.0f} m "
                        "from where it was deployed")
            self.alarms.raise_("beacon_spoof", f"pings claim beacon {ping.beacon_id} is elsewhere than deployed",
                               self.clock.now())
            return None
        return known

    async def _deployed_loop(self, sub: Subscription) -> None:
        while True:
            _, payload = await sub.get()
            try:
                d = payloads.decode(payload, BeaconDeployed)
            except payloads.PayloadError as exc:
                self.reject("deployment_rejected", exc)
                continue
            if d.beacon_id not in self.planned_beacons:
                self.reject("deployment_rejected", f"beacon {d.beacon_id} is not in the plan")
                continue
            x, y = self.frame.to_local(d.lat, d.lon)
            if d.beacon_id not in self.deployed:
                log.info("beacon %d deployed at (%.1f, %.1f)", d.beacon_id, x, y)
            self.deployed[d.beacon_id] = Beacon(d.beacon_id, x, y, d.depth)

    def _publish_nav(self, state: NavState) -> None:
        assert self._zenoh is not None and self._auv_link is not None and self.fusion is not None
        self.last_state = state
        lat, lon = self.frame.to_geo(state.x, state.y)
        cov = state.covariance[:3, :3]
        self._zenoh.put(nav_key(self.config.vehicle_id), payloads.encode(NavEstimate(
            state.time, state.x, state.y, state.theta, tuple(float(v) for v in cov.ravel()),
            lat, lon, self.fusion.depth, state.compass_bias, self.fusion.health())))
        self.counters["nav_published"] += 1
        if self.config.mavlink.nav_feed:
            yaw_cdeg = round(math.degrees(state.theta) % 360.0 * 100.0) or 36000
            self._auv_link.send(mavlink.MAVLink_gps_input_message(
                int(state.time * 1e6), 0, GPS_INPUT_IGNORE, 0, 0, 3, round(lat * 1e7), round(lon * 1e7),
                -self.fusion.depth, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, state.horizontal_sigma, 0.0, 0, yaw_cdeg))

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
        if self.fusion is None:
            return "waiting"
        now = self.clock.now()
        stale = now - self._can_heard > self.config.sensor_time.stale_s
        return "degraded" if stale else self.fusion.health(now)

    def _publish_status(self) -> None:
        assert self._zenoh is not None
        counters: dict[str, int | float | str | bool] = dict(self.counters)
        if self.fusion is not None:
            counters.update(self.fusion.counters)
            counters["degraded_reasons"] = ",".join(self.fusion.degraded_reasons(self.clock.now()))
        counters["health"] = self.health()
        counters["alarms"] = len(self.alarms.raised)
        links = self._links()
        mission: dict[str, int | float | str | bool] = {"alarms": self.alarms.kinds(),
                                                         "beacons_deployed": len(self.deployed)}
        for name, monitor in self.monitors.items():
            links.update({f"{name}_health": str(monitor.health), f"{name}_changes": monitor.changes})
        for name, vehicle in self.vehicles.items():
            mission.update({f"{name}_{k}": v for k, v in vehicle.mission.as_status().items()})
            mission[f"{name}_complete"] = vehicle.mission.state is MissionState.COMPLETE
            mission[f"{name}_uploaded"] = vehicle.mission.uploads > 0
        self._zenoh.put(STATUS_KEY, payloads.encode(GatewayStatus(self.clock.now(), counters, links, mission)))

    async def _status_loop(self) -> None:
        # Status is for people and launchers watching: wall-time paced.
        while True:
            self._publish_status()
            await asyncio.sleep(self.config.status_period_s)


def run_gateway(config: GatewayConfig, plan: Plan, clock: ClockConfig) -> int:
    return run_until_signalled(Gateway(config, plan, clock).run)
