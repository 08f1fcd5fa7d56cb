"""Talking to one vehicle over a MAVLink link: heartbeat, commands, missions.

Request/response pairs are awaited on the link's listeners under
``asyncio.timeout``; the mission protocol is the sans-IO ``MissionSender``
driven by its own deadlines. Link-level timing is wall time (see
``links.clock``).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Sequence

from links.mavlink_link import MavlinkLink
from protocols.mavlink_codec import MavMessage, mavlink
from protocols.mission import MissionError, MissionItem, MissionOutcome, MissionSender

log = logging.getLogger(__name__)

MISSION_MESSAGES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                    "MISSION_ITEM_INT")


class CommandError(RuntimeError):
    pass


class VehicleClient:
    def __init__(self, link: MavlinkLink, target_system: int, target_component: int = 1,
                 name: str = "vehicle") -> None:
        self.link = link
        self.target_system = target_system
        self.target_component = target_component
        self.name = name
        self._lock = asyncio.Lock()  # one mission operation or command at a time

    async def wait_heartbeat(self, timeout: float = 30.0) -> MavMessage:
        """Wait for the vehicle's autopilot heartbeat (the real readiness signal)."""
        listener = self.link.listen("HEARTBEAT")
        try:
            async with asyncio.timeout(timeout):
                while True:
                    msg = await listener.get()
                    if (msg.get_srcSystem(), msg.get_srcComponent()) == (
                            self.target_system, self.target_component):
                        return msg
        except TimeoutError:
            raise CommandError(f"{self.name}: no heartbeat from {self.target_system}/"
                               f"{self.target_component} within {timeout:.0f} s") from None
        finally:
            self.link.unlisten(listener)

    async def command(self, command: int, *params: float, timeout: float = 1.0, retries: int = 3) -> None:
        """COMMAND_LONG, retried with an incrementing confirmation, until COMMAND_ACK accepted."""
        p = list(params) + [0.0] * (7 - len(params))
        listener = self.link.listen("COMMAND_ACK")
        try:
            async with self._lock:
                for confirmation in range(retries + 1):
                    self.link.send(mavlink.MAVLink_command_long_message(
                        self.target_system, self.target_component, command, confirmation, *p))
                    try:
                        async with asyncio.timeout(timeout):
                            while True:
                                ack = await listener.get()
                                if ack.command == command and ack.get_srcSystem() == self.target_system:
                                    break
                    except TimeoutError:
                        continue
                    if ack.result == mavlink.MAV_RESULT_ACCEPTED:
                        return
                    name = mavlink.enums["MAV_RESULT"][ack.result].name
                    raise CommandError(f"{self.name}: command {_command_name(command)} refused: {name}")
                raise CommandError(f"{self.name}: no COMMAND_ACK for {_command_name(command)} "
                                   f"after {retries + 1} tries")
        finally:
            self.link.unlisten(listener)

    def _sender(self, mission_type: int) -> MissionSender:
        codec = self.link.codec
        return MissionSender(self.target_system, self.target_component, mission_type,
                             own_system=codec.system_id, own_component=codec.component_id)

    async def _run(self, sender: MissionSender, first: list[MavMessage]) -> MissionOutcome:
        listener = self.link.listen(*MISSION_MESSAGES)
        try:
            for msg in first:
                self.link.send(msg)
            while sender.outcome is None:
                deadline = sender.deadline
                wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
                try:
                    async with asyncio.timeout(wait):
                        msg = await listener.get()
                    out = sender.receive(msg, time.monotonic())
                except TimeoutError:
                    out = sender.poll(time.monotonic())
                for reply in out:
                    self.link.send(reply)
            return sender.outcome
        finally:
            self.link.unlisten(listener)

    async def upload(self, items: Sequence[MissionItem], mission_type: int = 0) -> MissionOutcome:
        async with self._lock:
            sender = self._sender(mission_type)
            outcome = await self._run(sender, sender.upload(items, time.monotonic()))
        if not outcome.ok:
            raise MissionError(f"{self.name}: {outcome.error}")
        return outcome

    async def download(self, mission_type: int = 0) -> list[MissionItem]:
        async with self._lock:
            sender = self._sender(mission_type)
            outcome = await self._run(sender, sender.download(time.monotonic()))
        if not outcome.ok:
            raise MissionError(f"{self.name}: {outcome.error}")
        return list(outcome.items)

    async def clear(self, mission_type: int = 0) -> None:
        async with self._lock:
            sender = self._sender(mission_type)
            outcome = await self._run(sender, sender.clear(time.monotonic()))
        if not outcome.ok:
            raise MissionError(f"{self.name}: {outcome.error}")

    async def arm(self) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def disarm(self) -> None:
        await self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def set_mode(self, custom_mode: int) -> None:
        await self.command(mavlink.MAV_CMD_DO_SET_MODE,
                           float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode))

    async def start_mission(self, first: int = 0) -> None:
        """MAV_CMD_MISSION_START from item ``first`` (0: where the autopilot stands)."""
        await self.command(mavlink.MAV_CMD_MISSION_START, float(first), 0.0)


def _command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


def heartbeat_message(mav_type: int, autopilot: int, base_mode: int = 0, custom_mode: int = 0,
                      state: int = 4) -> MavMessage:
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, state, 3)
