"""A MAVLink vehicle that real clients accept: the autopilot half of a simulator.

Behaves like ArduPilot where clients care: heartbeat from component 1 with
``MAV_AUTOPILOT_ARDUPILOTMEGA`` and the vehicle's MAV_TYPE, AUTOPILOT_VERSION
with MISSION_INT capability, the mission protocol (``MissionReceiver``),
arm / mode / mission start with COMMAND_ACK, MISSION_CURRENT (with total and
mission_state) and MISSION_ITEM_REACHED while a mission runs, GLOBAL_POSITION_INT
at 1 Hz once the simulator gives a position. Item 0 is home and is not flown.
Used by both simulators (the USV is a vehicle too).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from links.mavlink_link import MavlinkLink
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import AUTO_MODE, MavMessage, mavlink
from protocols.mission import MissionItem, MissionReceiver, MissionStored

log = logging.getLogger(__name__)

NAV_COMMANDS = {mavlink.MAV_CMD_NAV_WAYPOINT}
REBOOT_S = 6.0  # of wall time an autopilot is silent while it reboots
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)


@dataclass(frozen=True, slots=True)
class NavTarget:
    seq: int
    x: float
    y: float
    acceptance_m: float


class MavlinkVehicle:
    """The vehicle's MAVLink endpoint; the simulator owns the physics.

    ``on_action(item)`` is called for every non-navigation item as the
    mission reaches it (a DO_GRIPPER release, say); ``on_message(msg)`` gets
    every message the autopilot does not handle itself (GPS_INPUT, ...).
    """

    def __init__(self, link: MavlinkLink, mav_type: int, frame: LocalFrame,
                 on_action: Callable[[MissionItem], None] | None = None,
                 on_message: Callable[[MavMessage], None] | None = None) -> None:
        self.link = link
        self.mav_type = mav_type
        self.frame = frame
        self.receiver = MissionReceiver(link.codec.system_id, link.codec.component_id)
        self.on_action = on_action or (lambda item: None)
        self.on_message = on_message or (lambda msg: None)
        self.armed = False
        self.custom_mode = 0
        self.mission: list[MissionItem] = []
        self.current = 0
        self.running = False
        self.completed = False
        self.silent_until = 0.0  # rebooting: no heartbeat, no answer, until then (wall)
        self._prev_xy: tuple[float, float] | None = None
        self._position: tuple[float, float] | None = None  # the last one advance() was given
        self._booted = time.monotonic()

    # -- link tasks -----------------------------------------------------------------
    async def run(self) -> None:
        """Serve the link until cancelled."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._heartbeat(), name="heartbeat")
            tg.create_task(self._serve(), name="serve")
            tg.create_task(self._protocol_timer(), name="mission-timer")

    @property
    def rebooting(self) -> bool:
        return time.monotonic() < self.silent_until

    async def _heartbeat(self) -> None:
        while True:
            if self.rebooting:
                await asyncio.sleep(0.1)
                continue
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            state = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            self.link.send(mavlink.MAVLink_heartbeat_message(
                self.mav_type, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.custom_mode, state, 3))
            self.send_mission_current()
            self._send_position()
            await asyncio.sleep(1.0)

    async def _protocol_timer(self) -> None:
        while True:
            deadline = self.receiver.deadline
            await asyncio.sleep(0.05 if deadline is None else max(deadline - time.monotonic(), 0.0))
            for msg in self.receiver.poll(time.monotonic()):
                self.link.send(msg)
            self._take_events()

    async def _serve(self) -> None:
        listener = self.link.listen(maxsize=4096)
        while True:
            msg = await listener.get()
            if self.rebooting:
                continue
            try:
                self.handle(msg)
            except Exception:  # a bad message must never kill the vehicle
                log.exception("error handling %s", msg.get_type())

    def handle(self, msg: MavMessage) -> None:
        kind = msg.get_type()
        if kind.startswith("MISSION_") and kind not in {"MISSION_SET_CURRENT", "MISSION_CURRENT"}:
            for reply in self.receiver.receive(msg, time.monotonic()):
                self.link.send(reply)
            self._take_events()
        elif kind == "COMMAND_LONG":
            if msg.target_system == self.link.codec.system_id:
                self._command(msg)
        elif kind == "MISSION_SET_CURRENT":
            if msg.target_system == self.link.codec.system_id and 0 < msg.seq < len(self.mission):
                self.current = msg.seq
                self._prev_xy = None
                self.send_mission_current()
        elif kind == "SET_MODE":
            if msg.target_system == self.link.codec.system_id:
                self.custom_mode = msg.custom_mode
        else:
            self.on_message(msg)

    def _take_events(self) -> None:
        for event in self.receiver.take_events():
            if isinstance(event, MissionStored) and event.mission_type == 0:
                self.mission = list(event.items)
                self.current = 1 if len(self.mission) > 1 else 0
                self.running = False
                self.completed = False
                self._prev_xy = None
                log.info("mission stored: %d items from %d/%d", len(self.mission),
                         event.from_system, event.from_component)
                self.send_mission_current()

    def _command(self, msg: MavMessage) -> None:
        cmd = msg.command
        result = mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = msg.param1 == 1.0
            if not self.armed:
                self.running = False
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            self.custom_mode = int(msg.param2)
        elif cmd == mavlink.MAV_CMD_MISSION_START:
            first = int(msg.param1)
            if not self.armed or len(self.mission) < 2 or not 0 <= first < len(self.mission):
                result = mavlink.MAV_RESULT_DENIED
            else:
                if first > 0:  # the spec's first_item: resume there
                    self.current = first
                    self._prev_xy = None
                self.custom_mode = AUTO_MODE.get(self.mav_type, self.custom_mode)
                self.running = True
                self.completed = False
        elif cmd == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN and int(msg.param1) == 1:
            # acknowledged, then gone for a while, then back disarmed, without its mission
            # (a simulator's way to test what a ground station does when an autopilot reboots)
            self.link.send(mavlink.MAVLink_command_ack_message(
                cmd, mavlink.MAV_RESULT_ACCEPTED, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            self.reboot()
            return
        elif cmd in (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_MESSAGE):
            if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE and int(msg.param1) != mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            else:
                self._send_autopilot_version()
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.link.send(mavlink.MAVLink_command_ack_message(
            cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _send_autopilot_version(self) -> None:
        self.link.send(mavlink.MAVLink_autopilot_version_message(
            CAPABILITIES, 0x04050000, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18))

    def send_mission_current(self) -> None:
        nav = len(self.mission)
        if nav < 2:
            state = mavlink.MISSION_STATE_NO_MISSION
        elif self.completed:
            state = mavlink.MISSION_STATE_COMPLETE
        elif self.running:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        self.link.send(mavlink.MAVLink_mission_current_message(self.current, max(nav - 1, 0), state, 0))

    def reboot(self) -> None:
        """Lose everything a reboot loses; stay silent for ``REBOOT_S`` of wall time."""
        log.warning("autopilot rebooting")
        self.armed = self.running = self.completed = False
        self.custom_mode = 0
        self.mission = []
        self.current = 0
        self._prev_xy = None
        self.receiver = MissionReceiver(self.link.codec.system_id, self.link.codec.component_id)
        self.silent_until = time.monotonic() + REBOOT_S

    # -- mission execution ------------------------------------------------------------
    @property
    def executing(self) -> bool:
        return self.armed and self.running and not self.completed

    def target(self) -> NavTarget | None:
        """The navigation item being flown, after running any actions before it."""
        while self.executing and self.current < len(self.mission):
            item = self.mission[self.current]
            if item.command in NAV_COMMANDS:
                north, east = self.frame.to_local(item.x / 1e7, item.y / 1e7)
                return NavTarget(self.current, north, east, max(item.param2, 2.0))
            self.on_action(item)
            self._reached(self.current)
        return None

    def _send_position(self) -> None:
        """GLOBAL_POSITION_INT, as ArduPilot streams it (what a ground station, or the gateway's map,
        shows); at the heartbeat's 1 Hz, and only once the simulator has given a position."""
        if self._position is None:
            return
        lat, lon = self.frame.to_geo(*self._position)
        self.link.send(mavlink.MAVLink_global_position_int_message(
            round((time.monotonic() - self._booted) * 1000) % 2**32, round(lat * 1e7), round(lon * 1e7),
            0, 0, 0, 0, 0, 65535))  # altitude, velocity and heading not simulated: 0 and "unknown"

    def previous_xy(self) -> tuple[float, float] | None:
        return self._prev_xy

    def advance(self, position: tuple[float, float]) -> None:
        """Call with the autopilot's position estimate; steps past reached waypoints."""
        self._position = position
        target = self.target()
        if target is None:
            return
        if math.dist(position, (target.x, target.y)) <= target.acceptance_m or self._passed(position, target):
            self._prev_xy = (target.x, target.y)
            self._reached(target.seq)

    def _passed(self, position: tuple[float, float], target: NavTarget) -> bool:
        """Past the waypoint along the leg (as ArduPilot's waypoint navigation counts it)."""
        if self._prev_xy is None:
            return False
        lx, ly = target.x - self._prev_xy[0], target.y - self._prev_xy[1]
        length = math.hypot(lx, ly)
        if length < 1e-6:
            return True
        along = ((position[0] - self._prev_xy[0]) * lx + (position[1] - self._prev_xy[1]) * ly) / length
        return along >= length

    def _reached(self, seq: int) -> None:
        self.link.send(mavlink.MAVLink_mission_item_reached_message(seq))
        if seq + 1 >= len(self.mission):
            self.completed = True
            self.running = False
            log.info("mission complete")
        else:
            self.current = seq + 1
        self.send_mission_current()
