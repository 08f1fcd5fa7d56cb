"""Faults a real mission meets, injected into one running demo; one test per fault.

One lockstep demo run carries, one after another: the USV stopped (SIGSTOP)
for 8 s of wall time, the AUV's whole simulator stopped for 3 s (CAN silent),
the AUV's autopilot rebooted mid-mission (it comes back disarmed and empty),
and a Zenoh peer walking the estimate with pings from beacons nobody deployed.
A foreign mission upload and an autopilot silent in the middle of an upload
run against the gateway alone (in-test autopilots). The demo runs in the
clear here (signing and TLS would keep the attacker and the test's ground
station out: tests/integration/test_zenoh_security.py and
test_mavlink_signing_sim.py show that), so what is tested is the layer
behind them.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pytest_asyncio
from gateway_harness import running_gateway

from gateway.demo import DemoOptions, Observation, run_demo
from gateway.launcher import System, endpoint
from gateway.planning.missions import auv_mission
from links import netns
from links.mavlink_link import MavlinkLink
from links.vehicle_client import VehicleClient, heartbeat_message
from links.zenoh_port import ZenohConfig, ZenohPort, free_tcp_port
from protocols import payloads
from protocols.acoustic import UsblPing, usbl_ping_key
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, MavMessage, mavlink
from sim_vehicle.autopilot import MavlinkVehicle

pytestmark = [pytest.mark.integration]

ATTACK_PINGS = 120


@dataclass
class Record:
    """What the faults did, seen from outside: status samples in wall time, and marks."""

    samples: list[tuple[float, dict[str, Any], dict[str, Any], float]] = field(default_factory=list)
    marks: dict[str, float] = field(default_factory=dict)
    reached_before_reboot: int = 0
    attack_mission_time: float = 0.0

    def first(self, after: str, predicate: Any) -> float | None:
        """Wall seconds from mark ``after`` to the first status sample meeting ``predicate``."""
        t0 = self.marks[after]
        return next((t - t0 for t, links, mission, _ in self.samples
                     if t >= t0 and predicate(links, mission)), None)


async def _at(obs: Observation, t: float) -> None:
    while not obs.auv_truth or obs.auv_truth[-1][0] < t:
        await asyncio.sleep(0.02)


async def _reboot_autopilot(port: int) -> None:
    async with MavlinkLink(f"udpout:127.0.0.1:{port}", MavlinkCodec(250, 190)) as link:
        link.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
        client = VehicleClient(link, 1, 1, "AUV")
        await client.wait_heartbeat(10)
        await client.command(mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1.0)


async def _walk_pings(obs: Observation, system: System) -> None:
    """A third Zenoh peer: each ping claims a new beacon 0.8 m further along, as the issue's attacker."""
    cfg = ZenohConfig(listen=(endpoint(free_tcp_port()),), connect=(endpoint(system.config.ports.zenoh_gateway),))
    local = LocalFrame(*system.config.plan.origin)
    async with ZenohPort(cfg) as port:
        key = usbl_ping_key(system.config.vehicle_id)
        for k in range(ATTACK_PINGS):
            t, x, y = obs.auv_truth[-1]
            bx, by = x + 40.0 + 0.8 * k, y + 10.0
            lat, lon = local.to_geo(bx, by)
            slant = math.hypot(40.0, 10.0, 30.0)
            port.put(key, payloads.encode(UsblPing(
                beacon_id=1000 + k, beacon_lat=lat, beacon_lon=lon, beacon_depth=60.0, tx_time=t,
                rx_time=t + slant / 1500.0, azimuth=0.2, elevation=0.6, quality=0.9)))
            await asyncio.sleep(0.02)


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def faulted_run(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[tuple[dict[str, Any], Record]]:
    if not netns.is_isolated():
        pytest.fail("this test opens a multicast CAN bus: run the suite as `auvgw netns -- python -m pytest`")
    record = Record()

    async def inject(system: System, obs: Observation) -> None:
        async def sample() -> None:
            while True:
                s = obs.status
                if s is not None:
                    est = obs.estimate[-1] if obs.estimate else (0.0, 0.0, 0.0)
                    record.samples.append((time.monotonic(), dict(s.links), dict(s.mission), est[0]))
                await asyncio.sleep(0.05)

        sampler = asyncio.create_task(sample())
        try:
            await _at(obs, 500.0)
            usv = system.processes["sim_usv"].proc.pid
            record.marks["usv_stopped"] = time.monotonic()
            os.kill(usv, signal.SIGSTOP)
            try:
                await asyncio.sleep(8.0)
            finally:
                os.kill(usv, signal.SIGCONT)
            record.marks["usv_resumed"] = time.monotonic()
            await _at(obs, 800.0)
            auv = system.processes["sim_vehicle"].proc.pid
            record.marks["auv_stopped"] = time.monotonic()
            os.kill(auv, signal.SIGSTOP)
            try:
                await asyncio.sleep(3.0)
            finally:
                os.kill(auv, signal.SIGCONT)
            record.marks["auv_resumed"] = time.monotonic()
            await _at(obs, 1100.0)
            status = obs.status
            record.reached_before_reboot = int(status.mission.get("auv_reached", 0)) if status else 0
            record.marks["rebooted"] = time.monotonic()
            await _reboot_autopilot(system.config.ports.mavlink_auv)
            await _at(obs, 1500.0)
            record.marks["attack"] = time.monotonic()
            record.attack_mission_time = obs.auv_truth[-1][0]
            await _walk_pings(obs, system)
            await asyncio.Event().wait()
        finally:
            sampler.cancel()
            await asyncio.gather(sampler, return_exceptions=True)

    out = tmp_path_factory.mktemp("faults")
    # in the clear, so that the attacker can reach the gateway at all: this tests the layer behind
    # TLS and the access control (test_zenoh_security.py tests those), beacon trust
    report = await run_demo(DemoOptions(out=out, progress=False, secure=False), inject=inject)
    yield report, record


@pytest.mark.asyncio(loop_scope="module")
async def test_usv_silent_is_lost_within_5_s_then_ok(faulted_run: tuple[dict[str, Any], Record]) -> None:
    _, record = faulted_run
    lost = record.first("usv_stopped", lambda links, _: links.get("usv_health") == "lost")
    assert lost is not None and lost <= 5.0
    back = record.first("usv_resumed", lambda links, _: links.get("usv_health") == "ok")
    assert back is not None and back <= 3.0


@pytest.mark.asyncio(loop_scope="module")
async def test_can_silent_is_stale(faulted_run: tuple[dict[str, Any], Record]) -> None:
    _, record = faulted_run
    stale = record.first("auv_stopped", lambda links, _: links.get("can_health") in ("stale", "lost"))
    assert stale is not None and stale <= 2.5
    assert record.first("auv_resumed", lambda links, _: links.get("can_health") == "ok") is not None


@pytest.mark.asyncio(loop_scope="module")
async def test_rebooted_autopilot_is_reloaded_resumed_and_completes(
        faulted_run: tuple[dict[str, Any], Record]) -> None:
    report, record = faulted_run
    auv = report["missions"]["auv"]
    assert auv["restarts"] >= 1 and auv["uploads"] >= 2
    assert record.reached_before_reboot >= 1
    assert report["mission_completed"] is True
    assert auv["state"] == "complete"
    restart = record.first("rebooted", lambda _, m: m.get("auv_restarts", 0) >= 1)
    assert restart is not None
    # resumed where it was, not from the first waypoint: every item was reached once
    assert report["auv_items_reached"] == auv["items"] - 1
    assert report["links"]["auv"]["changes"] >= 2  # lost while rebooting, ok again


@pytest.mark.asyncio(loop_scope="module")
async def test_walking_pings_from_undeployed_beacons_are_rejected(
        faulted_run: tuple[dict[str, Any], Record]) -> None:
    report, record = faulted_run
    assert report["usbl_untrusted"] >= ATTACK_PINGS
    assert report["fixes_accepted"] >= 20  # the real beacon's fixes still count
    tracks = np.load(Path(report["out"]) / "tracks.npz")
    truth, est, conf = tracks["auv_truth"], tracks["estimate"], tracks["estimate_confidence"]
    during = (est[:, 0] >= record.attack_mission_time) & (est[:, 0] <= record.attack_mission_time + 600.0)
    assert during.sum() > 100
    error = np.hypot(est[during, 1] - np.interp(est[during, 0], truth[:, 0], truth[:, 1]),
                     est[during, 2] - np.interp(est[during, 0], truth[:, 0], truth[:, 2]))
    assert np.all(error <= 3.0 * conf[during, 1])  # the estimate stayed within its 3 sigma
    assert report["max_error_m"] < 50.0


@pytest.mark.asyncio
async def test_a_mission_replaced_behind_the_gateways_back_is_an_alarm(tmp_path: Path, isolated_netns: None) -> None:
    async with running_gateway(tmp_path, can_channel="239.74.163.30") as h:
        await h.wait_status(lambda s: bool(s.mission.get("auv_uploaded")))
        codec = MavlinkCodec(255, 190)
        async with MavlinkLink(f"udpout:127.0.0.1:{h.config.ports.mavlink_auv}", codec) as link:
            link.send(heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID))
            intruder = VehicleClient(link, 1, 1, "AUV")
            await intruder.wait_heartbeat(10)
            mission = auv_mission(h.plan)[:2]
            await intruder.upload(mission)
            replaced = time.monotonic()
            status = await h.wait_status(lambda s: "mission_changed" in str(s.mission.get("alarms", "")), timeout=10)
            assert time.monotonic() - replaced <= 5.0
            assert status.counters["alarms"] >= 1
    log = (tmp_path / "gateway.log").read_text()
    assert "ALARM mission_changed" in log


class SilentMidUpload(MavlinkVehicle):
    """An autopilot that goes silent (heartbeat and all) at item 3 of its first upload, until released."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.went_silent = asyncio.Event()

    def handle(self, msg: MavMessage) -> None:
        if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 3 and not self.went_silent.is_set():
            self.went_silent.set()
            self.silent_until = math.inf
            return
        super().handle(msg)


@pytest.mark.asyncio
async def test_an_autopilot_silent_mid_upload_is_loaded_and_started_when_back(
        tmp_path: Path, isolated_netns: None) -> None:
    async with running_gateway(tmp_path, auv_class=SilentMidUpload, can_channel="239.74.163.31",
                               start_vehicles=True, gateway_extra={"upload_attempts": 1}) as h:
        auv = h.auv
        assert isinstance(auv, SilentMidUpload)
        await asyncio.wait_for(auv.went_silent.wait(), 30)
        failed = await h.wait_status(lambda s: str(s.mission.get("auv_state", "")).startswith("failed"), 40)
        assert "upload" in str(failed.mission["auv_state"])
        await h.wait_status(lambda s: s.links.get("auv_health") == "lost", 10)
        auv.silent_until = 0.0  # back
        done = await h.wait_status(lambda s: s.mission.get("auv_state") == "running", 60)
        assert done.mission["auv_uploads"] == 1
    assert auv.mission == auv_mission(h.plan)
