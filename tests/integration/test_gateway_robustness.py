"""The real gateway process under bad input: it rejects, counts, logs, and keeps running.

A malformed CAN frame, a malformed Zenoh payload, and an autopilot that stops
answering in the middle of a mission upload.
"""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

import pytest

from gateway.launcher import SystemConfig, endpoint, spawn
from gateway.links.can_port import CanConfig, CanPort
from gateway.links.clock import MissionClock
from gateway.links.mavlink_link import MavlinkLink
from gateway.links.zenoh_port import ZenohConfig, ZenohPort
from gateway.planning.missions import auv_mission
from gateway.planning.planner import make_plan
from gateway.planning.scenario import load_scenario
from protocols import can_frames, payloads
from protocols.acoustic import usbl_ping_key
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate
from protocols.geodesy import LocalFrame
from protocols.mavlink_codec import MavlinkCodec, MavMessage, mavlink
from protocols.telemetry import STATUS_KEY, GatewayStatus
from sim_vehicle.autopilot import MavlinkVehicle

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]


class GoesSilent(MavlinkVehicle):
    """An autopilot that stops answering once, when asked for item 3 of its first upload."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.silent = False
        self.went_silent = asyncio.Event()

    def handle(self, msg: MavMessage) -> None:
        if msg.get_type() == "MISSION_ITEM_INT" and msg.seq == 3 and not self.went_silent.is_set():
            self.silent = True
            self.went_silent.set()
        if self.silent and msg.get_type().startswith("MISSION"):
            return
        super().handle(msg)


async def _wait_status(sub, predicate, timeout: float = 60.0) -> GatewayStatus:  # type: ignore[no-untyped-def]
    async with asyncio.timeout(timeout):
        while True:
            _, payload = await sub.get()
            status = payloads.decode(payload, GatewayStatus)
            if predicate(status):
                return status


async def test_bad_input_is_rejected_counted_logged_and_survived(tmp_path: Path, isolated_netns: None) -> None:
    scenario = load_scenario("quick")
    plan = make_plan(scenario)
    config = SystemConfig(tmp_path, scenario, plan, scale=1.0, seed=1, start_vehicles=False,
                          can_channel="239.74.163.11")
    frame = LocalFrame(*plan.origin)
    async with (MavlinkLink("udpin:127.0.0.1:0", MavlinkCodec(1, 1)) as auv_link,
                MavlinkLink("udpin:127.0.0.1:0", MavlinkCodec(2, 1)) as usv_link):
        auv = GoesSilent(auv_link, mavlink.MAV_TYPE_SUBMARINE, frame)
        usv = MavlinkVehicle(usv_link, mavlink.MAV_TYPE_SURFACE_BOAT, frame)
        config.ports.mavlink_auv = auv_link.local_port
        config.ports.mavlink_usv = usv_link.local_port
        paths = config.write()
        vehicles = [asyncio.create_task(auv.run()), asyncio.create_task(usv.run())]
        gateway = await spawn("gateway", ["-m", "gateway.cli", "gateway", "--config", str(paths["gateway"]),
                                          "--t0", repr(time.time()), "--scale", "1.0"], tmp_path)
        try:
            await gateway.wait_ready()
            observer = ZenohConfig(listen=(endpoint(config.ports.zenoh_observer),),
                                   connect=(endpoint(config.ports.zenoh_gateway),))
            async with (ZenohPort(observer) as zenoh_port,
                        CanPort(CanConfig("udp_multicast", config.can_channel)) as can_port):
                status = zenoh_port.subscribe(STATUS_KEY)
                # The autopilot goes silent mid-upload; the upload fails cleanly, then is retried.
                await asyncio.wait_for(auv.went_silent.wait(), 30)
                failed = await _wait_status(status, lambda s: s.counters.get("mission_upload_failures", 0) >= 1)
                assert not failed.mission["auv_uploaded"]
                auv.silent = False
                await _wait_status(status, lambda s: s.mission["auv_uploaded"] and s.mission["usv_uploaded"])
                assert auv.mission == auv_mission(plan)  # stored whole, on the retry

                # Good sensor frames start the fusion; malformed ones are rejected.
                clock = MissionClock(time.time())
                good = [ImuRate(0.0, 0.0, 0.0, 0), ImuAttitude(0.7, 0.0, 0.0, 0),
                        DvlVelocity(0.0, 0.0, 0.0, True, True, 0.01, 0), Depth(30.0, 0)]
                for f in good:
                    can_port.send(*can_frames.encode(f))
                can_port.send(can_frames.DVL_VELOCITY_ID, b"\x01\x02\x03")  # DLC 3
                can_port.send(0x555, bytes(8))  # unknown id
                can_port.send(can_frames.IMU_ATTITUDE_ID, (32767).to_bytes(2, "little", signed=True) + bytes(6))
                await _wait_status(status, lambda s: s.counters.get("can_rejected", 0) >= 3)

                # Malformed USBL payloads: not JSON, wrong schema, out of range, missing field.
                key = usbl_ping_key(config.vehicle_id)
                good_ping = {"schema": "auvgw.usbl_ping/1", "beacon_id": 1, "beacon_lat": plan.origin[0],
                             "beacon_lon": plan.origin[1], "beacon_depth": 60.0, "tx_time": clock.now(),
                             "rx_time": clock.now() + 0.05, "azimuth": 0.1, "elevation": 0.5, "quality": 0.9}
                bad = [b"\xff{not json", json.dumps({**good_ping, "schema": "auvgw.other/9"}).encode(),
                       json.dumps({**good_ping, "quality": 7}).encode(),
                       json.dumps({k: v for k, v in good_ping.items() if k != "azimuth"}).encode()]
                for payload in bad:
                    zenoh_port.put(key, payload)
                last = await _wait_status(status, lambda s: s.counters.get("usbl_rejected", 0) >= 4)
                # ...and it is still running: status keeps coming, time moves on.
                later = await _wait_status(status, lambda s: s.time > last.time)
                assert later.counters["can_rejected"] >= 3
        finally:
            code = await gateway.stop()
            for task in vehicles:
                task.cancel()
            await asyncio.gather(*vehicles, return_exceptions=True)
    assert code == 0
    summary = json.loads((tmp_path / "gateway_summary.json").read_text())
    assert summary["counters"]["can_rejected"] >= 3
    assert summary["counters"]["usbl_rejected"] == 4
    assert summary["counters"]["mission_upload_failures"] >= 1
    assert summary["mission"]["auv_uploaded"] and summary["mission"]["usv_uploaded"]
    log = (tmp_path / "gateway.log").read_text()
    assert "no MISSION_REQUEST" in log or "no MISSION" in log
    assert "DVL_VELOCITY" in log and "unknown" in log.lower()
    assert "auvgw.usbl_ping/1" in log
