"""Driving one vehicle's mission through what real autopilots do: reboot, lose links, get overwritten.

One :class:`VehicleAgent` per vehicle owns its MAVLink client, its
:class:`~gateway.supervision.VehicleMission` record and its link monitor,
and runs the mission through its states:

* ``waiting`` for a heartbeat; ``uploading`` (upload, then download back and
  compare, ``upload_attempts`` times); ``uploaded``; ``running`` once
  started (arm, AUTO, MISSION_START); ``complete`` at MISSION_STATE_COMPLETE.
* An upload that failed is ``failed: upload ...`` and is retried when the
  vehicle comes back after being lost, or after ``retry_after_failure_s``.
* An autopilot that reboots (its heartbeat lost then back, or a MISSION_CURRENT
  with no mission) gets its mission re-uploaded and is resumed where it was
  (MISSION_SET_CURRENT and MISSION_START from the item after the last one it
  reported reached), and restarted if it had been running: what an operator
  would do.
* A mission changed behind the gateway's back (MISSION_CURRENT's total no
  longer the plan's while the link stayed up, or a periodic download that
  differs) is an alarm, not silently overwritten: someone with the right to
  talk to the vehicle did it, and an operator must decide.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import Counter
from collections.abc import Callable

from gateway.supervision import Alarms, LinkHealth, LinkMonitor, MissionState, VehicleMission
from links.clock import Clock
from links.mavlink_link import MavlinkLink
from links.vehicle_client import CommandError, VehicleClient
from protocols.mavlink_codec import MavMessage, mavlink
from protocols.mission import MissionError, MissionItem

log = logging.getLogger("gateway")

UPLOAD_RETRY_S = 2.0  # between attempts of one upload
RETRY_AFTER_FAILURE_S = 30.0  # a failed upload is tried again this long after (wall), or when the link returns
INTEGRITY_PERIOD_S = 10.0  # a running mission is downloaded and compared this often (wall)


class VehicleAgent:
    def __init__(self, name: str, link: MavlinkLink, client: VehicleClient, items: list[MissionItem],
                 auto_mode: int, monitor: LinkMonitor, alarms: Alarms, clock: Clock,
                 reject: Callable[[str, object], None], counters: Counter[str], upload_attempts: int) -> None:
        self.name, self.link, self.client, self.items = name, link, client, items
        self.auto_mode, self.monitor, self.alarms, self.clock = auto_mode, monitor, alarms, clock
        self.count, self.counters, self.upload_attempts = reject, counters, upload_attempts
        self.mission = VehicleMission(name, len(items))
        self._uploaded = asyncio.Event()
        self._restart = asyncio.Event()  # the autopilot lost its mission: upload and resume
        self._back = asyncio.Event()  # the link came back after being lost
        self._lost_since_upload = False
        self._active = False  # MISSION_CURRENT says the mission is being flown

    # -- what the vehicle says -----------------------------------------------------------
    async def listen(self) -> None:
        """Heartbeats and progress: the link's health, the mission's state, reboots."""
        listener = self.link.listen("HEARTBEAT", "MISSION_CURRENT", "MISSION_ITEM_REACHED")
        target = (self.client.target_system, self.client.target_component)
        while True:
            msg = await listener.get()
            if (msg.get_srcSystem(), msg.get_srcComponent()) != target:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                was = self.monitor.health
                self.monitor.hear(time.monotonic())
                if was is LinkHealth.LOST and self.mission.state is not MissionState.WAITING:
                    self._lost_since_upload = True
                    self._back.set()
                    if self.mission.state in (MissionState.UPLOADED, MissionState.RUNNING):
                        self._restart.set()  # it may have rebooted: check what it holds
            elif kind == "MISSION_CURRENT":
                self._on_current(msg)
            else:
                self.mission.reached = max(self.mission.reached, int(msg.seq))
                self.counters[f"{self.name}_items_reached"] += 1

    def _on_current(self, msg: MavMessage) -> None:
        m = self.mission
        m.seq, m.total = int(msg.seq), int(msg.total)
        self._active = msg.mission_state == mavlink.MISSION_STATE_ACTIVE
        if m.state not in (MissionState.UPLOADED, MissionState.RUNNING, MissionState.COMPLETE):
            return
        expected = len(self.items) - 1  # MISSION_CURRENT counts the items after home
        if m.total != expected:
            if m.total == 0 or self._lost_since_upload:
                if not self._restart.is_set():
                    log.warning("%s autopilot holds %d items, not %d: it rebooted; re-uploading",
                                self.name.upper(), m.total, expected)
                self._restart.set()
            else:
                self.alarms.raise_("mission_changed", f"{self.name.upper()} now holds {m.total} items, not the "
                                   f"{expected} uploaded, while its link stayed up", self.clock.now())
            return
        if msg.mission_state == mavlink.MISSION_STATE_COMPLETE and m.started and m.state is MissionState.RUNNING:
            m.set(MissionState.COMPLETE)

    # -- what the gateway does ------------------------------------------------------------
    async def wait_heartbeat(self) -> None:
        while self.monitor.health is not LinkHealth.OK:
            await self.client.wait_heartbeat(3600.0)

    async def upload(self) -> bool:
        """Upload and verify, retried; ``False`` (state failed) when every attempt failed."""
        m = self.mission
        m.set(MissionState.UPLOADING)
        error = ""
        for attempt in range(1, self.upload_attempts + 1):
            try:
                await self.client.upload(self.items)
                back = await self.client.download()
                if back != self.items:
                    raise MissionError(f"{self.client.name}: downloaded mission differs from the upload")
            except MissionError as exc:
                error = str(exc)
                self.count("mission_upload_failures", f"{exc} (attempt {attempt})")
                await asyncio.sleep(UPLOAD_RETRY_S)
                continue
            m.uploads += 1
            self._lost_since_upload = False
            self._uploaded.set()
            m.set(MissionState.UPLOADED)
            log.info("%s mission uploaded and verified (%d items)", self.client.name, len(self.items))
            return True
        m.set(MissionState.FAILED, f"upload abandoned after {self.upload_attempts} attempts: {error}")
        return False

    async def upload_until_done(self) -> None:
        """Upload; after a failure, again when the vehicle comes back or after a while."""
        while not await self.upload():
            self._back.clear()
            try:
                async with asyncio.timeout(RETRY_AFTER_FAILURE_S):
                    await self._back.wait()
                log.info("%s is back: retrying its upload", self.name.upper())
            except TimeoutError:
                log.info("%s: retrying its upload after %.0f s", self.name.upper(), RETRY_AFTER_FAILURE_S)
            await self.wait_heartbeat()

    async def start(self, first: int | None = None) -> None:
        """Arm, AUTO and MISSION_START (from item ``first``); ``running`` once all are accepted."""
        try:
            if first is not None:
                self.link.send(mavlink.MAVLink_mission_set_current_message(
                    self.client.target_system, self.client.target_component, first))
            await self.client.arm()
            await self.client.set_mode(self.auto_mode)
            await self.client.start_mission(first or 0)
        except CommandError as exc:
            self.count("vehicle_command_failures", exc)
            self.mission.set(MissionState.FAILED, f"start refused: {exc}")
            return
        self.mission.started = True
        self.mission.set(MissionState.RUNNING)

    async def keep(self) -> None:
        """While the mission lasts: restore it after reboots, and check it has not been changed."""
        while True:
            try:
                async with asyncio.timeout(INTEGRITY_PERIOD_S):
                    await self._restart.wait()
            except TimeoutError:
                await self._check_integrity()
                continue
            self._restart.clear()
            await self._recover()

    async def _recover(self) -> None:
        """The vehicle is back, or holds no mission: restore what it should hold and fly."""
        m = self.mission
        was_running = m.started and m.state in (MissionState.RUNNING, MissionState.FAILED)
        resume = min(m.reached + 1, len(self.items) - 1) if m.reached else None
        await self.wait_heartbeat()
        try:
            intact = await self.client.download() == self.items
        except MissionError as exc:
            self.count("integrity_check_failures", exc)
            intact = False
        if intact and (self._active or not was_running):
            log.info("%s is back with its mission intact", self.name.upper())
            self._lost_since_upload = False
            return
        m.restarts += 1
        async with self.clock.holding():  # in lockstep the world waits for the restore
            if not intact:
                await self.upload_until_done()
            if was_running:
                await self.start(resume)
                log.info("%s resumed at item %s", self.name.upper(), resume)

    async def _check_integrity(self) -> None:
        m = self.mission
        if m.state not in (MissionState.UPLOADED, MissionState.RUNNING) or self.monitor.health is not LinkHealth.OK:
            return
        try:
            back = await self.client.download()
        except MissionError as exc:
            self.count("integrity_check_failures", exc)
            return
        if back != self.items:
            self.alarms.raise_("mission_changed", f"{self.name.upper()} holds a mission that differs from "
                               f"the one uploaded ({len(back)} items)", self.clock.now())
