"""The navigation filter inside the real gateway process, fed over CAN and Zenoh.

A straight run north at 2 m/s past a beacon, with an outlier fix 50 m off, a
fix delivered 2 s late, a compass spike and 60 s without DVL bottom lock.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
from gateway_harness import Harness, running_gateway

from protocols import can_frames, payloads
from protocols.acoustic import BeaconDeployed, UsblPing, beacon_deployed_key, usbl_ping_key
from protocols.can_frames import Depth, DvlVelocity, ImuAttitude, ImuRate
from protocols.telemetry import NavEstimate, nav_key

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

SPEED = 2.0
BEACON = (100.0, 20.0, 60.0)  # north, east, depth
DEPTH = 30.0
PINGS = range(40, 71)  # mission seconds after the start, while in range
OUTLIER_AT, LATE_AT, SPIKE_AT = 55, 60, 80
NO_LOCK = (100.0, 160.0)
END = 175.0
COUNT_EPOCH = 65000  # the IMU's counter wraps during the run


def truth_x(t: float) -> float:
    return SPEED * t


def ping(h: Harness, t0: float, k: int, extra_range: float = 0.0) -> UsblPing:
    x = truth_x(k)
    dx, dy, dz = BEACON[0] - x, BEACON[1], BEACON[2] - DEPTH
    slant = math.sqrt(dx * dx + dy * dy + dz * dz) + extra_range
    lat, lon = h.frame.to_geo(BEACON[0], BEACON[1])
    return UsblPing(beacon_id=1, beacon_lat=lat, beacon_lon=lon, beacon_depth=BEACON[2],
                    tx_time=t0 + k - slant / 1500.0, rx_time=t0 + k, azimuth=math.atan2(dy, dx),
                    elevation=math.atan2(dz, math.hypot(dx, dy)), quality=0.9)


async def drive(h: Harness, t0: float) -> None:
    """Sensor frames and pings on mission time, as the vehicle and the USBL driver would."""
    key = usbl_ping_key(h.config.vehicle_id)
    # the USV reports the beacon deployed (the gateway fuses no ping from an undeployed beacon)
    lat, lon = h.frame.to_geo(BEACON[0], BEACON[1])
    assert 1 in {b.beacon_id for b in h.plan.beacons}
    h.zenoh.put(beacon_deployed_key(h.config.usv_id), payloads.encode(BeaconDeployed(1, lat, lon, BEACON[2], t0)))
    late: list[UsblPing] = []
    step = 0
    while (t := step * 0.1) <= END:
        await h.clock.sleep_until(t0 + t)
        # each sensor counts its own samples (10 Hz IMU, 5 Hz DVL, 1 Hz depth) from its own epoch
        count = COUNT_EPOCH + step
        heading = math.radians(40.0) if SPIKE_AT <= t < SPIKE_AT + 1 else 0.0
        h.can.send(*can_frames.encode(ImuRate(0.0, 0.0, 0.0, count % 65536)))
        h.can.send(*can_frames.encode(ImuAttitude(heading, 0.0, 0.0, count % 65536)))
        if step % 2 == 0:
            lock = not (NO_LOCK[0] <= t < NO_LOCK[1])
            h.can.send(*can_frames.encode(DvlVelocity(SPEED if lock else 0.0, 0.0, 0.0, lock, lock,
                                                      (count // 2) % 16384)))
        if step % 10 == 0:
            h.can.send(*can_frames.encode(Depth(DEPTH, (count // 10) % 65536)))
            k = round(t)
            if k in PINGS:
                p = ping(h, t0, k, 50.0 if k == OUTLIER_AT else 0.0)
                if k == LATE_AT:
                    late.append(p)
                else:
                    h.zenoh.put(key, payloads.encode(p))
            if late and k == LATE_AT + 2:  # the late fix arrives 2 s after its time of validity
                h.zenoh.put(key, payloads.encode(late.pop()))
        step += 1


async def test_outlier_spike_late_fix_and_lost_bottom_lock(tmp_path: Path, isolated_netns: None) -> None:
    estimates: list[NavEstimate] = []
    async with running_gateway(tmp_path, scale=10.0, can_channel="239.74.163.21",
                               plan_changes={"auv_start_heading_deg": 0.0}) as h:
        nav = h.zenoh.subscribe(nav_key(h.config.vehicle_id))

        async def collect() -> None:
            while True:
                estimates.append(payloads.decode((await nav.get())[1], NavEstimate))

        collector = asyncio.create_task(collect())
        try:
            t0 = h.clock.now() + 2.0
            await drive(h, t0)
            status = await h.wait_status(lambda s: s.time > t0 + END)
        finally:  # also when driving or waiting fails: no task left behind
            collector.cancel()
            await asyncio.gather(collector, return_exceptions=True)

    c = status.counters
    by_time = {round(e.time - t0): e for e in estimates}
    # The outlier was gated out, the rest of the pass accepted, the late fix included.
    assert c["fixes_rejected"] == 1
    assert c["fixes_accepted"] == len(PINGS) - 1
    assert c["fixes_replayed"] >= 1
    after_pass = by_time[72]
    assert math.hypot(after_pass.x - truth_x(72), after_pass.y) < 2.0
    # The compass spike was rejected; the heading held.
    assert c["compass_rejected"] >= 1
    assert abs(math.degrees(by_time[SPIKE_AT + 1].theta)) < 2.0
    # Without bottom lock: never zero velocity, dead reckoning on the last good one, degraded.
    during = [by_time[t] for t in range(105, 160, 5)]
    assert all(e.health == "degraded" for e in during)
    advance = by_time[150].x - by_time[110].x
    assert advance == pytest.approx(SPEED * 40, rel=0.05)
    assert all(by_time[t].health == "ok" for t in range(165, 175))
    assert abs(by_time[170].x - truth_x(170)) < 5.0
