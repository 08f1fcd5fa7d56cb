"""The real gateway process under bad input: it rejects, counts, logs, and keeps running.

A malformed CAN frame, a malformed Zenoh payload, and an autopilot that stops
answering in the middle of a mission upload.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from gateway_harness import running_gateway

from gateway.planning.missions import auv_mission
from protocols import can_frames
from protocols.acoustic import usbl_ping_key
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate
from protocols.mavlink_codec import MavMessage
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


async def test_bad_input_is_rejected_counted_logged_and_survived(tmp_path: Path, isolated_netns: None) -> None:
    async with running_gateway(tmp_path, auv_class=GoesSilent, can_channel="239.74.163.11") as h:
        auv = h.auv
        assert isinstance(auv, GoesSilent)
        # The autopilot goes silent mid-upload; the upload fails cleanly, then is retried.
        await asyncio.wait_for(auv.went_silent.wait(), 30)
        failed = await h.wait_status(lambda s: s.counters.get("mission_upload_failures", 0) >= 1)
        assert not failed.mission["auv_uploaded"]
        assert failed.mission["auv_state"] == "uploading"
        auv.silent = False
        await h.wait_status(lambda s: bool(s.mission["auv_uploaded"] and s.mission["usv_uploaded"]))
        assert auv.mission == auv_mission(h.plan)  # stored whole, on the retry

        # Good sensor frames start the fusion; malformed ones are rejected.
        good = [ImuRate(0.0, 0.0, 0.0, 0), ImuAttitude(0.7, 0.0, 0.0, 0),
                DvlVelocity(0.0, 0.0, 0.0, True, True, 0), Depth(30.0, 0)]
        for f in good:
            h.can.send(*can_frames.encode(f))
        h.can.send(can_frames.DVL_VELOCITY_ID, b"\x01\x02\x03")  # DLC 3
        h.can.send(0x555, bytes(8))  # unknown id
        h.can.send(can_frames.IMU_ATTITUDE_ID, (32767).to_bytes(2, "little", signed=True) + bytes(6))
        await h.wait_status(lambda s: s.counters.get("can_rejected", 0) >= 3)

        # Malformed USBL payloads: not JSON, wrong schema, out of range, missing field.
        key = usbl_ping_key(h.config.vehicle_id)
        now = h.clock.now()
        good_ping = {"schema": "auvgw.usbl_ping/1", "beacon_id": 1, "beacon_lat": h.plan.origin[0],
                     "beacon_lon": h.plan.origin[1], "beacon_depth": 60.0, "tx_time": now,
                     "rx_time": now + 0.05, "azimuth": 0.1, "elevation": 0.5, "quality": 0.9}
        bad = [b"\xff{not json", json.dumps({**good_ping, "schema": "auvgw.other/9"}).encode(),
               json.dumps({**good_ping, "quality": 7}).encode(),
               json.dumps({k: v for k, v in good_ping.items() if k != "azimuth"}).encode()]
        for payload in bad:
            h.zenoh.put(key, payload)
        last = await h.wait_status(lambda s: s.counters.get("usbl_rejected", 0) >= 4)
        # ...and it is still running: status keeps coming, time moves on.
        later = await h.wait_status(lambda s: s.time > last.time)
        assert later.counters["can_rejected"] >= 3
    code = h.gateway.returncode
    assert code == 0
    summary = json.loads((tmp_path / "gateway_summary.json").read_text())
    assert summary["counters"]["can_rejected"] >= 3
    assert summary["counters"]["usbl_rejected"] == 4
    assert summary["counters"]["mission_upload_failures"] >= 1
    assert summary["mission"]["auv"]["state"] == summary["mission"]["usv"]["state"] == "uploaded"
    log = (tmp_path / "gateway.log").read_text()
    # the upload failed for the silence: the gateway gave up first ("no MISSION_REQUEST ... after 5
    # retries"), or the autopilot did, as ArduPilot does, and cancelled (both use up the same retries)
    assert "no MISSION" in log or "MISSION_ACK MAV_MISSION_OPERATION_CANCELLED" in log
    assert "DVL_VELOCITY" in log and "unknown" in log.lower()
    assert "auvgw.usbl_ping/1" in log
